"""RIVES's epipolar task: the epipolar errors, their rotational rows and the frame's Fn.

Frames as in controllers/rives.py (Drake's camera: X right, Y down, Z forward). View a = the
current camera C, view d = the desired camera Cd; in normalized coordinates x_d^T Fn x_a = 0,
and for poses Fn ~ E = [t]x R with (R, t) = X_CdC.

Per visible mark i with normalized current point x~_i = (x_i, y_i, 1):

    e_i = x~_i^T Fn x~_i                     (zero for every mark when R_CdC = I)
    L_i = (Fn x~_i)[0:2] . L_w(x_i, y_i) + e_i (y_i, -x_i, 0)

with L_w the rotational block of the point interaction matrix (vision.interaction). The
first term is EGT's row (F treated as constant, only the left copy of x moves); the second
is the exact correction: under a pure camera rotation Fn x~ = [t]x (R p_C) / Z where R p_C
is constant, so only 1/Z changes, d(1/Z)/dt = (y w_x - x w_y) / Z. It vanishes with e, so
both forms share the equilibrium; tests/test_rives.py checks the exact one against finite
differences of e under a small rotation of C.

Used by the law (controllers.rives), the learned law (controllers.ann.law) and the training
and report code; the per-frame inputs are validated at the ports, so nothing here re-checks
them except the name of the row form.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from common.jit import njit
from controllers.ibvs import least_squares
from vision.camera import PinholeCamera
from vision.epipolar import relative_pose_from_essential
from vision.normalization import hartley_normalize_pair, similarity_matrix

ROW_FORMS = ("exact", "egt")
MIN_EPIPOLAR_POINTS = 8
_GESVD = lapack.dgesvd


def epipolar_rows(Fn: np.ndarray, xy: np.ndarray,
                  form: str = "exact") -> tuple[np.ndarray, np.ndarray]:
    """e (..., N) and the rows L = de/dw_C (..., N, 3) for a camera angular velocity w_C
    expressed in C (rad/s), for Fn (..., 3, 3) and normalized current points xy (..., N, 2)
    (one frame, or a batch with leading dimensions).

    form "egt": (Fn x~_i)[0:2] . L_w(x_i, y_i) (the toolbox's row, F held constant);
    form "exact": plus e_i (y_i, -x_i, 0), the true derivative of e under a camera rotation.
    One product l_i = Fn x~_i gives both e and L.
    """
    if form not in ROW_FORMS:
        raise ValueError(f"epipolar_rows: form {form!r}, expected 'exact' or 'egt'")
    if Fn.ndim == 2 and xy.ndim == 2:
        return frame_rows_kernel(Fn, xy, form == "exact")
    xh = np.ones(xy.shape[:-1] + (3,))
    xh[..., :2] = xy
    lines = np.matmul(xh, np.swapaxes(Fn, -1, -2))
    e = (xh * lines).sum(axis=-1)
    x, y = xy[..., 0], xy[..., 1]
    xy_ = x * y
    lu, lv = lines[..., 0], lines[..., 1]
    L = np.empty(xy.shape[:-1] + (3,))
    L[..., 0] = lu * xy_ + lv * (1.0 + y * y)
    L[..., 1] = lu * -(1.0 + x * x) + lv * -xy_
    L[..., 2] = lu * y + lv * -x
    if form == "exact":
        L[..., 0] += e * y
        L[..., 1] -= e * x
    return e, L


@njit
def frame_rows_kernel(Fn: np.ndarray, xy: np.ndarray, exact: bool):
    """epipolar_rows of one frame, compiled: Fn (3, 3), xy (N, 2) -> (e (N,), L (N, 3)).
    Per mark, l = Fn (x, y, 1), e = (x l_u + y l_v) + l_w and
    L = (l_u x y + l_v (1 + y^2), -l_u (1 + x^2) - l_v x y, l_u y - l_v x), plus
    (e y, -e x, 0) for the exact form."""
    n = xy.shape[0]
    e = np.empty(n)
    L = np.empty((n, 3))
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        lu = Fn[0, 0] * x + Fn[0, 1] * y + Fn[0, 2]
        lv = Fn[1, 0] * x + Fn[1, 1] * y + Fn[1, 2]
        lw = Fn[2, 0] * x + Fn[2, 1] * y + Fn[2, 2]
        ei = (x * lu + y * lv) + lw
        xy_ = x * y
        r0 = lu * xy_ + lv * (1.0 + y * y)
        r1 = lu * -(1.0 + x * x) + lv * -xy_
        if exact:
            r0 += ei * y
            r1 -= ei * x
        e[i] = ei
        L[i, 0], L[i, 1], L[i, 2] = r0, r1, lu * y + lv * -x
    return e, L


def rotation_error(Fn: np.ndarray, xy: np.ndarray,
                   form: str = "exact") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotational task error phi1 = L^+ e (3,) rad (QR least squares), with e (N,) and
    L (N, 3) of epipolar_rows, for a finite Fn (3, 3) and points xy (N, 2)."""
    e, L = epipolar_rows(Fn, xy, form)
    return least_squares(L, e), e, L


def rotation_from_fundamental(
    Fn: np.ndarray, xy: np.ndarray, xy_desired: np.ndarray
) -> tuple[np.ndarray, int]:
    """R_CdC (3, 3) recovered from Fn (treated as an essential matrix) by cheirality, and the
    number of marks triangulated in front of both cameras. Raises VisionError if degenerate."""
    R, _, n_front = relative_pose_from_essential(Fn, xy, xy_desired)
    return R, n_front


def _svd_full(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full SVD of a finite A by LAPACK gesvd (numpy's if it fails to converge)."""
    U, s, Vt, info = _GESVD(A, compute_uv=1, full_matrices=1)
    return (U, s, Vt) if info == 0 else np.linalg.svd(A, full_matrices=True)


def essential_deviation(E: np.ndarray) -> float:
    """How far E (3, 3) is from an essential matrix: (s1 - s2 + s3) / s1 (0 for one)."""
    s = np.linalg.svd(E, compute_uv=False)
    return float((s[0] - s[1] + s[2]) / s[0]) if s[0] > 0 else 1.0


def estimate_essential_pencil(
    xy: np.ndarray,
    xy_desired: np.ndarray,
    rank_tol: float = 1e-6,
    degeneracy_tol: float = 0.5,
    essential_tol: float = 0.1,
) -> np.ndarray | None:
    """Calibrated estimate of E, x_d^T E x_a = 0, from normalized points (N, 2), N >= 7.

    Unlike the linear 8-point it also works when the design matrix has rank 7, as for the
    8 corners of an exact box: they lie on the quadrics x^2 = a^2, y^2 = b^2, z^2 = c^2
    (target frame), so their 8 epipolar rows span only 7 dimensions and F is one member of a
    pencil F1 + a F2 (the 7-point situation). The members of rank 2 are the real roots of
    det(F1 + a F2) = 0; the true one is the (calibrated) essential one, so the root with the
    smallest essential_deviation is returned, projected onto singular values (1, 1, 0).
    Returns None when the null space is 3-D or more (zero baseline, planar marks:
    max(s8, rank_tol s1) / s7 > degeneracy_tol on Hartley-normalized rows, or all marks
    at one point in an image) or no member is essential within essential_tol.
    """
    if len(xy) < 7:
        return None
    # Both images Hartley-normalized (vision.normalization), homogeneous: H = [x1n 1 x2n 1].
    H, (ax, ay, bx, by), sa, sb, ok = hartley_normalize_pair(
        np.asarray(xy, float), np.asarray(xy_desired, float))
    if not ok:
        return None
    A = (H[:, 3:, None] * H[:, None, :3]).reshape(len(H), 9)  # rows for vec(F), row-major
    _, s, Vt = _svd_full(A)
    sv = np.zeros(9)
    sv[: s.size] = s
    if sv[6] <= 0 or max(sv[7], rank_tol * sv[0]) / sv[6] > degeneracy_tol:
        return None
    T1 = similarity_matrix(np.array([ax, ay]), sa)
    T2 = similarity_matrix(np.array([bx, by]), sb)
    G1, G2 = (T2.T @ Vt[i].reshape(3, 3) @ T1 for i in (-1, -2))
    a = np.array([-1.0, 0.0, 1.0, 2.0])
    coeffs = np.polyfit(a, [np.linalg.det(G1 + ai * G2) for ai in a], 3)
    roots = np.roots(coeffs)  # empty for an all-zero cubic
    candidates = [G2] + [G1 + r.real * G2 for r in roots if abs(r.imag) <= 1e-9 * (1 + abs(r))]
    scores = [essential_deviation(C) for C in candidates]
    best = candidates[int(np.argmin(scores))]
    if min(scores) > essential_tol:
        return None
    U, _, Vt_e = np.linalg.svd(best)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt_e


def normalized_fundamental(
    F: np.ndarray | None,
    epipolar_valid: bool,
    uv: np.ndarray,
    uv_desired: np.ndarray,
    visible: np.ndarray,
    camera: PinholeCamera,
) -> tuple[np.ndarray | None, str]:
    """The normalized Fn (x_d^T Fn x_a = 0, ||Fn||_F = 1) the law uses this frame, and where
    it came from (the law is invariant to the scale and sign of Fn; the unit norm only makes
    ||e|| comparable between frames).

    "estimator": the loop's 8-point F (pixels) when it is valid and >= 8 marks are visible,
    Fn = K^T F K. "pencil": otherwise estimate_essential_pencil on the visible marks (see
    there). "": neither is usable (Fn is None).
    """
    m = np.asarray(visible, dtype=bool)
    n_vis = int(np.count_nonzero(m))
    if n_vis < MIN_EPIPOLAR_POINTS:
        return None, ""
    if epipolar_valid and F is not None:
        Fn, usable = unit_normalized_fundamental_kernel(
            np.asarray(F, float).reshape(3, 3), camera.fx, camera.fy, camera.cx, camera.cy)
        if usable:
            return Fn, "estimator"
    if n_vis < m.shape[0]:
        uv, uv_desired = uv[m], uv_desired[m]
    E = estimate_essential_pencil(camera.to_normalized_unchecked(uv),
                                  camera.to_normalized_unchecked(uv_desired))
    return (E / np.linalg.norm(E), "pencil") if E is not None else (None, "")


@njit
def unit_normalized_fundamental_kernel(F: np.ndarray, fx: float, fy: float, cx: float,
                                       cy: float):
    """(Fn (3, 3), usable): Fn = K^T F K / ||K^T F K||_F for F (3, 3) px and
    K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (vision.epipolar.fundamental_to_normalized,
    K known good), written out: M = F K has columns (fx F_0, fy F_1, cx F_0 + cy F_1 + F_2)
    (F_j: F's column j), and Fn's rows are (fx M^0, fy M^1, cx M^0 + cy M^1 + M^2) (M^i: M's
    row i). usable: F finite and not all zero (else Fn is zeros)."""
    Fn = np.zeros((3, 3))
    nonzero = False
    for i in range(3):
        for j in range(3):
            if not math.isfinite(F[i, j]):
                return Fn, False
            nonzero = nonzero or F[i, j] != 0.0
    if not nonzero:
        return Fn, False
    M = np.empty((3, 3))
    for k in range(3):
        M[k, 0] = fx * F[k, 0]
        M[k, 1] = fy * F[k, 1]
        M[k, 2] = cx * F[k, 0] + cy * F[k, 1] + F[k, 2]
    norm2 = 0.0
    for j in range(3):
        Fn[0, j] = fx * M[0, j]
        Fn[1, j] = fy * M[1, j]
        Fn[2, j] = cx * M[0, j] + cy * M[1, j] + M[2, j]
        norm2 += Fn[0, j] * Fn[0, j] + Fn[1, j] * Fn[1, j] + Fn[2, j] * Fn[2, j]
    norm = math.sqrt(norm2)
    for i in range(3):
        for j in range(3):
            Fn[i, j] /= norm
    return Fn, True
