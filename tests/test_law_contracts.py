"""Documented behaviour of the laws (controllers/ibvs.py, rives.py, joint_mapping.py, base.py)
that the mutation run (docs/mutation.md) found untested: IBVS's target-motion feedforward and
its memory, the null-space secondary task, the velocity and joint-limit shaping, the
Observation helpers, and RIVES's memory bookkeeping and its rarely taken branches. The
expectations are written out (finite-difference interaction matrices, Drake's Jacobian,
hand formulas), not taken from the laws' own helpers."""

from __future__ import annotations

import numpy as np
import pytest
from references import PlantReference, fd_interaction

from controllers.base import DIAG_INDEX, Fault, Observation, frame_observation
from controllers.epipolar_task import essential_deviation, estimate_essential_pencil
from controllers.ibvs import IbvsLaw, ibvs_twist, joint_limit_gradient
from controllers.joint_mapping import limit_joint_rates
from controllers.rives import (
    FINAL_BY_INVALID_F,
    FINAL_BY_STALL,
    RivesLaw,
    RivesMemory,
)
from models.puma560 import VELOCITY_LIMITS
from vision.marks import observe_marks


def _scene(task, kin, q):
    uv, Z, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)
    p_WM = task.p_TM @ task.X_WT0[:3, :3].T + task.X_WT0[:3, 3]
    return uv, Z, vis, p_WM


# ----------------------------------------------------------------------------- IBVS
def test_ibvs_feedforward_estimates_the_target_motion_and_resets_on_hidden_marks(case_task, kin):
    """Frame 1 (no history): plain IBVS, memory [e, 0, 1]. Frame 2: rate = a (de/dt measured
    - L J_C qdot_prev), V = V_ibvs - L^+ rate (Chaumette & Hutchinson 2006, IV-B)."""
    T, a, gain = case_task.period_s, 0.4, 2.0
    q = case_task.q0
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, T, gain=gain, feedforward=a)
    plain = IbvsLaw(case_task.camera, kin, case_task.Z_desired, T, gain=gain)
    n = case_task.num_points
    assert law.memory_size() == 4 * n + 1 and plain.memory_size() == 0
    np.testing.assert_array_equal(law.initial_memory(), np.zeros(4 * n + 1))
    uv, Z, vis, p_WM = _scene(case_task, kin, q)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=q,
                      qdot_prev=np.array([0.02, -0.01, 0.03, 0.0, 0.05, -0.04]))
    e = (uv - case_task.uv_desired).reshape(-1)
    ref = PlantReference().set(q)
    L = fd_interaction(case_task.camera, ref.X_WC().GetAsMatrix4(), p_WM)
    V_ibvs = -gain * np.linalg.pinv(L) @ e

    c1 = law.command(obs, law.initial_memory())
    np.testing.assert_allclose(ref.J_C() @ c1.qdot, V_ibvs, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(c1.memory, np.r_[e, np.zeros(2 * n), 1.0], atol=1e-12)

    e_prev = e + np.linspace(-0.5, 0.5, 2 * n)  # as if the target moved since the last frame
    rate_prev = np.linspace(1.0, -1.0, 2 * n)
    c2 = law.command(obs, np.r_[e_prev, rate_prev, 1.0])
    measured = (e - e_prev) / T
    explained = L @ (ref.J_C() @ obs.qdot_prev)
    rate = (1 - a) * rate_prev + a * (measured - explained)
    np.testing.assert_allclose(ref.J_C() @ c2.qdot, V_ibvs - np.linalg.pinv(L) @ rate,
                               rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(c2.memory[2 * n : 4 * n], rate, rtol=1e-5, atol=1e-6)
    assert c2.memory[-1] == 1.0
    # A hidden mark resets the estimate (and uses IBVS on the visible marks only).
    hidden = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z,
                         visible=np.r_[np.ones(n - 1, bool), False], q=q)
    c3 = law.command(hidden, np.r_[e_prev, rate_prev, 1.0])
    np.testing.assert_allclose(c3.memory, np.r_[e, np.zeros(2 * n), 0.0], atol=1e-12)


def test_ibvs_feedforward_uses_the_policy_interaction_matrix(case_task, kin):
    """Depth policy 'desired': both the IBVS term and the feedforward use L at the desired
    features and depths (FD at the desired camera)."""
    T, a, gain = case_task.period_s, 1.0, 2.0
    q = case_task.q0
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, T, gain=gain, feedforward=a,
                  depth_policy="desired")
    uv, Z, vis, p_WM = _scene(case_task, kin, q)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=q)
    n = case_task.num_points
    e = (uv - case_task.uv_desired).reshape(-1)
    e_prev = e + np.linspace(-0.5, 0.5, 2 * n)
    L_d = fd_interaction(case_task.camera,
                         PlantReference().set(case_task.q_desired).X_WC().GetAsMatrix4(), p_WM)
    rate = (e - e_prev) / T  # a = 1, qdot_prev = 0
    V = -gain * np.linalg.pinv(L_d) @ e - np.linalg.pinv(L_d) @ rate
    c = law.command(obs, np.r_[e_prev, np.zeros(2 * n), 1.0])
    np.testing.assert_allclose(PlantReference().set(q).J_C() @ c.qdot, V, rtol=1e-5,
                               atol=1e-7)


