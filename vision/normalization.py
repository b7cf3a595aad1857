"""Hartley's isotropic normalization of d-dimensional points (one implementation).

Points x (..., N, d) are translated to their centroid c (..., d) and scaled by s (...,) so
their mean distance to the origin is sqrt(d): xn = s (x - c). As a (d+1) x (d+1) similarity,
T = [[s I, -s c], [0, 1]] maps homogeneous x to homogeneous xn. Used by the 8-point estimate
(vision.fundamental_estimation), RIVES's essential pencil (controllers.rives) and the DLT
calibration (vision.calibration), d = 2 or 3.
"""

from __future__ import annotations

import numpy as np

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
    (d = 2), computed with matrix products instead of reductions (a few calls for both).
    """
    n = a.shape[0]
    w, ones = _pair_constants(n)
    Q = np.concatenate((a, b), axis=1)
    c = np.dot(w, Q)
    Q -= c
    da, db = np.dot(w, np.sqrt(np.dot(Q * Q, _PAIR_SUM))).tolist()
    ax, ay, bx, by = c.tolist()
    ok = (da > rel_tol * (1.0 + max(abs(ax), abs(ay)))
          and db > rel_tol * (1.0 + max(abs(bx), abs(by))))
    sa, sb = (_SQRT2 / da, _SQRT2 / db) if ok else (1.0, 1.0)
    Q[:, :2] *= sa
    Q[:, 2:] *= sb
    H = np.concatenate((Q[:, :2], ones, Q[:, 2:], ones), axis=1)
    return H, (ax, ay, bx, by), sa, sb, ok


_PAIR_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pair_constants(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(w (n,) = 1/n, ones (n, 1)) for N = n points, made once per n (read-only)."""
    k = _PAIR_CACHE.get(n)
    if k is None:
        w, ones = np.full(n, 1.0 / n), np.ones((n, 1))
        w.setflags(write=False)
        ones.setflags(write=False)
        k = _PAIR_CACHE[n] = (w, ones)
    return k


_SQRT2 = float(np.sqrt(2.0))
_PAIR_SUM = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])  # x^2 + y^2 per image
