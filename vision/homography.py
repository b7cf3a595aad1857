"""The Euclidean homography of a virtual plane through three marks, and its decomposition.

Frames: the desired camera Cd and the current camera C, P_C = R_CCd P_Cd + p_CCd. For the
plane n^T P_Cd = d through three marks (n (3,) unit, expressed in Cd, d > 0 m its distance
from Cd's centre), every point of the plane maps as

    P_C = H P_Cd,   H = R_CCd + p_CCd n^T / d          (the Euclidean homography)

and in normalized image coordinates m = P / Z:  m = (Z_d / Z) H m_d, so Z / Z_d is the scale
that H gives to a point of the plane (Malis, Chaumette & Boudet 1999).

The marks are not coplanar, so (as Malis et al. do) the plane is a *virtual* one through
three of them. From pixels alone the homography of a three-point plane has two degrees of
freedom left (Malis et al. fix them with the epipole, through the other marks' parallax; the
epipole is undefined when the translation vanishes, at the goal). Here the depth ratios
rho_k = Z_k / Z_dk of the three marks fix them instead: H = M diag(rho) M_d^-1 with
M = [m_1 m_2 m_3], so H is defined at the goal too (H = I there). The decomposition uses
the plane's normal, known from the desired view: for w orthogonal to n, H w = R_CCd w.
"""

from __future__ import annotations

import numpy as np

from vision._checks import as_array
from vision.errors import DegenerateGeometryError, VisionError

__all__ = [
    "decompose_homography_known_normal",
    "nearest_rotation",
    "plane_through",
    "virtual_plane_homography",
]

# Smallest |det| of the desired triangle's normalized directions, relative to their norms.
_MIN_SPREAD = 1e-9


def _homogeneous_columns(xy: np.ndarray, name: str) -> np.ndarray:
    """(3, 2) normalized coordinates -> the (3, 3) matrix whose columns are (x, y, 1)."""
    xy = as_array(xy, name, tail=(2,), min_ndim=2, max_ndim=2)
    if xy.shape != (3, 2):
        raise VisionError(f"{name}: expected the 3 marks of the plane, shape (3, 2), got "
                          f"{xy.shape}")
    return np.vstack([xy.T, np.ones(3)])


def plane_through(P: np.ndarray) -> tuple[np.ndarray, float]:
    """The plane n^T X = d through three points P (3, 3) m (rows, one frame): n (3,) unit, d m.

    n is oriented so that d > 0 (away from the frame's origin). Raises
    DegenerateGeometryError if the points are collinear or the plane contains the origin.
    """
    P = as_array(P, "P", tail=(3,), min_ndim=2, max_ndim=2)
    if P.shape != (3, 3):
        raise VisionError(f"P: expected 3 points, shape (3, 3), got {P.shape}")
    n = np.cross(P[1] - P[0], P[2] - P[0])
    scale = np.linalg.norm(P[1] - P[0]) * np.linalg.norm(P[2] - P[0])
    norm = float(np.linalg.norm(n))
    if scale == 0.0 or norm <= 1e-12 * scale:
        raise DegenerateGeometryError(f"P: the three points are collinear or coincide: {P}")
    n = n / norm
    d = float(n @ P[0])
    if abs(d) <= 1e-9 * float(np.max(np.linalg.norm(P, axis=1))):
        raise DegenerateGeometryError("P: the plane through the three points contains the "
                                      "camera centre (its homography is undefined)")
    return (n, d) if d > 0 else (-n, -d)


def virtual_plane_homography(
    xy_desired: np.ndarray, xy: np.ndarray, depth_ratio: np.ndarray
) -> np.ndarray:
    """The Euclidean homography H (3, 3) of the plane through three marks, P_C = H P_Cd.

    xy_desired, xy: (3, 2) normalized coordinates of the three marks in the desired and the
    current view; depth_ratio (3,) rho_k = Z_k / Z_dk > 0. H = M diag(rho) M_d^-1.
    Raises DegenerateGeometryError if the three desired directions are (nearly) coplanar
    with the centre, i.e. the marks are collinear in the desired image.
    """
    Md = _homogeneous_columns(xy_desired, "xy_desired")
    M = _homogeneous_columns(xy, "xy")
    rho = as_array(depth_ratio, "depth_ratio", tail=(3,), max_ndim=1)
    if np.any(rho <= 0.0):
        raise VisionError(f"depth_ratio: must be > 0 (marks in front of both cameras), got {rho}")
    spread = abs(np.linalg.det(Md)) / float(np.prod(np.linalg.norm(Md, axis=0)))
    if spread <= _MIN_SPREAD:
        raise DegenerateGeometryError(
            f"xy_desired: the three marks are collinear in the desired image ({xy_desired})")
    return (M * rho) @ np.linalg.inv(Md)


def nearest_rotation(A: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) nearest A (3, 3) in the Frobenius norm (U diag(1, 1, det) V^T)."""
    U, _, Vt = np.linalg.svd(as_array(A, "A", tail=(3, 3)))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt))) or 1.0])
    return U @ D @ Vt


def decompose_homography_known_normal(
    H: np.ndarray, n: np.ndarray, d: float
) -> tuple[np.ndarray, np.ndarray]:
    """(R_CCd (3, 3), p_CCd (3,) m) from H = R_CCd + p_CCd n^T / d with the plane (n, d) known.

    n (3,) unit normal in Cd, d > 0 m. Two directions w1, w2 spanning the plane give
    R w_i = H w_i and R n = (H w1) x (H w2); the rotation is the one nearest that estimate
    (exact for an exact H), and p_CCd = d (H - R) n.
    """
    H = as_array(H, "H", tail=(3, 3), max_ndim=2)
    n = as_array(n, "n", tail=(3,), max_ndim=1)
    nn = float(np.linalg.norm(n))
    if not abs(nn - 1.0) <= 1e-6:
        raise VisionError(f"n: must be a unit normal, |n| = {nn}")
    if not (np.isfinite(d) and d > 0):
        raise VisionError(f"d: the plane's distance must be > 0 m, got {d}")
    n = n / nn
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    w1 = np.cross(n, a)
    w1 /= np.linalg.norm(w1)
    w2 = np.cross(n, w1)
    h1, h2 = H @ w1, H @ w2
    W = np.column_stack([w1, w2, n])
    R = nearest_rotation(np.column_stack([h1, h2, np.cross(h1, h2)]) @ W.T)
    return R, d * ((H - R) @ n)
