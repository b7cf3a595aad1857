"""Camera calibration from 3-D/2-D correspondences (chapter Section 2.1, Eq. 17-23).

The 3x4 projection matrix M maps homogeneous world points to homogeneous pixels:
w [u, v, 1]^T = M [p_WP; 1], M = K [R_CW | p_CW] up to scale, where p_C = R_CW p_W + p_CW.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from vision._checks import as_array, homogeneous
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError
from vision.normalization import hartley_normalize, similarity_matrix

__all__ = ["estimate_projection_matrix", "decompose_projection_matrix", "reprojection_error"]

MIN_POINTS = 6


def _check_correspondences(p_WP: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = as_array(p_WP, "p_WP", tail=(3,), min_ndim=2, max_ndim=2)
    q = as_array(uv, "uv", tail=(2,), min_ndim=2, max_ndim=2)
    if p.shape[0] != q.shape[0]:
        raise VisionError(f"p_WP has {p.shape[0]} points but uv has {q.shape[0]}")
    return p, q


def _check_nondegenerate_world(p: np.ndarray, planarity_tol: float) -> None:
    c = p - p.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0.0:
        raise DegenerateGeometryError("p_WP: all world points coincide")
    if s[2] <= planarity_tol * s[0]:
        raise DegenerateGeometryError(
            f"p_WP: world points are coplanar or collinear (singular values of the centred "
            f"points {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g}; ratio {s[2] / s[0]:.2e} <= "
            f"planarity_tol {planarity_tol:g}); a projection matrix needs non-coplanar points"
        )


def _normalizer(x: np.ndarray) -> np.ndarray:
    """Hartley similarity T (d+1, d+1) of points x (N, d) (vision.normalization)."""
    _, c, s, ok = hartley_normalize(x, rel_tol=0.0)
    if not ok:
        raise DegenerateGeometryError("all points coincide; cannot normalize")
    return similarity_matrix(c, s)


def estimate_projection_matrix(
    p_WP: np.ndarray,
    uv: np.ndarray,
    method: Literal["lsq", "dlt"] = "lsq",
    *,
    planarity_tol: float = 1e-6,
    cond_tol: float = 1e-10,
) -> np.ndarray:
    """Estimate M (3, 4) from world points p_WP (N, 3) m and their pixels uv (N, 2), N >= 6.

    ``"lsq"``: the chapter's method, m34 = 1 and the 2N x 11 system K m = U solved by least
    squares (Eq. 20-23). It fails if the world origin lies on the camera's principal plane.
    ``"dlt"``: Hartley-normalized DLT solved by SVD, scaled so M[2, 3] = 1 if the world origin
    is in front of the camera (else M[2, 3] = -1, or ||M[2, :3]|| = 1 if M[2, 3] ~ 0), with the
    sign chosen so det(M[:, :3]) > 0, i.e. M[2] @ [p; 1] is a positive multiple of depth.
    Raises InsufficientPointsError (N < 6), DegenerateGeometryError (coplanar points or an
    ill-conditioned system, smallest/largest singular value <= cond_tol), NonFiniteInputError.
    """
    p, q = _check_correspondences(p_WP, uv)
    n = p.shape[0]
    if n < MIN_POINTS:
        raise InsufficientPointsError(
            f"p_WP/uv: a projection matrix needs at least {MIN_POINTS} points, got {n}"
        )
    _check_nondegenerate_world(p, planarity_tol)
    if method == "lsq":
        M = _lsq(p, q, cond_tol)
    elif method == "dlt":
        M = _dlt(p, q, cond_tol)
    else:
        raise VisionError(f"method: expected 'lsq' or 'dlt', got {method!r}")
    if not np.all(np.isfinite(M)):
        raise DegenerateGeometryError("projection matrix estimate is not finite")
    return M


def _lsq(p: np.ndarray, q: np.ndarray, cond_tol: float) -> np.ndarray:
    n = p.shape[0]
    A = np.zeros((2 * n, 11))
    A[0::2, 0:3] = p
    A[0::2, 3] = 1.0
    A[1::2, 4:7] = p
    A[1::2, 7] = 1.0
    A[0::2, 8:11] = -q[:, :1] * p
    A[1::2, 8:11] = -q[:, 1:2] * p
    U = q.reshape(-1)
    # Column equilibration leaves the least-squares solution unchanged but conditions the solve.
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    As = A / scale
    try:
        s = np.linalg.svd(As, compute_uv=False)
    except np.linalg.LinAlgError as exc:  # SVD did not converge: values out of range
        raise DegenerateGeometryError(f"lsq: the 2N x 11 system cannot be solved ({exc})") from exc
    if not s[0] > 0 or s[-1] <= cond_tol * s[0]:
        raise DegenerateGeometryError(
            f"lsq: the 2N x 11 system is rank-deficient (condition {s[-1] / s[0]:.2e}); "
            "degenerate point configuration or world origin on the principal plane"
        )
    m, *_ = np.linalg.lstsq(As, U, rcond=None)
    return np.append(m / scale, 1.0).reshape(3, 4)


def _dlt(p: np.ndarray, q: np.ndarray, cond_tol: float) -> np.ndarray:
    n = p.shape[0]
    T3 = _normalizer(p)
    T2 = _normalizer(q)
    P = homogeneous(p) @ T3.T
    Q = homogeneous(q) @ T2.T
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = P
    A[0::2, 8:12] = -Q[:, :1] * P
    A[1::2, 4:8] = P
    A[1::2, 8:12] = -Q[:, 1:2] * P
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    s_full = np.zeros(12)
    s_full[: s.size] = s
    if s_full[10] <= cond_tol * s_full[0]:
        raise DegenerateGeometryError(
            f"dlt: the design matrix has a null space of dimension > 1 (sigma_11/sigma_1 = "
            f"{s_full[10] / s_full[0]:.2e}); degenerate point configuration"
        )
    Mn = Vt[-1].reshape(3, 4)
    M = np.linalg.solve(T2, Mn @ T3)
    # With det(M[:, :3]) > 0 (M = +c K [R | t], c > 0) the third row gives c * depth.
    if np.linalg.det(M[:, :3]) < 0:
        M = -M
    m34 = M[2, 3]
    ref = np.linalg.norm(M[2, :3]) * (1.0 + np.max(np.abs(p)))
    if abs(m34) > 1e-9 * ref:
        M = M / abs(m34)
    else:
        M = M / np.linalg.norm(M[2, :3])
    return M


def _rq(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RQ decomposition of a 3x3 matrix: A = Rt @ Q, Rt upper-triangular, Q orthogonal."""
    P = np.eye(3)[::-1]
    Q0, R0 = np.linalg.qr((P @ A).T)
    Rt = P @ R0.T @ P
    Q = P @ Q0.T
    return Rt, Q


