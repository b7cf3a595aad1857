"""The per-frame epipolar estimate between the current and the desired view, with its status.

F satisfies uv_desired^T F uv = 0 with ||F||_F = 1 (pixels). Degenerate geometry, such as the
zero baseline at the goal, gives F = 0 and valid = 0, never NaN.
"""

from __future__ import annotations

import numpy as np

from vision._checks import check_finite
from vision.errors import VisionError
from vision.fundamental_estimation import fundamental_kernel, kernel_epipoles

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

    Only visible marks are used (invisible ones may hold anything, NaN too). Fewer than 8,
    or degenerate geometry, gives F = 0, zero epipoles and status valid = 0. Checks its
    inputs (shapes; the visible marks finite), then runs estimate_epipolar_unchecked.
    """
    a, b = np.asarray(uv, dtype=float), np.asarray(uv_desired, dtype=float)
    m = np.asarray(visible, dtype=bool)
    if a.ndim != 2 or a.shape[1:] != (2,) or a.shape != b.shape or m.shape != a.shape[:1]:
        raise VisionError(
            f"uv {a.shape}, uv_desired {b.shape} and visible {m.shape}: expected (N, 2), "
            "(N, 2) and (N,) for the same N points"
        )
    check_finite(a[m], "uv (visible marks)")
    check_finite(b[m], "uv_desired (visible marks)")
    return estimate_epipolar_unchecked(a, b, m)


def estimate_epipolar_unchecked(
    uv: np.ndarray, uv_desired: np.ndarray, visible: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """estimate_epipolar for inputs already checked: uv, uv_desired (N, 2) finite float px,
    visible (N,) bool (the per-frame path; the diagram checks its ports)."""
    n_vis = int(np.count_nonzero(visible))
    if n_vis < MIN_POINTS:
        return np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.array([0.0, 1.0, 0.0, n_vis])
    if n_vis < visible.shape[0]:
        uv, uv_desired = uv[visible], uv_desired[visible]
    k = fundamental_kernel(uv, uv_desired)
    if k.degenerate or not k.rank2:
        return (np.zeros((3, 3)), np.zeros(3), np.zeros(3),
                np.array([0.0, k.degeneracy, 0.0, n_vis]))
    e1, e2 = kernel_epipoles(k)
    return k.F, e1, e2, np.array([1.0, k.degeneracy, k.residual, n_vis])
