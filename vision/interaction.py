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
    path: the caller has checked them). Returns L (2N, 6), rows u1 v1 u2 v2 ..."""
    n = uv.shape[0]
    x = (uv[:, 0] - cx) / fx
    y = (uv[:, 1] - cy) / fy
    iz = 1.0 / Z
    xy = x * y
    L = np.empty((n, 2, 6))
    L[:, 0, 0] = -iz
    L[:, 0, 1] = 0.0
    L[:, 0, 2] = x * iz
    L[:, 0, 3] = xy
    L[:, 0, 4] = -(1.0 + x * x)
    L[:, 0, 5] = y
    L[:, 1, 0] = 0.0
    L[:, 1, 1] = -iz
    L[:, 1, 2] = y * iz
    L[:, 1, 3] = 1.0 + y * y
    L[:, 1, 4] = -xy
    L[:, 1, 5] = -x
    L[:, 0] *= fx
    L[:, 1] *= fy
    return L.reshape(2 * n, 6)
