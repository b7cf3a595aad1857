"""The per-frame epipolar estimate between the current and the desired view, with its status.

F satisfies uv_desired^T F uv = 0 with ||F||_F = 1 (pixels). Degenerate geometry, such as the
zero baseline at the goal, gives F = 0 and valid = 0, never NaN.
"""

from __future__ import annotations

import numpy as np

from common.jit import njit
from vision._checks import check_finite
from vision.errors import VisionError
from vision.fundamental_estimation import epipoles_kernel, fundamental_core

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
    visible (N,) bool (the per-frame path; the diagram checks its ports). One compiled call
    (epipolar_frame_kernel)."""
    return epipolar_frame_kernel(uv, uv_desired, visible, MIN_POINTS)


@njit
def epipolar_frame_kernel(uv: np.ndarray, uv_desired: np.ndarray, visible: np.ndarray,
                          min_points: int):
    """The frame's (F (3, 3), e_current (3,), e_desired (3,), status (4,)): the visible
    correspondences' fundamental_core and epipoles_kernel; fewer than min_points visible,
    a degenerate estimate or an F without two clear singular values gives F = 0, zero
    epipoles and valid = 0 (status (valid, degeneracy, residual_px, num_points))."""
    n_vis = 0
    for v in visible:
        n_vis += 1 if v else 0
    zero3 = np.zeros(3)
    if n_vis < min_points:
        return np.zeros((3, 3)), zero3, zero3.copy(), np.array([0.0, 1.0, 0.0, n_vis])
    a = np.empty((n_vis, 2))
    b = np.empty((n_vis, 2))
    j = 0
    for i in range(visible.shape[0]):
        if visible[i]:
            a[j, 0], a[j, 1] = uv[i, 0], uv[i, 1]
            b[j, 0], b[j, 1] = uv_desired[i, 0], uv_desired[i, 1]
            j += 1
    F, _, degeneracy, residual, degenerate, _, rank2, _, null, sim = fundamental_core(
        a, b, 1e-6, 0.5, 1e-9)
    if degenerate or not rank2:
        return (np.zeros((3, 3)), zero3, zero3.copy(),
                np.array([0.0, degeneracy, 0.0, n_vis]))
    e1, e2 = epipoles_kernel(null, sim, 1e-9)
    return F, e1, e2, np.array([1.0, degeneracy, residual, n_vis])
