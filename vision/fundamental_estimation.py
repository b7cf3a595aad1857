"""Normalized 8-point estimation of the fundamental matrix (Hartley), x2^T F x1 = 0.

View 1 is the "first"/"current" image, view 2 the "second"/"desired" one; in the servo loop
x_desired^T F x_current = 0 (EGT's x_d^T F x_a = 0). Each image's points are translated to
their centroid and scaled to a mean distance of sqrt(2); the 9-vector f = vec(F) (row-major)
is the right singular vector of the N x 9 design matrix A with the smallest singular value;
rank 2 is enforced in normalized coordinates, then F = T2^T F_n T1 and ||F||_F = 1 with the
largest-magnitude entry positive.

Degeneracy measure (in [0, 1]): with the 9 singular values of A sorted descending,
s1 >= ... >= s9 (s9 = 0 when N = 8),

    degeneracy = min(1, max(s9, rank_tol * s1) / s8).

It is ~0 when the null space of A is clearly one-dimensional and ~1 when it is (numerically)
two-dimensional or more, i.e. F is not determined: zero baseline (identical views, A has
rank 6 since x^T S x = 0 for every skew S), coplanar points (rank 6), fewer than 8 distinct
correspondences, or noise as large as the geometry's signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from vision._checks import as_array
from vision.epipolar_distances import sampson_residual
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError
from vision.normalization import hartley_normalize, hartley_normalize_pair, similarity_matrix

__all__ = [
    "FundamentalEstimate",
    "estimate_fundamental",
    "estimate_fundamental_batch",
    "fundamental_kernel",
    "kernel_epipoles",
]

MIN_POINTS = 8
_START = (np.sqrt(np.arange(1.0, 10.0)) / np.sqrt(45.0))[:, None]  # generic unit vector


@dataclass(frozen=True)
class FundamentalEstimate:
    """Result of :func:`estimate_fundamental`.

    F: (3, 3) with x2^T F x1 = 0 in pixels, ||F||_F = 1 (zeros if no F could be formed).
    singular_values: (9,) of the design matrix in normalized coordinates, descending.
    degeneracy: scalar in [0, 1], see the module docstring (~1 means degenerate).
    residual: RMS Sampson distance of the input correspondences to F, px.
    degenerate: True if F is not determined by the data; reason then says why ('' if fine).
    """

    F: np.ndarray
    singular_values: np.ndarray
    degeneracy: float
    residual: float
    degenerate: bool
    reason: str


def _check_pair(uv1: np.ndarray, uv2: np.ndarray, ndim: int) -> tuple[np.ndarray, np.ndarray]:
    a = as_array(uv1, "uv1", tail=(2,), min_ndim=ndim, max_ndim=ndim)
    b = as_array(uv2, "uv2", tail=(2,), min_ndim=ndim, max_ndim=ndim)
    if a.shape != b.shape:
        raise VisionError(f"uv1 {a.shape} and uv2 {b.shape} must have the same shape")
    n = a.shape[-2]
    if n < MIN_POINTS:
        raise InsufficientPointsError(
            f"uv1/uv2: the 8-point algorithm needs at least {MIN_POINTS} correspondences, got {n}"
        )
    return a, b


def _design(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Rows [x2 x1, x2 y1, x2, y2 x1, y2 y1, y2, x1, y1, 1] for f = vec(F) row-major."""
    A = np.empty(x1.shape[:-1] + (9,))
    A[..., 0:2] = x2[..., 0:1] * x1
    A[..., 2] = x2[..., 0]
    A[..., 3:5] = x2[..., 1:2] * x1
    A[..., 5] = x2[..., 1]
    A[..., 6:8] = x1
    A[..., 8] = 1.0
    return A


def _finish(F0: np.ndarray, T1: np.ndarray, T2: np.ndarray) -> np.ndarray:
    """Enforce rank 2 in normalized coordinates, denormalize, scale and sign. Batched.

    The closest rank-2 matrix is F0 - s3 u3 v3^T = F0 (I - v3 v3^T), v3 being the eigenvector
    of F0^T F0 with the smallest eigenvalue.
    """
    v3 = np.linalg.eigh(np.swapaxes(F0, -1, -2) @ F0)[1][..., :, 0]
    F0 = F0 - (F0 @ v3[..., :, None]) * v3[..., None, :]
    F = np.swapaxes(T2, -1, -2) @ F0 @ T1
    n = np.sqrt(np.sum(F * F, axis=(-2, -1)))
    F = F / np.where(n > 0, n, 1.0)[..., None, None]
    flat = F.reshape(F.shape[:-2] + (9,))
    big = np.take_along_axis(flat, np.argmax(np.abs(flat), axis=-1)[..., None], axis=-1)
    return F * np.where(big < 0, -1.0, 1.0)[..., None]


