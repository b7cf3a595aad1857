"""The per-frame epipolar estimate between the current and the desired view, with its status.

F satisfies uv_desired^T F uv = 0 with ||F||_F = 1 (pixels). Degenerate geometry, such as the
zero baseline at the goal, gives F = 0 and valid = 0, never NaN.
"""

from __future__ import annotations

import numpy as np

from vision.epipolar import epipoles, estimate_fundamental

# The layout of the epipolar status vector (the EpipolarEstimator's `status` output).
EPIPOLAR_STATUS: tuple[str, ...] = (
    "valid",  # 1 when F was estimated from enough non-degenerate correspondences
    "degeneracy",  # vision.epipolar degeneracy measure in [0, 1] (near 1: degenerate)
    "residual_px",  # RMS Sampson distance of the correspondences (px)
    "num_points",  # correspondences used (visible in the current frame)
)

MIN_POINTS = 8


def estimate_epipolar(
    uv: np.ndarray, uv_desired: np.ndarray, visible: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F (3, 3), e_current (3,), e_desired (3,), status (4,) from (N, 2) px correspondences.

    Only visible marks are used. Fewer than 8, or degenerate geometry, gives F = 0, zero
    epipoles and status valid = 0.
    """
    m = np.asarray(visible, dtype=bool)
    status = np.zeros(len(EPIPOLAR_STATUS))
    status[EPIPOLAR_STATUS.index("num_points")] = np.count_nonzero(m)
    zeros = (np.zeros((3, 3)), np.zeros(3), np.zeros(3))
    if np.count_nonzero(m) < MIN_POINTS:
        status[EPIPOLAR_STATUS.index("degeneracy")] = 1.0
        return (*zeros, status)
    est = estimate_fundamental(uv[m], uv_desired[m], raise_on_degenerate=False)
    status[EPIPOLAR_STATUS.index("degeneracy")] = est.degeneracy
    if est.degenerate:
        return (*zeros, status)
    F = est.F
    ep = epipoles(F)
    status[EPIPOLAR_STATUS.index("valid")] = 1.0
    status[EPIPOLAR_STATUS.index("residual_px")] = est.residual  # RMS Sampson distance
    return F, ep.e1, ep.e2, status
