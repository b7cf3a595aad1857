"""From a camera twist to arm joint rates (chapter Eq. 35-37), with the safety shaping.

Twists are V_C = (v_C, w_C): the camera's linear (m/s) and angular (rad/s) velocity in W,
expressed in the camera frame C, linear first. J_C(q) (6x6) maps qdot (rad/s) to V_C.
"""

from __future__ import annotations

import numpy as np

from models.kinematics import dls_damping, svd_unchecked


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
    and grows smoothly to `max_damping` at a singularity (models.kinematics.dls_damping, which
    refuses bad parameters). One SVD J = U S V^T gives cond(J), the damping and
    qdot = V S (S^2 + d^2)^-1 U^T V_C (with d = 0 the pseudo-inverse, singular values below
    1e-15 s1 dropped as numpy's pinv does).
    """
    U, s, Vt = svd_unchecked(J_C)
    s0, s5 = float(s[0]), float(s[5])
    d = dls_damping(s5, sigma_threshold, max_damping)
    cond = s0 / s5 if s5 > 0.0 else float("inf")
    if d == 0.0 and s5 > 1e-15 * s0:
        inv = 1.0 / s
    else:
        den = s * s + d * d
        keep = s > 1e-15 * s0 if d == 0.0 else den > 0.0
        inv = np.where(keep, s / np.where(keep, den, 1.0), 0.0)
    return Vt.T @ (inv * (V_C @ U)), d, cond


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
    of motion in joint space is kept). Returns (qdot, clamped?).
    """
    # Six joints: scalar Python (the same IEEE operations as the array form, in a few
    # microseconds instead of ~15 numpy calls on the per-frame path).
    qs, rates = np.asarray(q, dtype=float).tolist(), np.asarray(qdot, dtype=float).tolist()
    bounds = [(lo + margin_rad, hi - margin_rad) for lo, hi in limits.tolist()]
    clamped = False
    for qi, ri, (lo, hi) in zip(qs, rates, bounds, strict=True):
        q_next = qi + ri * period_s
        if q_next > hi or q_next < lo:
            clamped = True
            break
    if clamped:
        rates = [min(max(ri, min(lo - qi, 0.0) / period_s), max(hi - qi, 0.0) / period_s)
                 for qi, ri, (lo, hi) in zip(qs, rates, bounds, strict=True)]
    if velocity_limits is not None:
        ratio = max(abs(ri) / vi for ri, vi in zip(rates, velocity_limits.tolist(), strict=True))
        if ratio > 1.0:
            rates = [ri / ratio for ri in rates]
    return np.array(rates), clamped