def _smallest_eigenvector(M: np.ndarray, w: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Eigenvector of the smallest eigenvalue of symmetric PSD M (B, 9, 9), eigenvalues w.

    Shifted inverse iteration with shift just below w[0]: each step contracts the error by
    d / (w[1] - w[0] + d) with d = max(1e-6 (w[1] - w[0]), 1e-12 w[-1]), so two steps reach
    machine precision unless w[0] and w[1] are (numerically) equal, i.e. a degenerate problem.
    """
    gap = w[:, 1] - w[:, 0]
    d = np.maximum(np.maximum(1e-6 * gap, 1e-12 * w[:, -1]), np.finfo(float).tiny)
    Ms = M - (w[:, 0] - d)[:, None, None] * np.eye(M.shape[-1])
    v = np.broadcast_to(_START, (M.shape[0], M.shape[-1], 1))
    for _ in range(iterations):
        v = np.linalg.solve(Ms, v)
        v = v / np.sqrt(np.sum(v * v, axis=-2, keepdims=True))
    return v[..., 0]


def _degeneracy(s: np.ndarray, rank_tol: float) -> np.ndarray:
    """min(1, max(s9, rank_tol s1) / s8) for descending singular values s (..., 9)."""
    num = np.maximum(s[..., 8], rank_tol * s[..., 0])
    den = s[..., 7]
    return np.where(den > num, num / np.where(den > 0, den, 1.0), 1.0)


def _distinct_count(a: np.ndarray, b: np.ndarray, tol: float) -> int:
    """Number of correspondences not within ``tol`` px (in both images) of an earlier one."""
    n = a.shape[0]
    if n > 4000:  # O(N^2) memory; the rank test still catches rank-reducing duplicates.
        return n
    d = np.maximum(
        np.max(np.abs(a[:, None] - a[None]), axis=-1), np.max(np.abs(b[:, None] - b[None]), axis=-1)
    )
    dup = np.any(np.tril(d <= tol, k=-1), axis=1)
    return int(n - np.count_nonzero(dup))


def _homography_rms(x1: np.ndarray, x2: np.ndarray) -> float:
    """RMS transfer error of the best DLT homography x2 ~ H x1 (normalized coordinates)."""
    n = x1.shape[0]
    X1 = np.column_stack([x1, np.ones(n)])
    A = np.zeros((2 * n, 9))
    A[0::2, 0:3] = X1
    A[0::2, 6:9] = -x2[:, :1] * X1
    A[1::2, 3:6] = X1
    A[1::2, 6:9] = -x2[:, 1:2] * X1
    H = np.linalg.svd(A)[2][-1].reshape(3, 3)
    h = X1 @ H.T
    w = h[:, 2]
    if np.any(np.abs(w) < 1e-12 * np.linalg.norm(h, axis=1)):
        return float(np.finfo(float).max)
    return float(np.sqrt(np.mean(np.sum((h[:, :2] / w[:, None] - x2) ** 2, axis=1))))


def estimate_fundamental(
    uv1: np.ndarray,
    uv2: np.ndarray,
    *,
    raise_on_degenerate: bool = True,
    rank_tol: float = 1e-6,
    degeneracy_tol: float = 0.5,
    duplicate_tol_px: float = 1e-6,
    homography_tol: float = 1e-3,
) -> FundamentalEstimate:
    """Normalized 8-point estimate of F from uv1 (N, 2) in view 1 and uv2 (N, 2) in view 2, px.

    ``degenerate`` is set when degeneracy > degeneracy_tol (module docstring); the reason then
    tells apart fewer than 8 distinct correspondences (near-duplicates within
    duplicate_tol_px in both images), identical views, points related by a homography
    (coplanar points or a pure rotation; RMS transfer error in normalized coordinates
    <= homography_tol) and other rank deficiencies. With raise_on_degenerate (default)
    a degenerate input raises DegenerateGeometryError; otherwise the (finite) estimate is
    returned flagged, with F = zeros if no F could be formed.
    Raises InsufficientPointsError for N < 8 and NonFiniteInputError for NaN/inf.
    """
    a, b = _check_pair(uv1, uv2, ndim=2)
    k = fundamental_kernel(a, b, rank_tol, degeneracy_tol)
    reason = "" if not k.degenerate else _degenerate_reason(
        k, a, b, degeneracy_tol, rank_tol, duplicate_tol_px, homography_tol)
    if reason and raise_on_degenerate:
        raise DegenerateGeometryError(
            reason if k.not_normalizable else f"estimate_fundamental: {reason}")
    return FundamentalEstimate(k.F, k.singular_values, k.degeneracy, k.residual, bool(reason),
                               reason)


class FundamentalKernel(NamedTuple):
    """What :func:`fundamental_kernel` returns (see there)."""

    F: np.ndarray  # (3, 3), x2^T F x1 = 0 in px, ||F||_F = 1, largest entry > 0
    singular_values: np.ndarray  # (9,) of the normalized design matrix, descending
    degeneracy: float  # in [0, 1]
    residual: float  # RMS Sampson distance, px
    degenerate: bool  # degeneracy > degeneracy_tol, or an image's points coincide
    not_normalizable: bool  # an image's points coincide (F = 0)
    rank2: bool  # F has two clearly nonzero singular values (epipoles defined)
    x1: np.ndarray  # (N, 2) Hartley-normalized uv1
    x2: np.ndarray  # (N, 2) Hartley-normalized uv2
    null_vectors: tuple  # (v3, u3) of the normalized rank-2 F (for kernel_epipoles)
    similarity: tuple  # (ax, ay, bx, by, sa, sb): the two images' Hartley normalizations


_GESVD = lapack.dgesvd
_ZEROS9 = np.zeros(9)


def _orient(e: tuple[float, float, float], tol: float) -> np.ndarray:
    """e (3,) scaled to unit norm; sign: last entry > 0, or at infinity largest entry > 0."""
    x, y, z = e
    k = 1.0 / math.sqrt(x * x + y * y + z * z)
    if abs(z) * k >= tol:
        return np.array((x * k, y * k, z * k)) if z > 0 else np.array((-x * k, -y * k, -z * k))
    big = max(e, key=abs)
    return np.array((x * k, y * k, z * k)) if big > 0 else np.array((-x * k, -y * k, -z * k))


def fundamental_kernel(
    a: np.ndarray, b: np.ndarray, rank_tol: float = 1e-6, degeneracy_tol: float = 0.5,
    epipole_rank_tol: float = 1e-9,
) -> FundamentalKernel:
    """The unchecked normalized 8-point estimate (the per-frame path): uv a, b (N, 2) px,
    finite, N >= 8 (the caller checks; estimate_fundamental is the checked API).

    One SVD of the N x 9 design matrix A gives f and the singular values; one 3x3 SVD of the
    normalized F0 gives its rank-2 projection G and both epipoles (kernel_epipoles:
    e1 = T1^-1 v3, e2 = T2^-1 u3), so no third SVD is needed. F = k T2^T G T1 is formed in
    scalars. The Sampson residual needs no pixel-space products: x2^T F x1 = k (A vec(G)),
    and the line terms are k sb (G x1n)_xy and k sa (G^T x2n)_xy (k cancels in the ratio).
    """
    n = a.shape[0]
    H, (ax, ay, bx, by), sa, sb, ok = hartley_normalize_pair(a, b)
    if not ok:
        return FundamentalKernel(np.zeros((3, 3)), np.zeros(9), 1.0, 0.0, True, True, False,
                                 H[:, :2], H[:, 3:5], (), ())
    A = (H[:, 3:, None] * H[:, None, :3]).reshape(n, 9)  # rows x2n (x) x1n, row-major vec(F)
    _, sv, Vt, info = _GESVD(A, compute_uv=1, full_matrices=1)
    if info != 0:
        _, sv, Vt = np.linalg.svd(A)
    if n < 9:
        sv = np.concatenate((sv, _ZEROS9[: 9 - n]))
    svl = sv.tolist()
    s1_, s8_, s9_ = svl[0], svl[7], svl[8]
    num = max(s9_, rank_tol * s1_)
    degeneracy = num / s8_ if s8_ > num else 1.0
    U3, S3, V3t, info = _GESVD(Vt[8].reshape(3, 3))
    if info != 0:
        U3, S3, V3t = np.linalg.svd(Vt[8].reshape(3, 3))
    G = np.dot(U3[:, :2] * S3[:2], V3t[:2])  # the closest rank-2 matrix
    # F = T2^T G T1 with T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]], in scalars.
    (g00, g01, g02), (g10, g11, g12), (g20, g21, g22) = G.tolist()
    c0 = g02 - sa * (ax * g00 + ay * g01)
    c1 = g12 - sa * (ax * g10 + ay * g11)
    c2 = g22 - sa * (ax * g20 + ay * g21)
    f = [sb * sa * g00, sb * sa * g01, sb * c0,
         sb * sa * g10, sb * sa * g11, sb * c1,
         sa * (g20 - sb * (bx * g00 + by * g10)), sa * (g21 - sb * (bx * g01 + by * g11)),
         c2 - sb * (bx * c0 + by * c1)]
    norm = math.sqrt(sum(x * x for x in f))
    k = (1.0 if max(f, key=abs) >= 0 else -1.0) / (norm if norm > 0.0 else 1.0)
    F = np.array([x * k for x in f]).reshape(3, 3)
    # Sampson residual (px), from the normalized quantities (see the docstring).
    r = np.dot(A, G.reshape(9))
    Y = np.empty((n, 4))
    Y[:, :2] = np.dot(H[:, :3], G[:2].T)
    Y[:, 2:] = np.dot(H[:, 3:], G[:, :2])
    den = np.dot(Y * Y, np.array((sb * sb, sb * sb, sa * sa, sa * sa)))
    if min(den.tolist()) > 0.0:
        residual = math.sqrt(float(np.dot(r, r / den)) / n)
    else:
        residual = float(np.sqrt(np.mean(sampson_residual(F, a, b) ** 2)))
    s31, s32, _ = S3.tolist()
    return FundamentalKernel(F, sv, degeneracy, residual, degeneracy > degeneracy_tol, False,
                             s32 > epipole_rank_tol * s31, H[:, :2], H[:, 3:5],
                             (V3t[2], U3[:, 2]), (ax, ay, bx, by, sa, sb))


def kernel_epipoles(k: FundamentalKernel, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Epipoles (e1, e2) (3,) of a rank-2 kernel estimate, from its normalized null vectors:
    e1 = T1^-1 v3, e2 = T2^-1 u3 (unit norm; last entry > 0, or at infinity the largest
    entry > 0, as vision.epipolar.epipoles orients them)."""
    (v0, v1, v2), (u0, u1, u2) = (x.tolist() for x in k.null_vectors)
    ax, ay, bx, by, sa, sb = k.similarity
    return (_orient((v0 / sa + ax * v2, v1 / sa + ay * v2, v2), tol),
            _orient((u0 / sb + bx * u2, u1 / sb + by * u2, u2), tol))


def _degenerate_reason(
    k: FundamentalKernel, a: np.ndarray, b: np.ndarray, degeneracy_tol: float, rank_tol: float,
    duplicate_tol_px: float, homography_tol: float,
) -> str:
    """Why a flagged estimate is degenerate (the public API's message; not per frame)."""
    n = a.shape[0]
    if k.not_normalizable:
        _, _, _, ok = hartley_normalize(np.stack((a, b)))
        which = "uv1" if not ok[0] else "uv2"
        return f"{which}: all points coincide; F is undefined"
    sv, degeneracy = k.singular_values, k.degeneracy
    # Fewer than 8 distinct correspondences make A rank-deficient, so count only if flagged.
    distinct = _distinct_count(a, b, duplicate_tol_px)
    if distinct < MIN_POINTS:
        return (
            f"only {distinct} distinct correspondences of {n} (near-duplicates within "
            f"{duplicate_tol_px:g} px); the 8-point algorithm needs {MIN_POINTS}"
        )
    rank = int(np.count_nonzero(sv > rank_tol * sv[0]))
    what = f"degeneracy {degeneracy:.3g} > {degeneracy_tol:g}, design matrix rank ~{rank}"
    spread = np.sqrt(np.mean(np.sum((a - a.mean(axis=0)) ** 2, axis=1)))
    if np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) <= 1e-6 * spread:
        return f"identical views (zero baseline, uv1 == uv2): {what}"
    if _homography_rms(k.x1, k.x2) <= homography_tol:
        return (
            "the views are related by a homography (coplanar points, or zero baseline / "
            f"pure rotation): {what}"
        )
    return f"F not determined by the correspondences: {what}"


