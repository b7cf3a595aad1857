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
