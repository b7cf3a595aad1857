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
    qdot, d, cond = dls_solve(J_C, V_C, float(sigma_threshold), float(max_damping))
    return qdot, d, cond


@njit
def dls_solve(J: np.ndarray, V: np.ndarray, sigma_threshold: float, max_damping: float):
    """(qdot, d, cond) of twist_to_joint_rates for J (6, 6) finite, V (6,), checked
    parameters. One SVD J = U S V^T (LAPACK gesdd) gives cond(J) = s1 / s6, the damping
    d = max_damping sqrt(1 - (s6 / sigma_threshold)^2) below the threshold (else 0) and
    qdot = V S (S^2 + d^2)^-1 U^T V_C; with d = 0 the pseudo-inverse, singular values
    below 1e-15 s1 dropped as numpy's pinv does."""
    U, s, Vt = np.linalg.svd(J)
    n = s.shape[0]
    s0, s5 = s[0], s[n - 1]
    d = 0.0
    if s5 < sigma_threshold:
        r = s5 / sigma_threshold
        d = max_damping * np.sqrt(1.0 - r * r)
    cond = s0 / s5 if s5 > 0.0 else np.inf
    y = np.zeros(n)  # S (S^2 + d^2)^-1 U^T V
    for k in range(n):
        if d == 0.0:
            if s[k] <= 1e-15 * s0:
                continue
            inv = 1.0 / s[k]
        else:
            den = s[k] * s[k] + d * d
            if not den > 0.0:
                continue
            inv = s[k] / den
        acc = 0.0
        for i in range(U.shape[0]):
            acc += V[i] * U[i, k]
        y[k] = inv * acc
    qdot = np.zeros(Vt.shape[1])
    for j in range(Vt.shape[1]):
        acc = 0.0
        for k in range(n):
            acc += Vt[k, j] * y[k]
        qdot[j] = acc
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
    v = _NO_VELOCITY_LIMITS if velocity_limits is None else np.asarray(velocity_limits, f)
    qdot, clamped = limit_rates(np.asarray(q, f), np.asarray(qdot, f), np.asarray(limits, f),
                                float(period_s), float(margin_rad), v)
    return qdot, clamped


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
