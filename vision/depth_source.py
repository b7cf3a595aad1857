"""The depths a controller receives with a delivered frame (``sensing.depth``), and the depth
fault, one pure function for the Drake loop and the kinematic path.

Sources (Z (N,) m, depth of each mark along the camera's optical axis):

  true       the frame's own depths: the simulator's exact depth of each mark (an oracle:
             a monocular camera does not measure it);
  measured   the frame's own depths when the frame comes from the rendered camera: the
             RgbdSensor's depth image at the detected mark (diagrams.mark_detector), with
             its noise;
  desired    the marks' depths at the desired pose, Z* (constant; Corke's and ViSP's usual
             choice);
  estimated  from the image alone: the target pose X_CT by PnP on the known mark model
             (vision.pose_estimation, warm-started from the previous frame's estimate, with
             the intrinsics the controller believes), then the marks' depths in that pose.
             Fallback below 4 visible marks or on a failed estimate: the last good
             estimate's depths (the pose held, as a dropped frame holds its features),
             before any good estimate the desired depths.

The depth fault ``depth_error`` multiplies whatever the source gives: Z <- (1 + e) Z.

The estimator's memory (the warm start) is a flat vector of POSE_MEMORY floats:
[X_CT row-major (16), 1 if it holds a good estimate]. The status per frame
(DEPTH_STATUS) says whether the estimate of this frame succeeded, its RMS reprojection
error (px) and the number of marks used (0 for the other sources).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vision.camera import PinholeCamera
from vision.pose_estimation import (
    check_pose_model,
    estimate_target_pose_unchecked,
    mark_depths,
)

__all__ = [
    "DEPTH_SOURCES",
    "DEPTH_STATUS",
    "POSE_MEMORY",
    "DepthSourceConfig",
    "initial_pose_memory",
    "sense_depth",
]

DEPTH_SOURCES = ("true", "desired", "estimated", "measured")
DEPTH_STATUS = ("estimate_ok", "rms_px", "n_used")
POSE_MEMORY = 17


@dataclass(frozen=True)
class DepthSourceConfig:
    """What :func:`sense_depth` needs: the source, the depth fault, the desired depths Z*
    (N,) m, and for ``estimated`` the mark model p_TM (N, 3) m, the controller's camera and
    the largest RMS reprojection error (px) of an accepted pose."""

    source: str = "true"
    depth_error: float = 0.0
    Z_desired: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p_TM: np.ndarray | None = None
    camera: PinholeCamera | None = None
    max_rms_px: float = 20.0  # as sensing.pose_max_rms_px

    def __post_init__(self) -> None:
        if self.source not in DEPTH_SOURCES:
            raise ValueError(f"depth source {self.source!r}: expected one of {DEPTH_SOURCES}")
        if self.source == "estimated":
            if self.p_TM is None or self.camera is None:
                raise ValueError("depth source 'estimated' needs the mark model p_TM and the "
                                 "controller's camera")
            object.__setattr__(self, "p_TM", check_pose_model(
                self.p_TM, "target marks (sensing.depth: estimated)"))

    @property
    def identity(self) -> bool:
        """True when the delivered depths are the frame's own, unchanged."""
        return self.source in ("true", "measured") and self.depth_error == 0.0


def initial_pose_memory() -> np.ndarray:
    """The estimator's memory before the first frame: no pose."""
    return np.zeros(POSE_MEMORY)


def sense_depth(
    cfg: DepthSourceConfig, uv: np.ndarray, Z_frame: np.ndarray, visible: np.ndarray,
    memory: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Z (N,) m delivered, new memory (POSE_MEMORY,), status (3,): DEPTH_STATUS) for one
    delivered frame: uv (N, 2) px, the frame's own depths Z_frame (N,) m, visible (N,) bool.
    """
    if cfg.source == "estimated":
        Z, memory, status = _estimated(cfg, uv, visible, memory)
    else:
        Z = cfg.Z_desired if cfg.source == "desired" else Z_frame
        status = np.zeros(len(DEPTH_STATUS))
    if cfg.depth_error != 0.0:
        Z = (1.0 + cfg.depth_error) * Z
    return np.array(Z, dtype=float), memory, status


def _estimated(cfg: DepthSourceConfig, uv: np.ndarray, visible: np.ndarray,
               memory: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # The unchecked kernel: cfg was checked at construction, the frame by its producer.
    have = memory[16] > 0.5
    guess = memory[:16].reshape(4, 4) if have else None
    est = estimate_target_pose_unchecked(cfg.p_TM, uv, visible, cfg.camera, guess,
                                         cfg.max_rms_px)
    if not est.ok and guess is not None and est.n_used >= 6:
        # The warm start may be far off after a jump: retry from the DLT.
        est = estimate_target_pose_unchecked(cfg.p_TM, uv, visible, cfg.camera, None,
                                             cfg.max_rms_px)
    if est.ok:
        memory = np.empty(POSE_MEMORY)
        memory[:16] = est.X_CT.reshape(16)
        memory[16] = 1.0
        return (mark_depths(est.X_CT, cfg.p_TM), memory,
                np.array([1.0, est.rms_px, float(est.n_used)]))
    status = np.array([0.0, 0.0, float(est.n_used)])
    if have:
        return mark_depths(guess, cfg.p_TM), memory, status
    return cfg.Z_desired, memory, status
