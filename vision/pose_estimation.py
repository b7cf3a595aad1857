"""The target's pose in the camera frame from one image: PnP on the known mark model.

Pure numpy, no OpenCV at run time. Given the marks' positions p_TM (N, 3) m in the target
frame T and their pixels uv (N, 2) px in a calibrated pinhole camera C, find X_CT (4x4) such
that project(X_CT p_TM) ~ uv, minimising the reprojection error in pixels.

Method (why not cv2.solvePnP: one more compiled run-time dependency for 8 points, and the
loop always has last frame's pose to start from, which a Gauss-Newton step uses directly):
  1. initial pose: ``X_CT_guess`` if given (the previous frame's estimate), else the
     calibrated DLT: [R | t] from >= 6 non-coplanar marks in normalized coordinates (12
     unknowns, SVD), R projected onto SO(3), scale from its singular values;
  2. refinement over a left perturbation of X_CT, p_C -> p_C + v + w x p_C: from a warm
     start undamped Gauss-Newton in a few array products per iteration (the per-frame path,
     usually two iterations: ~40 us a frame, benchmarks/depth_estimate.py), Levenberg-
     Marquardt on the pixel residuals from the DLT or when Gauss-Newton falters.
The per-frame path (vision.depth_source) calls ``estimate_target_pose_unchecked``; the
public ``estimate_target_pose`` checks its inputs, then calls it.
The estimate is refused (``ok`` False, ``X_CT`` None, ``reason`` says why) below 4 visible
marks, with < 6 marks and no guess, on a degenerate (coplanar) DLT, if the refinement does
not converge (a far warm start: the caller may retry without it), if a mark ends behind the
camera, or if the RMS reprojection error exceeds ``max_rms_px``. The test compares with
OpenCV's solvePnP (tests/test_pose_estimation.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from vision._checks import as_array, check_positive_scalar
from vision.camera import PinholeCamera
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError

__all__ = [
    "MIN_MARKS",
    "MIN_MARKS_NO_GUESS",
    "PoseEstimate",
    "check_pose_model",
    "estimate_target_pose",
    "estimate_target_pose_unchecked",
    "mark_depths",
]

MIN_MARKS = 4  # fewest visible marks with which a pose is estimated (from a guess)
MIN_MARKS_NO_GUESS = 6  # fewest for the DLT initialisation (no previous pose)
_MAX_ITERS = 20
_STEP_TOL = 1e-9  # converged when |delta| (m, rad) falls below this


@dataclass(frozen=True)
class PoseEstimate:
    """One PnP result: X_CT (4, 4) target T in camera C (None when not ok), ok, why not,
    the RMS reprojection error over the marks used (px; inf when not estimated) and their
    count."""

    X_CT: np.ndarray | None
    ok: bool
    reason: str
    rms_px: float
    n_used: int


def check_pose_model(p_TM: np.ndarray, name: str = "target marks") -> np.ndarray:
    """Return p_TM (N, 3) m if a pose can be estimated from it: >= 6 marks, not coplanar.

    Raises InsufficientPointsError / DegenerateGeometryError naming ``name`` otherwise (the
    load-time check of ``sensing.depth: estimated``).
    """
    p = as_array(p_TM, name, tail=(3,))
    if p.ndim != 2 or p.shape[0] < MIN_MARKS_NO_GUESS:
        raise InsufficientPointsError(
            f"{name}: a pose needs at least {MIN_MARKS_NO_GUESS} marks, got shape {p.shape}"
        )
    c = p - p.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-6 * s[0]:
        raise DegenerateGeometryError(
            f"{name}: the marks are coplanar or collinear (singular values {s}); the DLT "
            "initialisation of the pose is undetermined"
        )
    return p


def _refused(reason: str, n: int) -> PoseEstimate:
    return PoseEstimate(None, False, reason, math.inf, n)


def _dlt(p: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
    """Calibrated DLT: X_CT (4, 4) from p (n, 3) m and normalized xy (n, 2); None if degenerate."""
    c = p.mean(axis=0)
    d = p - c
    s = math.sqrt(float(np.mean(np.sum(d * d, axis=1)))) or 1.0
    q = d / s
    n = q.shape[0]
    A = np.zeros((2 * n, 12))
    qh = np.hstack([q, np.ones((n, 1))])
    A[0::2, 0:4] = qh
    A[0::2, 8:12] = -xy[:, :1] * qh
    A[1::2, 4:8] = qh
    A[1::2, 8:12] = -xy[:, 1:] * qh
    _, sv, Vt = np.linalg.svd(A)
    if sv[-2] <= 1e-9 * sv[0]:
        return None
    P = Vt[-1].reshape(3, 4)
    # Undo the normalization: P_q [q; 1] = P_q [(p - c)/s; 1] = P [p; 1].
    M = P[:, :3] / s
    t = P[:, 3] - M @ c
    if M[2] @ c + t[2] < 0.0:  # the centroid must be in front of the camera
        M, t = -M, -t
    U, S, Vt3 = np.linalg.svd(M)
    R = U @ Vt3
    if np.linalg.det(R) < 0.0:
        return None
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = t / S.mean()
    return X


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues for a rotation vector w (3,) rad (unchecked)."""
    th = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / (th * th)) * (K @ K)


