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

from common.jit import njit
from vision._checks import as_array
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError
from vision.normalization import hartley_normalize, normalize_pair_kernel, similarity_matrix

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


def fundamental_kernel(
    a: np.ndarray, b: np.ndarray, rank_tol: float = 1e-6, degeneracy_tol: float = 0.5,
    epipole_rank_tol: float = 1e-9,
) -> FundamentalKernel:
    """The unchecked normalized 8-point estimate (the per-frame path): uv a, b (N, 2) px,
    finite, N >= 8 (the caller checks; estimate_fundamental is the checked API).
    The compiled fundamental_core (see there) as a FundamentalKernel.
    """
    (F, sv, degeneracy, residual, degenerate, not_normalizable, rank2, H, null, sim
     ) = fundamental_core(a, b, rank_tol, degeneracy_tol, epipole_rank_tol)
    if not_normalizable:
        return FundamentalKernel(F, sv, degeneracy, residual, True, True, False, H[:, :2],
                                 H[:, 3:5], (), ())
    return FundamentalKernel(F, sv, degeneracy, residual, degenerate, False, rank2, H[:, :2],
                             H[:, 3:5], (null[:3], null[3:]), tuple(sim.tolist()))


def kernel_epipoles(k: FundamentalKernel, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Epipoles (e1, e2) (3,) of a rank-2 kernel estimate, from its normalized null vectors:
    e1 = T1^-1 v3, e2 = T2^-1 u3 (unit norm; last entry > 0, or at infinity the largest
    entry > 0, as vision.epipolar.epipoles orients them)."""
    return epipoles_kernel(np.concatenate(k.null_vectors), np.array(k.similarity), tol)


@njit
def fundamental_core(a: np.ndarray, b: np.ndarray, rank_tol: float, degeneracy_tol: float,
                     epipole_rank_tol: float):
    """The normalized 8-point estimate, compiled: a, b (N, 2) px finite, N >= 8.

    H = [x1n 1 x2n 1] (vision.normalization.normalize_pair_kernel); the design matrix
    A (N, 9) has rows x2n (x) x1n (row-major vec(F)); one SVD of A gives f = Vt[8] and the
    singular values s (zero-padded to 9), degeneracy = min(1, max(s9, rank_tol s1) / s8);
    the 3x3 SVD F0 = U3 S3 V3^T of f gives the rank-2 G = U3[:, :2] S3[:2] V3[:2] and the
    null vectors (v3, u3) (the epipoles: epipoles_kernel), rank2 = s3_2 > epipole_rank_tol
    s3_1. F = T2^T G T1 (T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]), scaled to
    ||F||_F = 1 with its first largest-magnitude entry positive. The RMS Sampson residual
    (px) uses no pixel-space products: x2^T F x1 = k (A vec(G)), the line terms are
    k sb (G x1n)_xy and k sa (G^T x2n)_xy (k cancels); a term whose denominator vanishes
    counts 0 (as in vision.epipolar_distances.sampson_residual).

    Returns (F (3, 3), s (9,), degeneracy, residual, degenerate, not_normalizable, rank2,
    H (N, 6), null (6,) = (v3, u3), sim (6,) = (ax, ay, bx, by, sa, sb)); when an image's
    points coincide (not_normalizable), F, s, null and sim are zeros, degeneracy 1.
    """
    n = a.shape[0]
    H, ax, ay, bx, by, sa, sb, ok = normalize_pair_kernel(a, b, 1e-12)
    F = np.zeros((3, 3))
    sv = np.zeros(9)
    null = np.zeros(6)
    sim = np.zeros(6)
    if not ok:
        return F, sv, 1.0, 0.0, True, True, False, H, null, sim
    A = np.empty((n, 9))
    for i in range(n):
        for r in range(3):
            for c in range(3):
                A[i, 3 * r + c] = H[i, 3 + r] * H[i, c]
    _, s, Vt = np.linalg.svd(A)
    for i in range(min(n, 9)):
        sv[i] = s[i]
    num = max(sv[8], rank_tol * sv[0])
    degeneracy = num / sv[7] if sv[7] > num else 1.0
    F0 = np.empty((3, 3))
    for j in range(9):
        F0[j // 3, j % 3] = Vt[8, j]
    U3, S3, V3t = np.linalg.svd(F0)
    G = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            G[i, j] = U3[i, 0] * S3[0] * V3t[0, j] + U3[i, 1] * S3[1] * V3t[1, j]
    c0 = G[0, 2] - sa * (ax * G[0, 0] + ay * G[0, 1])
    c1 = G[1, 2] - sa * (ax * G[1, 0] + ay * G[1, 1])
    c2 = G[2, 2] - sa * (ax * G[2, 0] + ay * G[2, 1])
    f = np.array([sb * sa * G[0, 0], sb * sa * G[0, 1], sb * c0,
                  sb * sa * G[1, 0], sb * sa * G[1, 1], sb * c1,
                  sa * (G[2, 0] - sb * (bx * G[0, 0] + by * G[1, 0])),
                  sa * (G[2, 1] - sb * (bx * G[0, 1] + by * G[1, 1])),
                  c2 - sb * (bx * c0 + by * c1)])
    norm2 = 0.0
    big = f[0]
    for x in f:
        norm2 += x * x
        if abs(x) > abs(big):
            big = x
    norm = math.sqrt(norm2)
    k = (1.0 if big >= 0 else -1.0) / (norm if norm > 0.0 else 1.0)
    for i in range(9):
        F[i // 3, i % 3] = f[i] * k
    # Sampson residual (px), from the normalized quantities (see the docstring); a term
    # whose denominator vanishes (both points at the epipoles) counts 0.
    total = 0.0
    for i in range(n):
        r = 0.0
        for j in range(9):
            r += A[i, j] * G[j // 3, j % 3]
        y0 = H[i, 0] * G[0, 0] + H[i, 1] * G[0, 1] + H[i, 2] * G[0, 2]
        y1 = H[i, 0] * G[1, 0] + H[i, 1] * G[1, 1] + H[i, 2] * G[1, 2]
        y2 = H[i, 3] * G[0, 0] + H[i, 4] * G[1, 0] + H[i, 5] * G[2, 0]
        y3 = H[i, 3] * G[0, 1] + H[i, 4] * G[1, 1] + H[i, 5] * G[2, 1]
        den = sb * sb * (y0 * y0 + y1 * y1) + sa * sa * (y2 * y2 + y3 * y3)
        if den > 0.0:
            total += r * (r / den)
    residual = math.sqrt(total / n)
    for i in range(3):
        null[i] = V3t[2, i]
        null[3 + i] = U3[i, 2]
    sim[0], sim[1], sim[2], sim[3], sim[4], sim[5] = ax, ay, bx, by, sa, sb
    return (F, sv, degeneracy, residual, degeneracy > degeneracy_tol, False,
            S3[1] > epipole_rank_tol * S3[0], H, null, sim)


@njit
def _orient(x: float, y: float, z: float, tol: float) -> np.ndarray:
    """(x, y, z) scaled to unit norm; sign: last entry > 0, or at infinity (|z| < tol after
    scaling) the first largest-magnitude entry > 0."""
    k = 1.0 / math.sqrt(x * x + y * y + z * z)
    if abs(z) * k >= tol:
        sign = 1.0 if z > 0 else -1.0
    else:
        big = x
        if abs(y) > abs(big):
            big = y
        if abs(z) > abs(big):
            big = z
        sign = 1.0 if big > 0 else -1.0
    return np.array((sign * x * k, sign * y * k, sign * z * k))


@njit
def epipoles_kernel(null: np.ndarray, sim: np.ndarray, tol: float):
    """(e1, e2) (3,) from fundamental_core's null = (v3, u3) and sim = (ax, ay, bx, by, sa,
    sb): e1 = T1^-1 v3, e2 = T2^-1 u3, oriented by _orient."""
    v0, v1, v2, u0, u1, u2 = null[0], null[1], null[2], null[3], null[4], null[5]
    ax, ay, bx, by, sa, sb = sim[0], sim[1], sim[2], sim[3], sim[4], sim[5]
    return (_orient(v0 / sa + ax * v2, v1 / sa + ay * v2, v2, tol),
            _orient(u0 / sb + bx * u2, u1 / sb + by * u2, u2, tol))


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
