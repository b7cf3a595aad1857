"""Classic image-based visual servoing (chapter Eq. 34-37, 46).

Camera twist V_C = -lambda L^+ (s - s*) with the point interaction matrix L (pixel form,
Eq. 46), then joint rates through the PUMA's camera Jacobian by damped least squares.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from common.jit import njit
from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    finite_or_zero,
    record_visibility,
)
from controllers.gain_schedule import GainSchedule, normalized_image_error
from controllers.joint_mapping import (
    limit_joint_rates,
    task_function,
    twist_to_joint_rates,
)
from models.kinematics import PumaKinematics
from models.puma560 import VELOCITY_LIMITS
from vision.camera import PinholeCamera, interaction_matrix
from vision.interaction import pixel_interaction


class DepthPolicy(StrEnum):
    """Which depths build L (ViSP's CURRENT / DESIRED / MEAN)."""

    CURRENT = "current"
    DESIRED = "desired"
    MEAN = "mean"


def ibvs_interaction(
    uv: np.ndarray,
    uv_desired: np.ndarray,
    Z: np.ndarray,
    Z_desired: np.ndarray,
    camera: PinholeCamera,
    policy: DepthPolicy | str,
) -> np.ndarray:
    """The (2N, 6) interaction matrix used by the law under `policy` (a DepthPolicy or its
    value; any other string is refused)."""
    try:
        policy = DepthPolicy(policy)
    except ValueError:
        raise ValueError(f"depth policy {policy!r}: expected one of "
                         f"{[p.value for p in DepthPolicy]}") from None
    if policy is DepthPolicy.CURRENT:
        return interaction_matrix(uv, Z, camera)
    if policy is DepthPolicy.DESIRED:
        return interaction_matrix(uv_desired, Z_desired, camera)
    L = interaction_matrix(uv, Z, camera)
    return 0.5 * (L + interaction_matrix(uv_desired, Z_desired, camera))


def ibvs_twist(
    uv: np.ndarray,
    uv_desired: np.ndarray,
    Z: np.ndarray,
    Z_desired: np.ndarray,
    camera: PinholeCamera,
    gain: float,
    policy: DepthPolicy | str = DepthPolicy.CURRENT,
    secondary_gradient: np.ndarray | None = None,
    secondary_gain: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 34 (+ Eq. 37): V_C = -gain [L^+ e + beta (I - L^+ L) g].

    uv, uv_desired: (N, 2) px; Z, Z_desired: (N,) m; gain: 1/s. The optional secondary
    gradient g (6,) acts only in the null space of L, which is empty for >= 3 points in general
    position. Returns (V_C (6,) as (v_C m/s, w_C rad/s) expressed in C, L (2N, 6)).
    """
    L = ibvs_interaction(uv, uv_desired, Z, Z_desired, camera, policy)
    e = (uv - uv_desired).reshape(-1)
    if secondary_gradient is None or secondary_gain == 0.0:
        return -gain * least_squares(L, e), L
    return -gain * task_function(L, e, secondary_gradient, secondary_gain), L


def ibvs_twist_unchecked(
    uv: np.ndarray,
    uv_desired: np.ndarray,
    Z: np.ndarray,
    Z_desired: np.ndarray,
    camera: PinholeCamera,
    gain: float,
    policy: DepthPolicy,
) -> np.ndarray:
    """ibvs_twist without a secondary task for finite inputs with Z, Z_desired > 0 (the
    per-frame path): V_C = -gain L^+ (s - s*) (6,). One compiled kernel (camera_twist)."""
    return camera_twist(uv, uv_desired, Z, Z_desired, camera.fx, camera.fy, camera.cx,
                        camera.cy, _POLICY_CODE[policy], float(gain))


def ibvs_interaction_unchecked(
    uv: np.ndarray,
    uv_desired: np.ndarray,
    Z: np.ndarray,
    Z_desired: np.ndarray,
    camera: PinholeCamera,
    policy: DepthPolicy,
) -> np.ndarray:
    """ibvs_interaction for finite inputs with Z, Z_desired > 0 (the per-frame path): the
    (2N, 6) L of `policy`. One compiled kernel (policy_interaction)."""
    return policy_interaction(uv, uv_desired, Z, Z_desired, camera.fx, camera.fy, camera.cx,
                              camera.cy, _POLICY_CODE[policy])


_POLICY_CODE = {DepthPolicy.CURRENT: 0, DepthPolicy.DESIRED: 1, DepthPolicy.MEAN: 2}


@njit
def policy_interaction(uv: np.ndarray, uv_desired: np.ndarray, Z: np.ndarray,
                       Z_desired: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                       policy: int) -> np.ndarray:
    """The pixel interaction matrix (2N, 6) of (uv, Z) (policy 0, current), of (uv_desired,
    Z_desired) (1, desired) or their mean 0.5 (L + L*) (2)."""
    if policy == 0:
        return pixel_interaction(uv, Z, fx, fy, cx, cy)
    if policy == 1:
        return pixel_interaction(uv_desired, Z_desired, fx, fy, cx, cy)
    return 0.5 * (pixel_interaction(uv, Z, fx, fy, cx, cy)
                  + pixel_interaction(uv_desired, Z_desired, fx, fy, cx, cy))


@njit
def camera_twist(uv: np.ndarray, uv_desired: np.ndarray, Z: np.ndarray, Z_desired: np.ndarray,
                 fx: float, fy: float, cx: float, cy: float, policy: int,
                 gain: float) -> np.ndarray:
    """-gain L^+ e, e = (uv - uv_desired) row-major (2N,), L (2N, 6) the policy's pixel
    interaction matrix (policy_interaction); L^+ e by qr_least_squares."""
    L = policy_interaction(uv, uv_desired, Z, Z_desired, fx, fy, cx, cy, policy)
    n = uv.shape[0]
    e = np.empty(2 * n)
    for i in range(n):
        e[2 * i] = uv[i, 0] - uv_desired[i, 0]
        e[2 * i + 1] = uv[i, 1] - uv_desired[i, 1]
    return -gain * qr_least_squares(L, e)


def least_squares(L: np.ndarray, e: np.ndarray) -> np.ndarray:
    """L^+ e for a finite L (m, n) and e (m,): Householder QR least squares, the SVD
    pseudo-inverse when L is (nearly) rank-deficient, i.e. |R_ii| <= 1e-8 max |R_jj|, or
    m < n (same result as np.linalg.pinv(L) @ e, where pinv's minimum-norm choice matters).
    One compiled kernel (qr_least_squares)."""
    return qr_least_squares(np.ascontiguousarray(L, dtype=float),
                            np.ascontiguousarray(e, dtype=float))


@njit
def qr_least_squares(L: np.ndarray, e: np.ndarray) -> np.ndarray:
    """least_squares' kernel: Householder reflections H_k = I - tau v v^T (LAPACK's dlarfg
    form, R_kk = -sign(a_kk) ||a_k||) triangularize L and are applied to e, then R x = (Q^T
    e)[:n] by back substitution; np.linalg.pinv(L) @ e when the rank test fails."""
    m, n = L.shape
    if m >= n:
        A = L.copy()
        b = e.copy()
        for k in range(n):
            alpha = A[k, k]
            xnorm = 0.0
            for i in range(k + 1, m):
                xnorm += A[i, k] * A[i, k]
            xnorm = np.sqrt(xnorm)
            if xnorm == 0.0:
                continue  # H_k = I: the column is already triangular
            beta = -np.copysign(np.sqrt(alpha * alpha + xnorm * xnorm), alpha)
            tau = (beta - alpha) / beta
            scale = 1.0 / (alpha - beta)
            for i in range(k + 1, m):
                A[i, k] *= scale
            A[k, k] = beta
            for j in range(k + 1, n):  # A[k:, j] -= tau v (v^T A[k:, j]), v = (1, A[k+1:, k])
                dot = A[k, j]
                for i in range(k + 1, m):
                    dot += A[i, k] * A[i, j]
                dot *= tau
                A[k, j] -= dot
                for i in range(k + 1, m):
                    A[i, j] -= dot * A[i, k]
            dot = b[k]
            for i in range(k + 1, m):
                dot += A[i, k] * b[i]
            dot *= tau
            b[k] -= dot
            for i in range(k + 1, m):
                b[i] -= dot * A[i, k]
        r_max, r_min = 0.0, np.inf
        for k in range(n):
            r = abs(A[k, k])
            r_max, r_min = max(r_max, r), min(r_min, r)
        if r_min > 1e-8 * r_max:
            x = np.empty(n)
            for k in range(n - 1, -1, -1):
                acc = b[k]
                for j in range(k + 1, n):
                    acc -= A[k, j] * x[j]
                x[k] = acc / A[k, k]
            return x
    return np.linalg.pinv(L) @ e


def joint_limit_gradient(q: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Gradient (6,) of h(q) = sum(((q - q_mid) / range)^2), a joint-limit avoidance cost."""
    mid = limits.mean(axis=1)
    rng = limits[:, 1] - limits[:, 0]
    return 2.0 * (q - mid) / rng**2


class IbvsLaw:
    """IBVS for the PUMA's eye-in-hand camera.

    camera: the intrinsics the controller believes (may differ from the projector's).
    Z_desired: (N,) m, the marks' depths at the desired pose (for DESIRED / MEAN).
    The depths of obs.Z are the sensing path's (sensing.depth, with any depth fault applied
    there: vision.depth_source); the law uses them as they come.
    gain_schedule: an adaptive GainSchedule replaces `gain` by lambda(||e||_inf) of the
    normalized image error; None or a constant one keeps `gain`.
    """

    name = "ibvs"
    # The inverse maps the law applies (what a network taught by it learns, controllers.ann):
    # J_C^-1 (joint rates) and L^+ of the visible marks' interaction rows (image).
    inverse_maps = ("joint", "image")
    min_points = 3
    needs_fundamental = False  # IBVS never reads F: the loop estimates none
    needs_pose_error = False  # nor the ground-truth pose error

    def __init__(
        self,
        camera: PinholeCamera,
        kinematics: PumaKinematics,
        Z_desired: np.ndarray,
        period_s: float,
        gain: float = 4.0,
        depth_policy: DepthPolicy | str = DepthPolicy.CURRENT,
        secondary_gain: float = 0.0,
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
        feedforward: float = 0.0,
        gain_schedule: GainSchedule | None = None,
    ) -> None:
        self.camera = camera
        self.schedule = gain_schedule if gain_schedule is not None and gain_schedule.adaptive \
            else None
        self.kin = kinematics
        self.Z_desired = np.asarray(Z_desired, dtype=float)
        self.period_s = float(period_s)
        self.gain = float(gain)
        self.policy = DepthPolicy(depth_policy)
        self.secondary_gain = float(secondary_gain)
        self.sigma_threshold = sigma_threshold
        self.max_damping = max_damping
        self.feedforward = float(feedforward)
        self.N = len(self.Z_desired)

    def memory_size(self) -> int:
        # With feedforward: [e_{k-1} (2N px), estimate of de/dt due to target motion (2N px/s),
        # 1 if e_{k-1} is valid].
        return 4 * self.N + 1 if self.feedforward > 0.0 else 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(self.memory_size())

    def twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """The camera twist on the visible subset, or None when too few marks remain."""
        m = obs.visible
        n_vis = record_visibility(diag, obs)
        if n_vis < self.min_points:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        if n_vis == obs.num_points:
            uv, uv_d, Z, Z_d = obs.uv, obs.uv_desired, obs.Z, self.Z_desired
        else:
            uv, uv_d, Z, Z_d = obs.uv[m], obs.uv_desired[m], obs.Z[m], self.Z_desired[m]
        gain = self.gain if self.schedule is None else self.schedule(
            normalized_image_error(uv, uv_d, self.camera.fx, self.camera.fy))
        if self.secondary_gain > 0.0:
            g = self.kin.J_C(obs.q) @ joint_limit_gradient(obs.q, self.kin.joint_limits)
            V_C, _ = ibvs_twist(uv, uv_d, Z, Z_d, self.camera, gain, self.policy, g,
                                self.secondary_gain)
            return V_C
        return ibvs_twist_unchecked(uv, uv_d, Z, Z_d, self.camera, gain, self.policy)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V_C = self.twist(obs, diag)
        if self.feedforward > 0.0:
            V_C, memory = self.compensate_target_motion(obs, V_C, memory)
        qdot = self.to_joint_rates(obs, V_C, diag)
        return Command(qdot=qdot, memory=memory, diagnostics=diag)

    def compensate_target_motion(
        self, obs: Observation, V_C: np.ndarray | None, memory: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """Add -L^+ (de/dt)^ for a moving target (Chaumette & Hutchinson 2006, Sec. IV-B).

        de/dt = L V_C + (de/dt)_target. The target's part is estimated each frame as the
        measured error change minus what the previous command explains, L J_C(q) qdot_{k-1},
        and smoothed with a first-order filter of weight `feedforward` in (0, 1].
        Frames where a mark is hidden reset the estimate.
        """
        n2 = 2 * self.N
        e = (obs.uv - obs.uv_desired).reshape(-1)
        e_prev, rate, valid = memory[:n2], memory[n2 : 2 * n2], memory[-1] > 0.5
        if V_C is None or not np.all(obs.visible):
            return V_C, np.concatenate([e, np.zeros(n2), [0.0]])
        L = ibvs_interaction(obs.uv, obs.uv_desired, obs.Z, self.Z_desired,
                             self.camera, self.policy)
        if valid:
            explained = L @ (self.kin.J_C(obs.q) @ obs.qdot_prev)
            measured = (e - e_prev) / self.period_s
            a = self.feedforward
            rate = (1.0 - a) * rate + a * (measured - explained)
        V_C = V_C - np.linalg.pinv(L) @ rate
        return V_C, np.concatenate([e, rate, [1.0]])

    def to_joint_rates(
        self, obs: Observation, V_C: np.ndarray | None, diag: np.ndarray
    ) -> np.ndarray:
        """Eq. 35 by damped least squares, then joint- and velocity-limit shaping."""
        if V_C is None:
            return np.zeros(6)
        qdot, damping, cond = twist_to_joint_rates(
            self.kin.J_C(obs.q), V_C, self.sigma_threshold, self.max_damping)
        diag[DIAG_INDEX["damping"]] = damping
        diag[DIAG_INDEX["jacobian_condition"]] = cond
        if damping > 0.0:
            add_fault(diag, Fault.SINGULAR)
        qdot, clamped = limit_joint_rates(
            obs.q, qdot, self.kin.joint_limits, self.period_s,
            velocity_limits=VELOCITY_LIMITS,
        )
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return finite_or_zero(qdot, diag)
