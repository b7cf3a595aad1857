"""The target's pose in the camera frame from one image: PnP on the known mark model.

Pure numpy, no OpenCV at run time. Given the marks' positions p_TM (N, 3) m in the target
frame T and their pixels uv (N, 2) px in a calibrated pinhole camera C, find X_CT (4x4) such
that project(X_CT p_TM) ~ uv, minimising the reprojection error in pixels.

Method (why not cv2.solvePnP: one more compiled run-time dependency for 8 points, and the
loop always has last frame's pose to start from, which a Gauss-Newton step uses directly):
  1. initial pose: ``X_CT_guess`` if given (the previous frame's estimate), else the
     calibrated DLT: [R | t] from >= 6 non-coplanar marks in normalized coordinates (12
     unknowns, SVD), R projected onto SO(3), scale from its singular values;
  2. refinement: Levenberg-Marquardt on the pixel residuals over a left perturbation of X_CT,
     p_C -> p_C + v + w x p_C, a few iterations.
The estimate is refused (``ok`` False, ``X_CT`` None, ``reason`` says why) below 4 visible
marks, with < 6 marks and no guess, on a degenerate (coplanar) DLT, if the refinement does
not converge (a far warm start: the caller may retry without it), if a mark ends behind the
camera, or if the RMS reprojection error exceeds ``max_rms_px``. The test compares with
OpenCV's solvePnP (tests/test_pose_estimation.py).
"""

from __future__ import annotations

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
_GN_TOL = 1e-7  # m, rad: a step this small moves a mark at 0.5 m by < 2e-7 m
_POSV = lapack.dposv


def _rotation_list(w0: float, w1: float, w2: float) -> np.ndarray:
    """Rodrigues in scalar arithmetic for a small rotation vector (rad)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-24:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([
        [1.0 - b * (w1 * w1 + w2 * w2), b * w0 * w1 - a * w2, b * w0 * w2 + a * w1],
        [b * w0 * w1 + a * w2, 1.0 - b * (w0 * w0 + w2 * w2), b * w1 * w2 - a * w0],
        [b * w0 * w2 - a * w1, b * w1 * w2 + a * w0, 1.0 - b * (w0 * w0 + w1 * w1)]])


def _gauss_newton(
    X: np.ndarray, p: np.ndarray, uv: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, bool, float]:
    """Undamped Gauss-Newton from a close start (the per-frame warm start): (X_CT, converged,
    the squared pixel residual before the last step, px^2: the last step is below _GN_TOL).

    The same model and parametrization as _refine, in fewer array operations; it stops as
    not converged (the caller falls back to _refine) if a step raises the cost or a mark is
    not in front, so it never returns a worse pose than it was given.
    """
    R, t = X[:3, :3], X[:3, 3]
    n = p.shape[0]
    xm = (uv[:, 0] - cam.cx) / cam.fx
    ym = (uv[:, 1] - cam.cy) / cam.fy
    w = np.concatenate((np.full(n, cam.fx), np.full(n, cam.fy)))
    A = np.zeros((6, 2 * n))
    cost = math.inf
    for _ in range(_GN_ITERS):
        pc = p @ R.T
        pc += t
        Z = pc[:, 2]
        if Z.min() <= 1e-9:
            return X, False, cost
        iz = 1.0 / Z
        x = pc[:, 0] * iz
        y = pc[:, 1] * iz
        r = np.concatenate((x - xm, y - ym))
        r *= w
        c = float(r @ r)
        if c > cost:
            return X, False, cost
        cost = c
        A[0, :n] = iz
        A[2, :n] = -x * iz
        xy = x * y
        A[3, :n] = -xy
        A[4, :n] = 1.0 + x * x
        A[5, :n] = -y
        A[1, n:] = iz
        A[2, n:] = -y * iz
        A[3, n:] = -1.0 - y * y
        A[4, n:] = xy
        A[5, n:] = x
        Aw = A * w
        _, d, info = _POSV(Aw @ Aw.T, Aw @ r)  # Cholesky solve of the normal equations
        if info != 0:
            return X, False, cost
        d0, d1, d2, d3, d4, d5 = (-d).tolist()
        dR = _rotation_list(d3, d4, d5)
        X = np.empty((4, 4))
        X[:3, :3] = R = dR @ R
        X[:3, 3] = t = dR @ t + (d0, d1, d2)
        X[3] = (0.0, 0.0, 0.0, 1.0)
        if d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5 < _GN_TOL**2:
            return X, True, cost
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
    n = int(vis.sum())
    if n < MIN_MARKS:
        return _refused(f"{n} visible marks (< {MIN_MARKS})", n)
    pv, uvv = (p, uv) if n == p.shape[0] else (p[vis], uv[vis])
    if X_CT_guess is not None:
        X0 = as_array(X_CT_guess, "X_CT_guess", tail=(4, 4))
        if X0.ndim != 2:
            raise VisionError(f"X_CT_guess: expected shape (4, 4), got {X0.shape}")
    elif n < MIN_MARKS_NO_GUESS:
        return _refused(f"{n} visible marks and no previous pose (< {MIN_MARKS_NO_GUESS})", n)
    else:
        X0 = _dlt(pv, camera.to_normalized_unchecked(uvv))
        if X0 is None:
            return _refused("degenerate DLT (the visible marks are coplanar)", n)
    converged = False
    if X_CT_guess is not None:  # the per-frame path: Gauss-Newton, LM if it falters
        X, converged, cost = _gauss_newton(X0, pv, uvv, camera)
    if not converged:
        X, r, converged = _refine(X0, pv, uvv, camera)
        cost = float(np.sum(r * r))
    if not np.all(np.isfinite(X)):
        return _refused("the refinement diverged (non-finite pose)", n)
    if not converged:
        return _refused(f"the refinement did not converge in {_MAX_ITERS} iterations", n)
    Z = pv @ X[2, :3] + X[2, 3]
    if np.any(Z <= 0.0):
        return _refused("a visible mark is behind the camera in the estimated pose", n)
    rms = math.sqrt(cost / n)
    if rms > max_rms_px:
        return PoseEstimate(None, False, f"RMS reprojection error {rms:.3g} px > {max_rms_px:g}",
                            rms, n)
    return PoseEstimate(X, True, "", rms, n)


def mark_depths(X_CT: np.ndarray, p_TM: np.ndarray) -> np.ndarray:
    """Depths Z (N,) m in camera C of the marks p_TM (N, 3) m (target T) at pose X_CT (4, 4)."""
    return p_TM @ X_CT[2, :3] + X_CT[2, 3]