def decompose_projection_matrix(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split M (3, 4) into K (3, 3), R_CW (3, 3), p_CW (3,) m with M ~ K [R_CW | p_CW].

    RQ decomposition of M[:, :3] with positive diagonal of K, K[2, 2] = 1 and det(R_CW) = +1
    (M's overall sign is fixed so this holds). Raises DegenerateGeometryError if M[:, :3] is
    singular (camera at infinity).
    """
    M = as_array(M, "M")
    if M.shape != (3, 4):
        raise VisionError(f"M: expected shape (3, 4), got {M.shape}")
    M = M / np.max(np.abs(M)) if np.any(M) else M  # M is defined up to scale
    A = M[:, :3]
    s = np.linalg.svd(A, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-12 * s[0]:
        raise DegenerateGeometryError("M: left 3x3 block is singular (not a finite camera)")
    if np.linalg.det(A) < 0:
        M = -M
        A = -A
    K, R = _rq(A)
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R
    lam = K[2, 2]
    p_CW = np.linalg.solve(K, M[:, 3])
    return K / lam, R, p_CW


def reprojection_error(M: np.ndarray, p_WP: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Per-point pixel distance (N,) between uv (N, 2) and the projection of p_WP (N, 3) by M.

    Raises DegenerateGeometryError if a point projects to infinity (on the principal plane).
    """
    M = as_array(M, "M")
    if M.shape != (3, 4):
        raise VisionError(f"M: expected shape (3, 4), got {M.shape}")
    p, q = _check_correspondences(p_WP, uv)
    h = homogeneous(p) @ M.T
    w = h[:, 2]
    tiny = 1e-12 * np.linalg.norm(h, axis=1)
    if np.any(np.abs(w) <= tiny):
        i = int(np.argmax(np.abs(w) <= tiny))
        raise DegenerateGeometryError(f"p_WP[{i}] lies on the principal plane of M (w = 0)")
    return np.linalg.norm(h[:, :2] / w[:, None] - q, axis=1)
