"""`ServoTask`: everything one servo run needs, resolved to numbers (no Drake systems).

Both the Drake diagram (`diagrams.servo`) and the kinematic fast path
(`experiments.kinematic_loop`) run a `ServoTask`, so the two can never disagree on the
camera, the marks, the goal or the start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diagrams.feature_projector import observe_marks
from diagrams.target import target_marks
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.transforms import invert_pose, make_pose, rotation_from_rpy


@dataclass
class ServoTask:
    camera: PinholeCamera  # the true camera (the projector's)
    p_TM: np.ndarray  # (N, 3) m, marks in the target frame T
    target_size_m: np.ndarray  # (3,) m
    X_TCd: np.ndarray  # 4x4, desired camera pose in T
    X_WT0: np.ndarray  # 4x4, target pose at t = 0
    q_desired: np.ndarray  # (6,) rad, arm posture at the goal (for a static target)
    q0: np.ndarray  # (6,) rad, start posture
    uv_desired: np.ndarray  # (N, 2) px
    Z_desired: np.ndarray  # (N,) m
    rate_hz: float = 50.0
    duration_s: float = 5.0
    motion: str = "static"
    velocity_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius_m: float = 0.0
    motion_period_s: float = 8.0  # circular motion: one turn (s)
    camera_model: str = "projected"  # projected | rendered (diagrams.render_camera)
    image_noise_std: float = 0.0  # rendered camera: Gaussian image noise (8-bit levels)
    image_blur_px: float = 0.0  # rendered camera: Gaussian blur std (px)
    image_lighting_change: float = 0.0  # rendered camera: light intensity is 1 + this
    pixel_noise_px: float = 0.0
    latency_frames: int = 0
    dropout: float = 0.0
    torque_limit_scale: float = 1.0
    kp: float = 400.0
    kd: float = 40.0
    ki: float = 0.0
    plant_time_step_s: float = 1e-3
    command_filter_s: float = 0.02  # time constant of the joint-rate command filter (s)
    converge_px: float = 1.0
    divergence_frames: int = 25
    seed: int = 0

    @property
    def num_points(self) -> int:
        return int(self.p_TM.shape[0])

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def X_WT(self, t: float) -> np.ndarray:
        """Target pose at time t (s), the same motion the diagram's TrajectorySource plays."""
        X = self.X_WT0.copy()
        if self.motion == "linear":
            X[:3, 3] += np.asarray(self.velocity_mps) * t
        elif self.motion == "circular":
            w = 2.0 * np.pi / self.motion_period_s
            X[:3, 3] += self.radius_m * np.array([np.cos(w * t) - 1.0, np.sin(w * t), 0.0])
        return X


def make_task(
    kinematics: PumaKinematics,
    camera: PinholeCamera,
    q_desired: np.ndarray,
    q0: np.ndarray,
    target_xyz_in_camera: np.ndarray,
    target_rpy_in_camera: np.ndarray,
    target_size_m: np.ndarray,
    **options,
) -> ServoTask:
    """Place the target in front of the desired camera pose and compute the desired view.

    target_rpy_in_camera is in rad. `options` are ServoTask's remaining fields.
    """
    q_desired = np.asarray(q_desired, dtype=float)
    X_WCd = kinematics.X_WC(q_desired)
    X_CdT = make_pose(rotation_from_rpy(np.asarray(target_rpy_in_camera, float)),
                      np.asarray(target_xyz_in_camera, float))
    X_WT0 = X_WCd @ X_CdT
    p_TM = target_marks(target_size_m)
    uv_d, Z_d, vis_d = observe_marks(camera, X_WCd, X_WT0, p_TM)
    if not np.all(vis_d):
        raise ValueError(
            f"desired view: marks {np.flatnonzero(~vis_d).tolist()} are not visible from the "
            f"desired camera pose (target at {np.round(target_xyz_in_camera, 3).tolist()} m in C)"
        )
    return ServoTask(
        camera=camera,
        p_TM=p_TM,
        target_size_m=np.asarray(target_size_m, float),
        X_TCd=invert_pose(X_CdT),
        X_WT0=X_WT0,
        q_desired=q_desired,
        q0=np.asarray(q0, dtype=float),
        uv_desired=uv_d,
        Z_desired=Z_d,
        **options,
    )
