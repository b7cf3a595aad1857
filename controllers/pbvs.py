"""Position-based visual servoing (Chaumette & Hutchinson 2006, Part I, Sec. IV).

Features s = (t, theta u) with the translation t = c*t_c, the current camera's centre in the
desired camera frame Cd, and theta u of R_CdC = c*R_c; s* = 0. The law:

    v_C = -lambda R_CdC^T t = -lambda p_CdC (expressed in C),   w_C = -lambda theta u

so with a true pose the camera centre moves on a straight line to the goal and theta u
decays exponentially (both at rate lambda). c*t_c is used rather than c_t_o (which makes the
target's origin move straight in the image instead) because the point of PBVS here is the
Cartesian path: the camera does not retreat under a large rotation about its axis.

The pose comes from the image: PnP on the known marks (vision.pose_estimation), warm-started
from the previous frame's estimate, X_CdC = X_CdT X_CT^-1. The desired target pose X_CdT is
taught by showing: estimated by the same PnP, with the same intrinsics, from the desired
image (`desired_pose_from_image`), so the law's equilibrium is the desired image even when
the intrinsics are wrong (a calibration error biases both poses alike). With the true X_CdT
instead, 200 Monte Carlo trials at 0.5 px noise + 5 % intrinsics error + 1 frame latency
converged in 0 % (final image error p50 23.6 px). A wrong calibration also leaves a
reprojection residual of several px (6.7 px RMS on the case study's desired view with 5 %
errors of mixed signs), hence the default max_rms_px of 20 px.
pose="ground_truth" reads the simulator's true pose instead (a reference variant, so labelled).
A frame whose pose cannot be estimated raises Fault.POSE_UNAVAILABLE and commands zero.
"""

from __future__ import annotations

import numpy as np

from controllers.base import (
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    record_visibility,
)
from controllers.gain_schedule import GainSchedule, schedule_or_constant
from controllers.ibvs import IbvsLaw
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.errors import VisionError
from vision.pose_estimation import MIN_MARKS, estimate_target_pose
from vision.transforms import camera_pose_error, invert_pose

POSE_SOURCES = ("estimated", "ground_truth")
MEMORY_SIZE = 13  # the previous X_CT's top 3x4 rows (row-major), then 1 if it is valid


def pbvs_twist(pose_error: np.ndarray, gain: float) -> np.ndarray:
    """V_C (6,) = -gain [p_CdC in C (m), theta u of R_CdC (rad)] (the c*t_c form)."""
    return -float(gain) * np.asarray(pose_error, dtype=float)


def desired_pose_from_image(p_TM: np.ndarray, uv_desired: np.ndarray,
                            camera: PinholeCamera, max_rms_px: float = 20.0) -> np.ndarray:
    """X_CdT (4, 4) by PnP from the desired image uv_desired (N, 2) px, all marks visible, with
    the controller's intrinsics. Raises ValueError, naming the desired view, if it fails."""
    est = estimate_target_pose(p_TM, uv_desired, np.ones(len(p_TM), bool), camera,
                               max_rms_px=max_rms_px)
    if not est.ok or est.X_CT is None:
        raise ValueError(f"PBVS: the target pose cannot be estimated from the desired image "
                         f"({est.reason})")
    return est.X_CT


def pose_error_from_target(X_CT: np.ndarray, X_CdT: np.ndarray) -> np.ndarray:
    """[p_CdC expressed in C (m), theta u of R_CdC (rad)] (6,) from the target pose in the
    current (X_CT) and the desired (X_CdT) camera frame, both 4x4 (the same 6-vector as the
    simulator's camera_pose_error)."""
    return camera_pose_error(invert_pose(X_CT), invert_pose(X_CdT))