def _residual(
    R: np.ndarray, t: np.ndarray, p: np.ndarray, uv: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray]:
    pc = p @ R.T + t
    Z = pc[:, 2]
    Zs = np.where(Z > 1e-9, Z, 1e-9)
    r = np.empty((p.shape[0], 2))
    r[:, 0] = cam.fx * pc[:, 0] / Zs + cam.cx - uv[:, 0]
    r[:, 1] = cam.fy * pc[:, 1] / Zs + cam.cy - uv[:, 1]
    return pc, r


def _refine(
    X: np.ndarray, p: np.ndarray, uv: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Levenberg-Marquardt on the pixel residuals; returns (X_CT, residuals (n, 2) px,
    converged: the last step was below _STEP_TOL or no step lowers the cost any more)."""
    R, t = X[:3, :3].copy(), X[:3, 3].copy()
    pc, r = _residual(R, t, p, uv, cam)
    cost = float(np.sum(r * r))
    lam = 1e-6
    n = p.shape[0]
    J = np.zeros((2 * n, 6))
    converged = False
    for _ in range(_MAX_ITERS):
        X_, Y_, Z_ = pc[:, 0], pc[:, 1], np.maximum(pc[:, 2], 1e-9)
        iz = 1.0 / Z_
        ax, ay = cam.fx * iz, cam.fy * iz
        x, y = X_ * iz, Y_ * iz
        # d(u)/d(v, w) with p_C' = p_C + v + w x p_C (rows: the interaction matrix in px).
        J[0::2, 0] = ax
        J[0::2, 2] = -ax * x
        J[0::2, 3] = -cam.fx * x * y
        J[0::2, 4] = cam.fx * (1.0 + x * x)
        J[0::2, 5] = -cam.fx * y
        J[1::2, 1] = ay
        J[1::2, 2] = -ay * y
        J[1::2, 3] = -cam.fy * (1.0 + y * y)
        J[1::2, 4] = cam.fy * x * y
        J[1::2, 5] = cam.fy * x
        rf = r.reshape(-1)
        H = J.T @ J
        g = J.T @ rf
        while True:
            Hd = H + lam * np.diag(np.diag(H) + 1e-12)
            try:
                d = -np.linalg.solve(Hd, g)
            except np.linalg.LinAlgError:
                return np.block([[R, t[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]), r, False
            dR = _rotation(d[3:])
            R2 = dR @ R
            t2 = dR @ t + d[:3]
            pc2, r2 = _residual(R2, t2, p, uv, cam)
            cost2 = float(np.sum(r2 * r2))
            if cost2 <= cost or lam > 1e6:
                break
            lam *= 10.0
        if cost2 > cost:  # no step lowers the cost: at the minimum (to rounding)
            converged = True
            break
        R, t, pc, r, cost = R2, t2, pc2, r2, cost2
        lam = max(lam * 0.1, 1e-9)
        if float(d @ d) < _STEP_TOL**2:
            converged = True
            break
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = t
    return X, r, converged


_GN_ITERS = 6
# When the per-frame Gauss-Newton stops (m, rad). From the previous frame's pose the steps
# shrink as ~5e-3, ~1e-5, ~3e-8 (the case study, 0.5 px noise: linear convergence, the
# ratio of successive steps rho ~ 2e-3; without noise quadratic). After a step s with
# rho = s / (previous step) < 1/2 the pose is ~ s rho / (1 - rho) from the minimum (the
# a-posteriori estimate of a linearly converging iteration): it stops when that is below
# _GN_TOL, or after any step below _GN_STEP_TOL (the first one has no rho).
_GN_TOL = 1e-7
_GN_STEP_TOL = 1e-5
_POSV = lapack.dposv


@functools.lru_cache(maxsize=16)
def _gn_coefficients(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """C (18, 14): one mark's weighted Jacobian rows and residuals [fx J_u, r_u, fy J_v, r_v]
    (px per m or rad, px) as a linear map of O = [vec(V V^T) (16), u, v], V = [x, y, 1, 1/Z].

    With p_C' = p_C + v + w x p_C the rows of the interaction matrix are
    J_u = [1/Z, 0, -x/Z, -xy, 1 + x^2, -y], J_v = [0, 1/Z, -y/Z, -(1 + y^2), xy, x], and
    r_u = fx x + cx - u, r_v = fy y + cy - v: every entry is a sum of products V_a V_b.
    """
    X, Y, ONE, IZ = range(4)

    def o(a: int, b: int) -> int:
        return 4 * a + b

    C = np.zeros((18, 14))
    for col, terms, f in (
        (0, ((IZ, ONE),), fx), (2, ((X, IZ),), -fx), (3, ((X, Y),), -fx),
        (4, ((ONE, ONE), (X, X)), fx), (5, ((Y, ONE),), -fx), (6, ((X, ONE),), fx),
        (8, ((IZ, ONE),), fy), (9, ((Y, IZ),), -fy), (10, ((ONE, ONE), (Y, Y)), -fy),
        (11, ((X, Y),), fy), (12, ((X, ONE),), fy), (13, ((Y, ONE),), fy),
    ):
        for a, b in terms:
            C[o(a, b), col] = f
    C[o(ONE, ONE), 6] = cx
    C[o(ONE, ONE), 13] = cy
    C[16, 6] = -1.0
    C[17, 13] = -1.0
    return C


def _left_step(v0: float, v1: float, v2: float, w0: float, w1: float, w2: float) -> np.ndarray:
    """The 4x4 left perturbation exp([w]x), v: p -> R(w) p + v (Rodrigues in scalars)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-24:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([
        [1.0 - b * (w1 * w1 + w2 * w2), b * w0 * w1 - a * w2, b * w0 * w2 + a * w1, v0],
        [b * w0 * w1 + a * w2, 1.0 - b * (w0 * w0 + w2 * w2), b * w1 * w2 - a * w0, v1],
        [b * w0 * w2 - a * w1, b * w1 * w2 + a * w0, 1.0 - b * (w0 * w0 + w1 * w1), v2],
        [0.0, 0.0, 0.0, 1.0]])


def _gauss_newton(
    X: np.ndarray, p: np.ndarray, uv: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, bool, float]:
    """Undamped Gauss-Newton from a close start (the per-frame warm start): (X_CT, converged,
    the squared pixel residual before the last step, px^2; converged: see _GN_TOL).

    The same model and parametrization as _refine. Per iteration: the marks in C in one
    product, V = [x, y, 1, 1/Z] per mark, their pairwise products with the pixels (n, 18),
    one product with _gn_coefficients gives every mark's Jacobian rows and residuals, one
    more the normal equations [H g; g^T cost] (7x7), a 6x6 Cholesky solve (LAPACK posv). It
    stops as not converged (the caller falls back to _refine) if a mark is not in front, the
    cost rises or is not finite, or the normal equations are singular, so it never returns a
    worse pose than it was given.
    """
    n = p.shape[0]
    ph = np.empty((n, 4))
    ph[:, :3] = p
    ph[:, 3] = 1.0
    O = np.empty((n, 18))
    O[:, 16:] = uv
    VV = O[:, :16].reshape(n, 4, 4)  # a view: the products are written into O
    C = _gn_coefficients(cam.fx, cam.fy, cam.cx, cam.cy)
    cost = math.inf
    prev = 0.0  # the previous step's size (none yet)
    for _ in range(_GN_ITERS):
        W = ph.dot(X.T)  # (n, 4): [X, Y, Z, 1] in C
        if W[:, 2].min() <= 1e-9:  # a mark not in front: not this method's case
            return X, False, cost
        V = W / W[:, 2:3]
        np.multiply(V[:, :, None], V[:, None, :], out=VV)
        A = O.dot(C).reshape(2 * n, 7)  # rows [fx J_u, r_u], [fy J_v, r_v] per mark
        G = A.T.dot(A)
        c = float(G[6, 6])
        if not c <= cost or not math.isfinite(c):
            return X, False, cost
        cost = c
        _, d, info = _POSV(G[:6, :6], G[:6, 6])  # H d = J^T r; the step is -d
        if info != 0:
            return X, False, cost
        d0, d1, d2, d3, d4, d5 = d.tolist()
        X = _left_step(-d0, -d1, -d2, -d3, -d4, -d5).dot(X)
        step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5)
        rho = step / prev if prev > 0.0 else 1.0
        if step < _GN_STEP_TOL or (rho < 0.5 and step * rho < _GN_TOL * (1.0 - rho)):
            return X, True, cost
        prev = step
    return X, False, cost


