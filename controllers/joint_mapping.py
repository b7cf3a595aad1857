"""From a camera twist to arm joint rates (chapter Eq. 35-37), with the safety shaping.

Twists are V_C = (v_C, w_C): the camera's linear (m/s) and angular (rad/s) velocity in W,
expressed in the camera frame C, linear first. J_C(q) (6x6) maps qdot (rad/s) to V_C.
"""

from __future__ import annotations

import numpy as np

from common.jit import njit
from models.kinematics import check_damping_parameters


def task_function(W: np.ndarray, e1: np.ndarray, grad: np.ndarray, beta: float) -> np.ndarray:
    """Eq. 37: phi = W^+ e1 + beta (I - W^+ W) grad.

    W: (m, n) primary-task Jacobian, e1: (m,) primary error, grad: (n,) gradient of the
    secondary cost, beta >= 0. Returns (n,). The secondary term lives in the null space of W,
    so it cannot disturb the primary task.
    """
    W = np.atleast_2d(W)
    W_pinv = np.linalg.pinv(W)
    n = W.shape[1]
    return W_pinv @ e1 + beta * (np.eye(n) - W_pinv @ W) @ grad


def twist_to_joint_rates(
    J_C: np.ndarray, V_C: np.ndarray, sigma_threshold: float = 0.02, max_damping: float = 0.05
) -> tuple[np.ndarray, float, float]:
    """Eq. 35 with damped least squares, qdot = J^T (J J^T + d^2 I)^-1 V_C, for a finite
    float J_C (6, 6) (the plant's camera Jacobian) and V_C (6,). Returns (qdot, d, cond(J_C)).

    The damping d is 0 while the smallest singular value of J_C exceeds `sigma_threshold`
    and grows smoothly to `max_damping` at a singularity (models.kinematics.dls_damping's
    rule; bad parameters are refused). One compiled kernel (dls_solve).
    """
    check_damping_parameters(sigma_threshold, max_damping)
    return dls_solve(J_C, V_C, float(sigma_threshold), float(max_damping))


@njit
def dls_solve(J: np.ndarray, V: np.ndarray, sigma_threshold: float, max_damping: float):
    """(qdot, d, cond) of twist_to_joint_rates for J (n, n) finite, V (n,), checked
    parameters, by one-sided Jacobi SVD (Hestenes): plane rotations of J's columns, W = J R,
    R orthogonal, until the columns of W are orthogonal (|w_p . w_q| <= 1e-15 |w_p| |w_q|),
    so J = U S R^T with s_k = |w_k|, U = W S^-1. Then cond = s_max / s_min, the damping
    d = max_damping sqrt(1 - (s_min / sigma_threshold)^2) below the threshold (else 0), and
    qdot = R S (S^2 + d^2)^-1 U^T V = sum_k r_k (w_k . V) / (s_k^2 + d^2); with d = 0 the
    pseudo-inverse, singular values at or below 1e-15 s_max dropped as numpy's pinv does."""
    m, n = J.shape
    W = J.copy()
    R = np.eye(n)
    for _ in range(60):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = beta = gamma = 0.0
                for i in range(m):
                    alpha += W[i, p] * W[i, p]
                    beta += W[i, q] * W[i, q]
                    gamma += W[i, p] * W[i, q]
                if not abs(gamma) > 1e-15 * np.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = np.copysign(1.0, zeta) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for i in range(m):
                    wp, wq = W[i, p], W[i, q]
                    W[i, p], W[i, q] = c * wp - s * wq, s * wp + c * wq
                for i in range(n):
                    rp, rq = R[i, p], R[i, q]
                    R[i, p], R[i, q] = c * rp - s * rq, s * rp + c * rq
        if not rotated:
            break
    s2 = np.empty(n)  # s_k^2
    for k in range(n):
        acc = 0.0
        for i in range(m):
            acc += W[i, k] * W[i, k]
        s2[k] = acc
    s_max, s_min = np.sqrt(s2.max()), np.sqrt(s2.min())
    d = 0.0
    if s_min < sigma_threshold:
        r = s_min / sigma_threshold
        d = max_damping * np.sqrt(1.0 - r * r)
    cond = s_max / s_min if s_min > 0.0 else np.inf
    qdot = np.zeros(n)
    for k in range(n):
        if d == 0.0:
            if np.sqrt(s2[k]) <= 1e-15 * s_max:
                continue
            den = s2[k]
        else:
            den = s2[k] + d * d
            if not den > 0.0:
                continue
        acc = 0.0
        for i in range(m):
            acc += W[i, k] * V[i]
        y = acc / den
        for j in range(n):
            qdot[j] += R[j, k] * y
    return qdot, d, cond


def limit_joint_rates(
    q: np.ndarray,
    qdot: np.ndarray,
    limits: np.ndarray,
    period_s: float,
    margin_rad: float = 0.05,
    velocity_limits: np.ndarray | None = None,
) -> tuple[np.ndarray, bool]:
    """Keep one control period's motion inside the joint limits and the velocity limits.

    A rate that would carry joint i past (limit - margin) within `period_s` is clamped so the
    joint stops at the margin. Velocity limits scale the whole vector uniformly (the direction
    of motion in joint space is kept). Returns (qdot, clamped?). One compiled kernel
    (limit_rates).
    """
    f = np.float64
    q, qdot, limits = np.asarray(q, f), np.asarray(qdot, f), np.asarray(limits, f)
    n = limits.shape[0]
    if velocity_limits is not None:
        v = np.asarray(velocity_limits, f)
    else:
        v = _NO_VELOCITY_LIMITS if n == 6 else np.full(n, np.inf)
    if q.shape != (n,) or qdot.shape != (n,) or limits.shape != (n, 2) or v.shape != (n,):
        raise ValueError(f"limit_joint_rates: q {q.shape}, qdot {qdot.shape}, limits "
                         f"{limits.shape} and velocity limits {v.shape} must be (n,), (n,), "
                         f"(n, 2), (n,)")
    return limit_rates(q, qdot, limits, float(period_s), float(margin_rad), v)


_NO_VELOCITY_LIMITS = np.full(6, np.inf)
_NO_VELOCITY_LIMITS.setflags(write=False)


@njit
def limit_rates(q: np.ndarray, qdot: np.ndarray, limits: np.ndarray, period_s: float,
                margin_rad: float, velocity_limits: np.ndarray):
    """(qdot, clamped) of limit_joint_rates, q, qdot (n,), limits (n, 2) rad, velocity
    limits (n,) rad/s (inf: none). With lo, hi = limits -+ margin: if any q + qdot T leaves
    [lo, hi], every rate is clipped to [min(lo - q, 0) / T, max(hi - q, 0) / T]; then the
    vector is divided by max |qdot_i| / v_i when that exceeds 1."""
    n = q.shape[0]
    rates = qdot.copy()
    clamped = False
    for i in range(n):
        q_next = q[i] + rates[i] * period_s
        if q_next > limits[i, 1] - margin_rad or q_next < limits[i, 0] + margin_rad:
            clamped = True
            break
    if clamped:
        for i in range(n):
            lo, hi = limits[i, 0] + margin_rad, limits[i, 1] - margin_rad
            rates[i] = min(max(rates[i], min(lo - q[i], 0.0) / period_s),
                           max(hi - q[i], 0.0) / period_s)
    ratio = 0.0
    for i in range(n):
        ratio = max(ratio, abs(rates[i]) / velocity_limits[i])
    if ratio > 1.0:
        for i in range(n):
            rates[i] = rates[i] / ratio
    return rates, clamped
