"""Hartley's isotropic normalization of d-dimensional points (one implementation).

Points x (..., N, d) are translated to their centroid c (..., d) and scaled by s (...,) so
their mean distance to the origin is sqrt(d): xn = s (x - c). As a (d+1) x (d+1) similarity,
T = [[s I, -s c], [0, 1]] maps homogeneous x to homogeneous xn. Used by the 8-point estimate
(vision.fundamental_estimation), RIVES's essential pencil (controllers.rives) and the DLT
calibration (vision.calibration), d = 2 or 3.
"""

from __future__ import annotations

import math

import numpy as np

from common.jit import njit

__all__ = ["hartley_normalize", "similarity_matrix"]


def hartley_normalize(
    x: np.ndarray, rel_tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xn (..., N, d), c (..., d), s (...,), ok (...,) bool) for points x (..., N, d).

    ok is False where the points (numerically) coincide: mean distance to the centroid
    <= rel_tol (1 + max |c|); s is then 1 and xn = x - c. No validation (callers check x).
    """
    d = x.shape[-1]
    c = x.mean(axis=-2)
    xn = x - c[..., None, :]
    if d == 2:
        dist = np.sqrt(xn[..., 0] ** 2 + xn[..., 1] ** 2).mean(axis=-1)
    else:
        dist = np.sqrt((xn * xn).sum(axis=-1)).mean(axis=-1)
    ok = dist > rel_tol * (1.0 + np.abs(c).max(axis=-1))
    s = np.where(ok, np.sqrt(float(d)) / np.where(ok, dist, 1.0), 1.0)
    xn *= s[..., None, None]
    return xn, c, s, ok


def similarity_matrix(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """T (..., d+1, d+1) = [[s I, -s c], [0, 1]] for centroids c (..., d) and scales s (...,)."""
    d = c.shape[-1]
    s = np.asarray(s, dtype=float)
    T = np.zeros(s.shape + (d + 1, d + 1))
    for i in range(d):
        T[..., i, i] = s
        T[..., i, d] = -s * c[..., i]
    T[..., d, d] = 1.0
    return T


def hartley_normalize_pair(
    a: np.ndarray, b: np.ndarray, rel_tol: float = 1e-12
) -> tuple[np.ndarray, tuple[float, float, float, float], float, float, bool]:
    """hartley_normalize of two images' points at once (the 8-point's per-frame path).

    a, b (N, 2) finite. Returns (H (N, 6) = [xn_a, 1, xn_b, 1] homogeneous normalized points,
    centroids (ax, ay, bx, by), scales sa, sb, ok). Same normalization as hartley_normalize
    (d = 2), in one compiled pass (normalize_pair_kernel).
    """
    H, ax, ay, bx, by, sa, sb, ok = normalize_pair_kernel(a, b, rel_tol)
    return H, (ax, ay, bx, by), sa, sb, ok


@njit
def normalize_pair_kernel(a: np.ndarray, b: np.ndarray, rel_tol: float):
    """hartley_normalize (d = 2) of a and b (N, 2): centroids c = sum x_i / N, mean distances
    d = sum |x_i - c| / N, ok = d > rel_tol (1 + max |c|) for both images, s = sqrt(2) / d
    (1 if not ok). Returns (H (N, 6) = [s_a (a - c_a), 1, s_b (b - c_b), 1], ax, ay, bx, by,
    sa, sb, ok)."""
    n = a.shape[0]
    w = 1.0 / n
    ax = ay = bx = by = 0.0
    for i in range(n):
        ax += w * a[i, 0]
        ay += w * a[i, 1]
        bx += w * b[i, 0]
        by += w * b[i, 1]
    H = np.empty((n, 6))
    da = db = 0.0
    for i in range(n):
        qx, qy, rx, ry = a[i, 0] - ax, a[i, 1] - ay, b[i, 0] - bx, b[i, 1] - by
        H[i, 0], H[i, 1], H[i, 2] = qx, qy, 1.0
        H[i, 3], H[i, 4], H[i, 5] = rx, ry, 1.0
        da += w * math.sqrt(qx * qx + qy * qy)
        db += w * math.sqrt(rx * rx + ry * ry)
    ok = (da > rel_tol * (1.0 + max(abs(ax), abs(ay)))
          and db > rel_tol * (1.0 + max(abs(bx), abs(by))))
    sa, sb = (_SQRT2 / da, _SQRT2 / db) if ok else (1.0, 1.0)
    for i in range(n):
        H[i, 0] *= sa
        H[i, 1] *= sa
        H[i, 3] *= sb
        H[i, 4] *= sb
    return H, ax, ay, bx, by, sa, sb, ok


_SQRT2 = math.sqrt(2.0)
