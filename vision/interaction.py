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
    path: the caller has checked them). Returns L (2N, 6), rows u1 v1 u2 v2 ...

    Each point's two rows are a fixed linear map of the monomials
    P = [1/Z, x/Z, y/Z, xy, x^2, y^2, x, y] plus a constant, so L is one product P C + c0
    (C, c0 built once per (fx, fy)).
    """
    n = uv.shape[0]
    C, c0 = _monomial_map(fx, fy)
    xy = (uv - (cx, cy)) / (fx, fy)
    iz = 1.0 / Z
    P = np.empty((n, 8))
    P[:, 0] = iz
    P[:, 1:3] = xy * iz[:, None]
    P[:, 3:6] = xy[:, _XX_LEFT] * xy[:, _XX_RIGHT]
    P[:, 6:8] = xy
    L = np.dot(P, C)
    L += c0
    return L.reshape(2 * n, 6)


_XX_LEFT, _XX_RIGHT = np.array([0, 0, 1]), np.array([1, 0, 1])  # xy, x^2, y^2
_MONOMIAL_MAPS: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}


def _monomial_map(fx: float, fy: float) -> tuple[np.ndarray, np.ndarray]:
    """(C (8, 12), c0 (12,)): a point's [L_u | L_v] = P C + c0 (see the caller), px."""
    key = (fx, fy)
    m = _MONOMIAL_MAPS.get(key)
    if m is None:
        C = np.zeros((8, 12))
        # Row u: [-iz, 0, x iz, xy, -(1 + x^2), y]; row v: [0, -iz, y iz, 1 + y^2, -xy, -x].
        C[0, 0], C[1, 2], C[3, 3], C[4, 4], C[7, 5] = -fx, fx, fx, -fx, fx
        C[0, 7], C[2, 8], C[5, 9], C[3, 10], C[6, 11] = -fy, fy, fy, -fy, -fy
        c0 = np.zeros(12)
        c0[4], c0[9] = -fx, fy
        C.setflags(write=False)
        c0.setflags(write=False)
        if len(_MONOMIAL_MAPS) >= 64:  # a study sweeping intrinsics: keep the cache small
            _MONOMIAL_MAPS.clear()
        m = _MONOMIAL_MAPS[key] = (C, c0)
    return m