def estimate_target_pose(
    p_TM: np.ndarray,
    uv: np.ndarray,
    visible: np.ndarray,
    camera: PinholeCamera,
    X_CT_guess: np.ndarray | None = None,
    max_rms_px: float = 5.0,
) -> PoseEstimate:
    """The target pose X_CT from the visible marks' pixels; see the module docstring.

    p_TM (N, 3) m marks in T, uv (N, 2) px (rows of hidden marks are ignored, may be any
    finite value), visible (N,) bool, camera the intrinsics the controller believes,
    X_CT_guess (4, 4) a warm start (the previous estimate) or None, max_rms_px the largest
    RMS reprojection error accepted. Bad shapes or non-finite input raise VisionError; an
    estimate that cannot be made returns ``ok`` False with the reason.
    """
    p = as_array(p_TM, "p_TM", tail=(3,))
    uv = as_array(uv, "uv", tail=(2,))
    vis = np.asarray(visible, dtype=bool)
    if p.ndim != 2 or uv.shape != (p.shape[0], 2) or vis.shape != (p.shape[0],):
        raise VisionError(
            f"p_TM {p.shape}, uv {uv.shape}, visible {vis.shape}: expected (N, 3), (N, 2), (N,)"
        )
    max_rms_px = check_positive_scalar(max_rms_px, "max_rms_px")
    X0 = None
    if X_CT_guess is not None:
        X0 = as_array(X_CT_guess, "X_CT_guess", tail=(4, 4))
        if X0.ndim != 2:
            raise VisionError(f"X_CT_guess: expected shape (4, 4), got {X0.shape}")
    return estimate_target_pose_unchecked(p, uv, vis, camera, X0, max_rms_px)