def test_ibvs_twist_secondary_task_acts_in_the_null_space_only(case_task, kin):
    """Two marks (rank-4 L): V = -gain [L^+ e + beta (I - L^+ L) g]; with beta = 0 or no g it
    is plain IBVS."""
    uv, Z, _, _ = _scene(case_task, kin, case_task.q0)
    uv, Z, uv_d, Z_d = uv[:2], Z[:2], case_task.uv_desired[:2], case_task.Z_desired[:2]
    cam = case_task.camera
    g = np.array([0.1, -0.2, 0.3, 0.05, 0.0, -0.1])
    V, L = ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.5, secondary_gradient=g, secondary_gain=0.7)
    Lp = np.linalg.pinv(L)
    e = (uv - uv_d).reshape(-1)
    np.testing.assert_allclose(V, -1.5 * (Lp @ e + 0.7 * (np.eye(6) - Lp @ L) @ g), atol=1e-12)
    assert np.linalg.norm((np.eye(6) - Lp @ L) @ g) > 0.01  # the secondary term is there
    np.testing.assert_allclose(L @ (V + 1.5 * Lp @ e), 0.0, atol=1e-9)  # ... in null(L)
    plain, _ = ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.5)
    for kw in ({"secondary_gradient": None, "secondary_gain": 0.7},
               {"secondary_gradient": g, "secondary_gain": 0.0}):
        np.testing.assert_allclose(ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.5, **kw)[0], plain,
                                   atol=1e-15)


def test_joint_limit_gradient_is_the_derivative_of_the_cost():
    limits = np.array([[-1.0, 2.0], [-3.0, 1.0], [0.0, 0.5], [-1, 1], [-2, 2], [-4, 4]])
    q = np.array([0.3, -2.0, 0.45, 0.9, -1.0, 3.0])

    def h(q):
        return np.sum(((q - limits.mean(1)) / (limits[:, 1] - limits[:, 0])) ** 2)

    fd = np.array([(h(q + 1e-6 * np.eye(6)[i]) - h(q - 1e-6 * np.eye(6)[i])) / 2e-6
                   for i in range(6)])
    np.testing.assert_allclose(joint_limit_gradient(q, limits), fd, rtol=1e-7)


def test_ibvs_scales_a_too_fast_command_into_the_velocity_limits(case_task, kin):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s, gain=80.0)
    uv, Z, vis, _ = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q0)
    slow = IbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s, gain=1.0)
    direction = slow.command(obs, slow.initial_memory()).qdot
    qdot = law.command(obs, law.initial_memory()).qdot
    # 80 x the gain-1 command exceeds the limits: scaled uniformly onto them.
    assert np.max(np.abs(80.0 * direction) / VELOCITY_LIMITS) > 1.0
    assert np.max(np.abs(qdot) / VELOCITY_LIMITS) == pytest.approx(1.0)
    np.testing.assert_allclose(qdot / np.linalg.norm(qdot),
                               direction / np.linalg.norm(direction), atol=1e-9)


def test_limit_joint_rates_stops_at_both_margins():
    limits = np.array([[-1.0, 1.0]] * 6)
    q = np.array([-0.94, 0.94, 0.0, 0.0, 0.0, 0.0])
    qdot, clamped = limit_joint_rates(q, np.array([-10.0, 10.0, 1.0, -1.0, 0, 0]), limits,
                                      period_s=0.01, margin_rad=0.05)
    assert clamped
    # Joint 1 may move down by 0.01 rad (to -0.95) in 0.01 s: -1 rad/s; joint 2 up likewise.
    np.testing.assert_allclose(qdot, [-1.0, 1.0, 1.0, -1.0, 0.0, 0.0], atol=1e-12)
    assert qdot.dtype == float


