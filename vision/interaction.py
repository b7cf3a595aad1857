"""Image-point interaction matrix (image Jacobian), chapter Eq. 46 in ViSP/Chaumette form.

For a static point P at depth Z (m) in the camera frame C (Drake: X right, Y down, Z forward)
and a camera twist V_C = [v_C; w_C] expressed in C (linear velocity first, m/s and rad/s),
the normalized image point x = X/Z, y = Y/Z moves as d[x, y]/dt = L(x, y, Z) @ V_C with

    L = [[-1/Z,    0, x/Z,     x*y, -(1 + x^2),  y],
         [   0, -1/Z, y/Z, 1 + y^2,       -x*y, -x]].

In pixels, u = fx x + cx and v = fy y + cy, so L_px = diag(fx, fy) @ L. Rows are stacked per
point (u1, v1, u2, v2, ...).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from common.jit import njit
from vision._checks import as_array, finite_result
from vision.errors import DegenerateGeometryError, VisionError

if TYPE_CHECKING:
    from vision.camera import PinholeCamera

__all__ = ["interaction_matrix", "interaction_matrix_normalized"]


def _check_depth(Z: np.ndarray, n_shape: tuple[int, ...]) -> np.ndarray:
    Z = as_array(Z, "Z")
    if Z.shape != n_shape:
        raise VisionError(f"Z: expected shape {n_shape} to match the points, got {Z.shape}")
    if np.any(Z <= 0):
        bad = np.argwhere(Z <= 0)[0]
        raise DegenerateGeometryError(
            f"Z: depths must be > 0 (point behind or on the camera plane), first bad at "
            f"index {tuple(int(i) for i in bad)}"
        )
    return Z


def interaction_matrix_normalized(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Interaction matrix of normalized points. xy (..., N, 2), Z (..., N) m -> (..., 2N, 6)."""
    xy = as_array(xy, "xy", tail=(2,), min_ndim=2)
    Z = _check_depth(Z, xy.shape[:-1])
    x, y = xy[..., 0], xy[..., 1]
    iz = 1.0 / Z
    zero = np.zeros_like(x)
    row_u = np.stack([-iz, zero, x * iz, x * y, -(1.0 + x * x), y], axis=-1)
    row_v = np.stack([zero, -iz, y * iz, 1.0 + y * y, -x * y, -x], axis=-1)
    L = finite_result(np.stack([row_u, row_v], axis=-2), "interaction_matrix_normalized")
    return L.reshape(xy.shape[:-2] + (2 * xy.shape[-2], 6))


def interaction_matrix(uv: np.ndarray, Z: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """Pixel interaction matrix: d(uv)/dt = L @ [v_C; w_C]. uv (..., N, 2) px, Z (..., N) m.

    Returns (..., 2N, 6) = diag(fx, fy, fx, fy, ...) @ interaction_matrix_normalized.
    """
    uv = as_array(uv, "uv", tail=(2,), min_ndim=2)
    xy = camera.to_normalized(uv)
    L = interaction_matrix_normalized(xy, Z)
    scale = np.tile(np.array([camera.fx, camera.fy]), uv.shape[-2])
    return finite_result(L * scale[:, None], "interaction_matrix")


def interaction_matrix_unchecked(
    uv: np.ndarray, Z: np.ndarray, fx: float, fy: float, cx: float, cy: float
) -> np.ndarray:
    """interaction_matrix for finite uv (N, 2) px and depths Z (N,) m > 0 (the per-frame
    path: the caller has checked them). Returns L (2N, 6), rows u1 v1 u2 v2 ... One compiled
    kernel (pixel_interaction)."""
    return pixel_interaction(uv, Z, float(fx), float(fy), float(cx), float(cy))


@njit
def pixel_interaction(uv: np.ndarray, Z: np.ndarray, fx: float, fy: float, cx: float,
                      cy: float) -> np.ndarray:
    """L (2N, 6) px of the module's formula, per point with x = (u - cx) / fx,
    y = (v - cy) / fy, iz = 1 / Z:

        row u: [-fx iz, 0, fx (x iz), fx (x y), -fx (x x) - fx, fx y]
        row v: [0, -fy iz, fy (y iz), fy (y y) + fy, -fy (x y), -fy x]
    """
    n = uv.shape[0]
    L = np.zeros((2 * n, 6))
    for i in range(n):
        x = (uv[i, 0] - cx) / fx
        y = (uv[i, 1] - cy) / fy
        iz = 1.0 / Z[i]
        xy = x * y
        L[2 * i, 0] = -fx * iz
        L[2 * i, 2] = fx * (x * iz)
        L[2 * i, 3] = fx * xy
        L[2 * i, 4] = -fx * (x * x) - fx
        L[2 * i, 5] = fx * y
        L[2 * i + 1, 1] = -fy * iz
        L[2 * i + 1, 2] = fy * (y * iz)
        L[2 * i + 1, 3] = fy * (y * y) + fy
        L[2 * i + 1, 4] = -fy * xy
        L[2 * i + 1, 5] = -fy * x
    return L