def estimate_target_pose_unchecked(
    p_TM: np.ndarray,
    uv: np.ndarray,
    visible: np.ndarray,
    camera: PinholeCamera,
    X_CT_guess: np.ndarray | None,
    max_rms_px: float,
) -> PoseEstimate:
    """:func:`estimate_target_pose` without its input checks, for the per-frame path
    (vision.depth_source.sense_depth): p_TM (N, 3) m, uv (N, 2) px float arrays finite on the
    visible rows (the caller's contract: the Drake loop checks its input ports, the kinematic
    path projects finite marks), visible (N,) bool, X_CT_guess (4, 4) or None, max_rms_px > 0.
    """
    n = int(np.count_nonzero(visible))
    if n < MIN_MARKS:
        return _refused(f"{n} visible marks (< {MIN_MARKS})", n)
    pv, uvv = (p_TM, uv) if n == p_TM.shape[0] else (p_TM[visible], uv[visible])
    converged = False
    if X_CT_guess is not None:  # the per-frame path: Gauss-Newton, LM if it falters
        X0 = X_CT_guess
        X, converged, cost = _gauss_newton(X0, pv, uvv, camera)
    elif n < MIN_MARKS_NO_GUESS:
        return _refused(f"{n} visible marks and no previous pose (< {MIN_MARKS_NO_GUESS})", n)
    else:
        X0 = _dlt(pv, camera.to_normalized_unchecked(uvv))
        if X0 is None:
            return _refused("degenerate DLT (the visible marks are coplanar)", n)
    if not converged:
        X, r, converged = _refine(X0, pv, uvv, camera)
        cost = float(np.sum(r * r))
        if not np.all(np.isfinite(X)):
            return _refused("the refinement diverged (non-finite pose)", n)
    if not converged:
        return _refused(f"the refinement did not converge in {_MAX_ITERS} iterations", n)
    Z = pv.dot(X[2, :3])
    if Z.min() + X[2, 3] <= 0.0:
        return _refused("a visible mark is behind the camera in the estimated pose", n)
    rms = math.sqrt(cost / n)
    if rms > max_rms_px:
        return PoseEstimate(None, False, f"RMS reprojection error {rms:.3g} px > {max_rms_px:g}",
                            rms, n)
    return PoseEstimate(X, True, "", rms, n)


def mark_depths(X_CT: np.ndarray, p_TM: np.ndarray) -> np.ndarray:
    """Depths Z (N,) m in camera C of the marks p_TM (N, 3) m (target T) at pose X_CT (4, 4)."""
    return p_TM @ X_CT[2, :3] + X_CT[2, 3]