# ----------------------------------------------------------------------------- base
def test_frame_observation_fills_defaults_and_passes_the_rest_through(case_task, kin):
    uv, Z, vis, _ = _scene(case_task, kin, case_task.q0)
    obs = frame_observation(uv, case_task.uv_desired, Z, vis, [0, 1, 2, 0, 1, 0])
    assert obs.q.dtype == float
    np.testing.assert_array_equal(obs.camera_pose_error, np.zeros(6))
    np.testing.assert_array_equal(obs.qdot_prev, np.zeros(6))
    assert obs.epipolar_valid and obs.F.shape == (3, 3)
    moved = uv + [[1.5, -0.5]]
    obs2 = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=obs.q,
                       t=0.7, qdot_prev=np.ones(6), camera_pose_error=np.arange(6.0))
    w = frame_observation(moved, obs2.uv_desired, obs2.Z, obs2.visible, obs2.q, t=obs2.t,
                          qdot_prev=obs2.qdot_prev, camera_pose_error=obs2.camera_pose_error)
    np.testing.assert_array_equal(w.uv, moved)
    assert w.t == 0.7
    np.testing.assert_array_equal(w.qdot_prev, np.ones(6))
    np.testing.assert_array_equal(w.camera_pose_error, np.arange(6.0))
    # F re-estimated from the moved features: uv_d^T F uv = 0 for them, not for the old ones.
    h = np.column_stack

    def residual(F, a):
        return np.abs(np.sum(h([case_task.uv_desired, np.ones(8)])
                             * (h([a, np.ones(8)]) @ F.T), axis=1)).max()

    assert residual(w.F, moved) < 1e-3 * residual(w.F, uv)
    nothing = Observation(uv=uv, uv_desired=uv, Z=Z, visible=np.zeros(8, bool), q=obs.q)
    assert nothing.feature_error_px() == float("inf")


# ----------------------------------------------------------------------------- RIVES
def _rives_obs(task, kin, F=None, valid=True, t=0.0):
    uv, Z, vis, _ = _scene(task, kin, task.q0)
    obs = frame_observation(uv, task.uv_desired, Z, vis, task.q0, t=t)
    if F is not None:
        obs.F, obs.epipolar_valid = F, valid
    return obs


def test_rives_constructor_messages_name_the_parameter(case_task, kin):
    with pytest.raises(ValueError, match="variant 'x'"):
        RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, variant="x")
    with pytest.raises(ValueError, match="final_px must be >= 0"):
        RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, final_px=-1.0)


def test_rives_egt_rows_variant_uses_the_toolbox_row(case_task, kin):
    """rows='egt': L_i = (Fn x_i)[0:2] . L_w (no e_i correction): phase 1's twist is
    -gain L_egt^+ e, written out here."""
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=1.0, rows="egt")
    obs = _rives_obs(case_task, kin)
    d = np.zeros(8)
    V, mem = law.camera_twist(obs, law.initial_memory(), d)
    cam = case_task.camera
    Fn = cam.K.T @ obs.F @ cam.K
    Fn /= np.linalg.norm(Fn)
    xy = cam.to_normalized(obs.uv)
    xh = np.column_stack([xy, np.ones(8)])
    x, y = xy.T
    lines = xh @ Fn.T
    L = (lines[:, :1] * np.column_stack([x * y, -(1 + x * x), y])
         + lines[:, 1:2] * np.column_stack([1 + y * y, -x * y, -x]))
    e = np.einsum("ni,ni->n", xh, lines)
    np.testing.assert_allclose(V, np.r_[np.zeros(3), -np.linalg.pinv(L) @ e], atol=1e-12)
    assert d[DIAG_INDEX["n_visible"]] == 8 and d[DIAG_INDEX["phase"]] == 1


