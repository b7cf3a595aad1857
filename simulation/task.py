"""`ServoTask`: everything one servo run needs, resolved to numbers, and `observe`, one frame.

Both the Drake diagram (`simulation.servo`) and the kinematic fast path
(`simulation.kinematic_loop`) run a `ServoTask`, so the two can never disagree on the camera,
the marks, the goal or the start. The scenario's own sections (target motion, faults, torque
control) are held as they are, so their defaults live in one place (`simulation.scenario`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.base import EPIPOLAR_VALID, Observation, frame_observation
from models.kinematics import PumaKinematics
from models.target import target_marks, target_offset
from simulation.scenario import FaultParams, SensingParams, TargetParams, TorqueControlParams
from vision.camera import PinholeCamera
from vision.depth_source import DEPTH_STATUS, DepthSourceConfig, initial_pose_memory, sense_depth
from vision.epipolar_estimate import estimate_epipolar_unchecked
from vision.frame_pipeline import FrameFaults, advance_frames, initial_frames, split_frame
from vision.marks import observe_marks, observe_marks_unchecked
from vision.transforms import (
    camera_pose_error_unchecked,
    invert_pose,
    make_pose,
    rotation_from_rpy,
)


@dataclass
class ServoTask:
    camera: PinholeCamera  # the true camera (the projector's)
    p_TM: np.ndarray  # (N, 3) m, marks in the target frame T
    X_TCd: np.ndarray  # 4x4, desired camera pose in T
    X_WT0: np.ndarray  # 4x4, target pose at t = 0
    q_desired: np.ndarray  # (6,) rad, arm posture at the goal (for a static target)
    q0: np.ndarray  # (6,) rad, start posture
    uv_desired: np.ndarray  # (N, 2) px
    Z_desired: np.ndarray  # (N,) m
    target: TargetParams = field(default_factory=TargetParams)  # size and motion
    faults: FaultParams = field(default_factory=FaultParams)
    sensing: SensingParams = field(default_factory=SensingParams)
    # The intrinsics the controller believes (calibrated, or with the scenario's error);
    # None: the true camera with faults.intrinsics_error.
    controller_camera: PinholeCamera | None = None
    torque_control: TorqueControlParams = field(default_factory=TorqueControlParams)
    camera_model: str = "projected"  # projected | rendered (simulation.render_camera)
    camera_renderer: str = "auto"  # auto | gl | vtk, for camera_model rendered
    camera_look: str = "auto"  # auto | dim | bright, for camera_model rendered
    rate_hz: float = 50.0
    duration_s: float = 5.0
    converge_px: float = 1.0
    divergence_frames: int = 25
    seed: int = 0

    @property
    def num_points(self) -> int:
        return int(self.p_TM.shape[0])

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def target_size_m(self) -> np.ndarray:
        return np.asarray(self.target.size_m, dtype=float)

    def X_WT(self, t: float) -> np.ndarray:
        """Target pose at time t (s), the same motion the diagram's TrajectorySource plays."""
        X = self.X_WT0.copy()
        m = self.target
        if m.motion != "static":
            X[:3, 3] += target_offset(t, m.motion, m.velocity_mps, m.radius_m, m.period_s)
        return X

    def X_WCd(self, t: float) -> np.ndarray:
        """Desired camera pose at time t (it moves with the target)."""
        return self.X_WT(t) @ self.X_TCd

    def believed_camera(self) -> PinholeCamera:
        """The intrinsics the controller (and its depth estimate) believes."""
        if self.controller_camera is not None:
            return self.controller_camera
        return self.camera.with_intrinsics_error(np.asarray(self.faults.intrinsics_error, float))

    def frame_faults(self) -> FrameFaults:
        """The camera's frame faults (vision.frame_pipeline)."""
        f = self.faults
        return FrameFaults(float(f.pixel_noise_px), int(f.latency_frames), float(f.dropout),
                           int(self.seed))

    def depth_config(self) -> DepthSourceConfig:
        """The depth source and the depth fault (vision.depth_source)."""
        src = self.sensing.depth
        return DepthSourceConfig(
            source=src, depth_error=float(self.faults.depth_error), Z_desired=self.Z_desired,
            p_TM=self.p_TM if src == "estimated" else None,
            camera=self.believed_camera() if src == "estimated" else None,
            max_rms_px=float(self.sensing.pose_max_rms_px))


@dataclass
class SensingState:
    """The kinematic path's sensing memory between frames: the frame buffer
    (vision.frame_pipeline) and the depth estimator's warm start (vision.depth_source)."""

    buffer: np.ndarray
    pose_memory: np.ndarray
    faults: FrameFaults
    depth: DepthSourceConfig
    depth_status: np.ndarray = field(default_factory=lambda: np.zeros(len(DEPTH_STATUS)))


def _capture(task: ServoTask, kinematics: PumaKinematics, q: np.ndarray, t: float):
    return lambda: observe_marks_unchecked(task.camera, kinematics.X_WC(q), task.X_WT(t),
                                           task.p_TM)