def estimate_fundamental_batch(
    uv1: np.ndarray,
    uv2: np.ndarray,
    *,
    rank_tol: float = 1e-6,
    degeneracy_tol: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorized normalized 8-point over a batch. uv1, uv2 (B, N, 2) px.

    Returns (F (B, 3, 3), degeneracy (B,), degenerate (B,) bool). Same algorithm as
    :func:`estimate_fundamental` except that it works on A^T A (as OpenCV does): its
    eigenvalues give the singular values (those below ~1e-8 s1 are not resolved) and shifted
    inverse iteration its null vector. Degenerate
    problems are flagged rather than raised; F is zeros where an image's points all coincide.
    Raises InsufficientPointsError (N < 8) and NonFiniteInputError.
    """
    a, b = _check_pair(uv1, uv2, ndim=3)
    x1, c1, s1, ok1 = hartley_normalize(a)
    x2, c2, s2, ok2 = hartley_normalize(b)
    A = _design(x1, x2)
    M = np.swapaxes(A, -1, -2) @ A
    w = np.linalg.eigvalsh(M)
    sv = np.sqrt(np.maximum(w[..., ::-1], 0.0))
    degeneracy = _degeneracy(sv, rank_tol)
    f = _smallest_eigenvector(M, w)
    F = _finish(f.reshape(-1, 3, 3), similarity_matrix(c1, s1), similarity_matrix(c2, s2))
    ok = ok1 & ok2
    F = np.where(ok[:, None, None], F, 0.0)
    degeneracy = np.where(ok, degeneracy, 1.0)
    return F, degeneracy, (degeneracy > degeneracy_tol) | ~ok