def test_rives_counts_pencil_frames_and_keeps_the_first_final_time(case_task, kin):
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    mem = law.initial_memory()
    for k in range(3):  # the loop's F is invalid: the law's own (pencil) estimate each frame
        _, mem = law.camera_twist(_rives_obs(case_task, kin, valid=False, t=0.02 * k,
                                             F=np.zeros((3, 3))), mem, np.zeros(8))
    assert RivesMemory(mem).pencil_frames == 3 and RivesMemory(mem).frame == 3
    # Enter phase 3 (no usable F: 7 marks) at t = 0.1, then another invalid frame at 0.12.
    for t in (0.1, 0.12):
        obs = _rives_obs(case_task, kin, valid=False, t=t, F=np.zeros((3, 3)))
        obs.visible[0] = False
        _, mem = law.camera_twist(obs, mem, np.zeros(8))
    assert RivesMemory(mem).phase == 3 and RivesMemory(mem).final_reason == FINAL_BY_INVALID_F
    assert RivesMemory(mem).final_time_s == pytest.approx(0.1)


def test_rives_phase2_stall_hands_over_to_ibvs_at_the_frame_time(case_task, kin):
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, final_px=0.0)
    mem = law.initial_memory()
    RivesMemory(mem).phase = 2.0
    RivesMemory(mem).frame = 40.0
    RivesMemory(mem).best_error_px = 1.0  # far below the current error: no progress...
    RivesMemory(mem).best_frame = 10.0  # ... for 30 >= 25 frames
    _, mem = law.camera_twist(_rives_obs(case_task, kin, t=0.8), mem, np.zeros(8))
    assert RivesMemory(mem).phase == 3 and RivesMemory(mem).final_reason == FINAL_BY_STALL
    assert RivesMemory(mem).final_time_s == pytest.approx(0.8)


def _rank_one_F(case_task, kin):
    obs = _rives_obs(case_task, kin)
    U, s, Vt = np.linalg.svd(obs.F)
    return s[0] * np.outer(U[:, 0], Vt[0])  # valid-looking but rank 1: no pose recoverable


def test_rives_recovery_without_a_recoverable_rotation_falls_back_to_ibvs(case_task, kin):
    """While recovering from a spurious equilibrium, an F whose rotation cannot be recovered
    (rank 1) latches phase 3 ('F invalid') and returns IBVS's twist for this frame."""
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=1.0)
    obs = _rives_obs(case_task, kin, F=_rank_one_F(case_task, kin), t=0.3)
    mem = law.initial_memory()
    RivesMemory(mem).recovering = 1.0
    d = np.zeros(8)
    V, mem = law.camera_twist(obs, mem, d)
    assert RivesMemory(mem).phase == 3 and RivesMemory(mem).final_reason == FINAL_BY_INVALID_F
    assert RivesMemory(mem).final_time_s == pytest.approx(0.3)
    assert d[DIAG_INDEX["phase"]] == 3 and d[DIAG_INDEX["n_visible"]] == 8
    d_ibvs = np.zeros(8)
    np.testing.assert_allclose(V, law.ibvs.twist(obs, d_ibvs), atol=1e-12)
    assert Fault.SPURIOUS_EQUILIBRIUM in Fault(int(d[DIAG_INDEX["faults"]]))


def test_rives_switch_proceeds_when_the_rotation_cannot_be_checked(case_task, kin):
    """Phase 1 below the switch threshold with a rank-1 F: the cheirality check cannot run,
    so the switch to phase 2 proceeds (angle taken as 0)."""
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, switch_threshold=1e9)
    obs = _rives_obs(case_task, kin, F=_rank_one_F(case_task, kin), t=0.2)
    _, mem = law.camera_twist(obs, law.initial_memory(), np.zeros(8))
    assert RivesMemory(mem).phase == 2 and RivesMemory(mem).switch_time_s == pytest.approx(0.2)
    assert RivesMemory(mem).spurious_detections == 0


def test_essential_deviation_and_the_pencil_refuse_what_is_not_essential(case_task, kin):
    t, R = np.array([0.2, -0.1, 0.3]), np.eye(3)
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    for scale in (1e-3, 1.0, 1e3):  # scale-free
        assert essential_deviation(scale * E) == pytest.approx(0.0, abs=1e-12)
    assert essential_deviation(np.zeros((3, 3))) == 1.0
    assert essential_deviation(np.diag([3.0, 2.0, 1.0])) == pytest.approx(2.0 / 3.0)
    # Pixel coordinates are not calibrated: no member of the pencil is essential.
    obs = _rives_obs(case_task, kin)
    assert estimate_essential_pencil(obs.uv, obs.uv_desired) is None
    cam = case_task.camera
    assert estimate_essential_pencil(cam.to_normalized(obs.uv),
                                     cam.to_normalized(obs.uv_desired)) is not None