class PbvsLaw:
    """PBVS for the PUMA's eye-in-hand camera (implements controllers.base.ServoLaw).

    camera: the intrinsics the controller believes (PnP uses them); p_TM (N, 3) m the marks
    in the target frame T; X_CdT (4, 4) the target in the desired camera frame (for
    pose="estimated", pass desired_pose_from_image's, as the registry does); gain (1/s);
    pose "estimated" (PnP) | "ground_truth"; max_rms_px: the largest RMS reprojection
    error (px) of an accepted estimate. The twist goes to joint rates as IBVS's does.
    """

    name = "pbvs"
    # The inverse maps the law applies (controllers.ann): J_C^-1 only. With s = (c*t_c,
    # theta u) the interaction matrix is block diagonal, and L_thetau^-1 theta u = theta u
    # exactly, so the twist needs no image- or task-side inverse.
    inverse_maps = ("joint",)
    needs_fundamental = False  # never reads F: the loop estimates none

    def __init__(
        self,
        camera: PinholeCamera,
        kinematics: PumaKinematics,
        Z_desired: np.ndarray,
        period_s: float,
        p_TM: np.ndarray,
        X_CdT: np.ndarray,
        gain: float = 4.0,
        pose: str = "estimated",
        max_rms_px: float = 20.0,
        gain_schedule: GainSchedule | None = None,
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
    ) -> None:
        if pose not in POSE_SOURCES:
            raise ValueError(f"PbvsLaw: pose {pose!r}, expected one of {POSE_SOURCES}")
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"PbvsLaw: gain must be > 0, got {gain}")
        self.camera = camera
        self.period_s = float(period_s)
        self.p_TM = np.asarray(p_TM, dtype=float)
        self.X_CdT = np.asarray(X_CdT, dtype=float)
        self.pose = pose
        self.max_rms_px = float(max_rms_px)
        self.schedule = schedule_or_constant(gain_schedule, gain)
        self.joints = IbvsLaw(camera, kinematics, Z_desired, period_s, gain=gain,
                              sigma_threshold=sigma_threshold, max_damping=max_damping)

    @property
    def needs_pose_error(self) -> bool:
        """The ground-truth variant reads the camera pose error."""
        return self.pose == "ground_truth"

    def memory_size(self) -> int:
        return MEMORY_SIZE if self.pose == "estimated" else 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(self.memory_size())

    def pose_error(
        self, obs: Observation, memory: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray, str]:
        """(the 6-vector of pose_error_from_target or None, new memory, why not)."""
        if self.pose == "ground_truth":
            return np.asarray(obs.camera_pose_error, dtype=float), memory, ""
        guess = None
        if memory.shape[0] == MEMORY_SIZE and memory[12] > 0.5:
            guess = np.vstack([memory[:12].reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
        try:
            est = estimate_target_pose(self.p_TM, obs.uv, obs.visible, self.camera, guess,
                                       self.max_rms_px)
        except VisionError as e:
            est_ok, reason, X_CT = False, str(e), None
        else:
            est_ok, reason, X_CT = est.ok, est.reason, est.X_CT
        if not est_ok or X_CT is None:
            return None, np.zeros(MEMORY_SIZE), reason
        new_memory = np.concatenate([X_CT[:3, :4].reshape(-1), [1.0]])
        return pose_error_from_target(X_CT, self.X_CdT), new_memory, ""

    def twist(self, obs: Observation, memory: np.ndarray,
              diag: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """The camera twist (6,) or None (target lost, or no pose this frame), new memory."""
        n_vis = record_visibility(diag, obs)
        if n_vis < MIN_MARKS:
            add_fault(diag, Fault.TARGET_LOST)
            return None, np.zeros(self.memory_size())
        e, memory, _ = self.pose_error(obs, np.asarray(memory, dtype=float))
        if e is None:
            add_fault(diag, Fault.POSE_UNAVAILABLE)
            return None, memory
        return pbvs_twist(e, self.schedule(e)), memory

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V_C, memory = self.twist(obs, memory, diag)
        qdot = self.joints.to_joint_rates(obs, V_C, diag)
        return Command(qdot=qdot, memory=memory, diagnostics=diag)