def start_sensing(task: ServoTask, kinematics: PumaKinematics, q0: np.ndarray) -> SensingState:
    """The sensing state at t = 0: frame 0, taken at q0, fills the buffer (as the Drake
    projector's initialization)."""
    faults = task.frame_faults()
    buffer, _ = initial_frames(_capture(task, kinematics, q0, 0.0), task.camera, faults)
    return SensingState(buffer, initial_pose_memory(), faults, task.depth_config())


def sense(
    task: ServoTask, kinematics: PumaKinematics, q: np.ndarray, frame: int, state: SensingState
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the controller receives at frame `frame` (posture q (6,) rad): (uv (N, 2) px,
    Z (N,) m, visible (N,) bool) through the frame faults and the depth source, the same
    functions the Drake loop's projector and DepthSource call; `state` is updated."""
    t = frame * task.period_s
    state.buffer, delivered = advance_frames(state.buffer, frame,
                                             _capture(task, kinematics, q, t), task.camera,
                                             state.faults)
    uv, Z_frame, vis = split_frame(delivered, task.num_points)
    cfg = state.depth
    if cfg.identity:
        return uv, Z_frame, vis
    Z, state.pose_memory, state.depth_status = sense_depth(cfg, uv, Z_frame, vis,
                                                           state.pose_memory)
    return uv, Z, vis


def make_task(
    kinematics: PumaKinematics,
    camera: PinholeCamera,
    q_desired: np.ndarray,
    q0: np.ndarray,
    target_xyz_in_camera: np.ndarray,
    target_rpy_in_camera: np.ndarray,
    target: TargetParams,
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
    p_TM = target_marks(np.asarray(target.size_m, float))
    uv_d, Z_d, vis_d = observe_marks(camera, X_WCd, X_WT0, p_TM)
    if not np.all(vis_d):
        raise ValueError(
            f"desired view: marks {np.flatnonzero(~vis_d).tolist()} are not visible from the "
            f"desired camera pose (target at {np.round(target_xyz_in_camera, 3).tolist()} m in C)"
        )
    return ServoTask(
        camera=camera,
        p_TM=p_TM,
        X_TCd=invert_pose(X_CdT),
        X_WT0=X_WT0,
        q_desired=q_desired,
        q0=np.asarray(q0, dtype=float),
        uv_desired=uv_d,
        Z_desired=Z_d,
        target=target,
        **options,
    )


def observe(
    task: ServoTask,
    kinematics: PumaKinematics,
    q: np.ndarray,
    frame: int,
    qdot_prev: np.ndarray | None = None,
    uv: np.ndarray | None = None,
    epipolar: bool = True,
    sensing: SensingState | None = None,
) -> Observation:
    """One camera frame as a law sees it, at posture q (6,) rad and frame index `frame`.

    The frame goes through the sensing path (`sense`: pixel noise, latency, dropout, the
    depth source and its fault), F is estimated against the desired view, and the
    ground-truth camera pose error is computed, exactly as the Drake diagram's projector,
    DepthSource, estimator and pose-error systems do. `sensing` carries the buffer and the
    depth estimate between frames (a rollout's); None starts afresh at this frame, which a
    task with latency or dropout refuses. `uv` (N, 2) px, if given, replaces the delivered
    features (a perturbed frame); depths and visibility stay the delivered ones.
    epipolar=False skips the F estimate (F is None and not valid), for a law that never
    reads it.
    """
    t = frame * task.period_s
    X_WC = kinematics.X_WC(q)
    X_WT = task.X_WT(t)
    if sensing is None:
        f = task.faults
        if f.latency_frames or f.dropout:
            raise ValueError(
                f"observe: faults.latency_frames={f.latency_frames}, faults.dropout={f.dropout} "
                "need the frames before this one: pass the rollout's SensingState")
        # No frame is held back or dropped: the buffer is never read.
        sensing = SensingState(np.zeros(4 * task.num_points), initial_pose_memory(),
                               task.frame_faults(), task.depth_config())
    uv_m, Z, vis = sense(task, kinematics, q, frame, sensing)
    pose_error = camera_pose_error_unchecked(X_WC, X_WT @ task.X_TCd)
    if uv is not None:  # a caller's features: the checked path
        return frame_observation(uv, task.uv_desired, Z, vis, q, t=t, qdot_prev=qdot_prev,
                                 camera_pose_error=pose_error)
    F, valid = None, False
    if epipolar:
        F, _, _, status = estimate_epipolar_unchecked(uv_m, task.uv_desired, vis)
        valid = bool(status[EPIPOLAR_VALID] > 0.5)
    return Observation(
        uv=uv_m, uv_desired=task.uv_desired, Z=Z, visible=vis, q=np.array(q, dtype=float), F=F,
        epipolar_valid=valid, camera_pose_error=pose_error, t=t,
        qdot_prev=np.zeros(6) if qdot_prev is None else qdot_prev,
    )
