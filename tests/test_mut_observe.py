"""One frame as a law sees it (simulation.task.observe) and the kinematic path's clock
(simulation.kinematic_loop.rollout), against independent answers: the marks projected by hand
with the pinhole model, the epipolar constraint uv_d^T F uv = 0 that README states for F, the
ground-truth pose error of two known camera poses, and frame k taken at k T.
Written against surviving mutants of simulation/ (docs/mutation.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from simulation.kinematic_loop import rollout
from simulation.task import observe


def project(task, X_WC, t=0.0):
    """The marks' pixels and depths by hand: p_C = R_CW (p_W - p_WC), u = fx x/z + cx."""
    X_WT = task.X_WT(t)
    p_W = (X_WT[:3, :3] @ task.p_TM.T).T + X_WT[:3, 3]
    p_C = (X_WC[:3, :3].T @ (p_W - X_WC[:3, 3]).T).T
    c = task.camera
    uv = np.column_stack([c.fx * p_C[:, 0] / p_C[:, 2] + c.cx, c.fy * p_C[:, 1] / p_C[:, 2] + c.cy])
    return uv, p_C[:, 2]


def epipolar_residual(F, uv, uv_d):
    h = np.column_stack([uv, np.ones(len(uv))])
    hd = np.column_stack([uv_d, np.ones(len(uv_d))])
    return np.abs(np.einsum("ij,jk,ik->i", hd, F, h))


def test_a_frame_away_from_the_goal_is_what_the_camera_sees(case_task, kin):
    q = case_task.q0
    obs = observe(case_task, kin, q, frame=3, qdot_prev=np.full(6, 0.01))
    uv, Z = project(case_task, kin.X_WC(q), t=3 * case_task.period_s)
    np.testing.assert_allclose(obs.uv, uv, atol=1e-9)
    np.testing.assert_allclose(obs.Z, Z, atol=1e-12)
    assert obs.visible.all() and obs.t == pytest.approx(3 * case_task.period_s)
    np.testing.assert_allclose(obs.uv_desired, case_task.uv_desired)
    np.testing.assert_allclose(obs.qdot_prev, 0.01)
    np.testing.assert_allclose(obs.q, q)
    # F is valid away from the goal (a baseline) and holds the marks' epipolar constraint
    assert obs.epipolar_valid and obs.F is not None
    assert np.linalg.norm(obs.F) == pytest.approx(1.0)
    r = epipolar_residual(obs.F, obs.uv, obs.uv_desired)
    assert r.max() < 1e-6 * np.abs(obs.F).max() * 640 ** 2
    # the ground-truth pose error: zero at the goal, the desired camera's position in C here
    X_WC, X_WCd = kin.X_WC(q), case_task.X_WCd(obs.t)
    p_CCd = X_WC[:3, :3].T @ (X_WCd[:3, 3] - X_WC[:3, 3])
    assert np.linalg.norm(obs.camera_pose_error[:3]) == pytest.approx(np.linalg.norm(p_CCd))
    at_goal = observe(case_task, kin, case_task.q_desired, frame=0)
    np.testing.assert_allclose(at_goal.camera_pose_error, 0.0, atol=1e-9)
    np.testing.assert_allclose(at_goal.uv, case_task.uv_desired, atol=1e-9)
    np.testing.assert_allclose(at_goal.qdot_prev, 0.0)


def test_without_the_epipolar_estimate_f_is_none_and_not_valid(case_task, kin):
    obs = observe(case_task, kin, case_task.q0, frame=0, epipolar=False)
    assert obs.F is None and not obs.epipolar_valid
    np.testing.assert_allclose(obs.uv, project(case_task, kin.X_WC(case_task.q0))[0], atol=1e-9)


def test_a_callers_features_replace_the_delivered_ones_and_keep_the_rest(case_task, kin):
    q = case_task.q0
    base = observe(case_task, kin, q, frame=2)
    uv = base.uv + np.array([1.5, -0.5])
    obs = observe(case_task, kin, q, frame=2, qdot_prev=np.full(6, 0.02), uv=uv)
    np.testing.assert_allclose(obs.uv, uv)
    np.testing.assert_allclose(obs.uv_desired, case_task.uv_desired)
    np.testing.assert_allclose(obs.Z, base.Z)
    np.testing.assert_array_equal(obs.visible, base.visible)
    np.testing.assert_allclose(obs.qdot_prev, 0.02)
    np.testing.assert_allclose(obs.camera_pose_error, base.camera_pose_error)
    assert obs.t == pytest.approx(2 * case_task.period_s)
    # F of the caller's features, against the desired view
    assert obs.epipolar_valid
    assert epipolar_residual(obs.F, uv, case_task.uv_desired).max() < 1e-3


def test_observe_without_the_rollouts_state_refuses_latency_and_dropout(case_task, kin):
    import dataclasses

    for faults in (dataclasses.replace(case_task.faults, latency_frames=1),
                   dataclasses.replace(case_task.faults, dropout=0.2)):
        task = dataclasses.replace(case_task, faults=faults)
        with pytest.raises(ValueError, match="pass the rollout's SensingState"):
            observe(task, kin, case_task.q0, frame=1)


def test_the_kinematic_path_takes_frame_k_at_k_periods(case_task, kin):
    from simulation.build import make_law
    from simulation.scenario import load_scenario

    law = make_law(load_scenario("case_study"), case_task, kin)
    r = rollout(case_task, law, kin, steps=5)
    np.testing.assert_allclose(r.t, case_task.period_s * np.arange(5))
    # q integrates the command: q_{k+1} = q_k + qdot_k T
    np.testing.assert_allclose(r.q[1:], r.q[:-1] + r.qdot[:-1] * case_task.period_s, atol=1e-12)
    np.testing.assert_allclose(r.dq, r.qdot * case_task.period_s)
    assert r.status == "not_converged" and r.message == "did not reach 1.0 px in 5 frames"
    r = rollout(case_task, law, kin, steps=1)
    assert r.dq.shape == (1, 6) and np.all(r.dq == 0.0)  # one frame: no period to scale by


class FlagLaw:
    """A law of this test: qdot = 0.01 every frame, flagging `fault` from frame `at` on."""

    name, needs_fundamental = "flag", False

    def __init__(self, fault, at, period_s):
        self.fault, self.at, self.period_s = fault, at, period_s

    def memory_size(self):
        return 1

    def initial_memory(self):
        return np.zeros(1)

    def command(self, obs, memory):
        from controllers.base import DIAG_INDEX, Command, add_fault, empty_diagnostics

        diag = empty_diagnostics()
        diag[DIAG_INDEX["feature_error_px"]] = 5.0
        k = int(memory[0])
        if k >= self.at:
            add_fault(diag, self.fault)
        return Command(np.full(6, 0.01), np.array([k + 1.0]), diag)


@pytest.mark.parametrize("fault,status,text", [
    ("NONFINITE", "nonfinite", "non-finite command at t = 0.060 s"),
    ("TARGET_LOST", "target_lost", "target lost at t = 0.060 s"),
    ("OUT_OF_DISTRIBUTION_STOP", "out_of_distribution",
     "network input outside its training box at t = 0.060 s"),
])
def test_the_kinematic_path_stops_at_the_frame_a_fatal_fault_is_raised(case_task, kin, fault,
                                                                       status, text):
    from controllers.base import Fault

    law = FlagLaw(Fault[fault], 3, case_task.period_s)
    r = rollout(case_task, law, kin, steps=10, epipolar=False)
    assert (r.status, r.message) == (status, text)
    assert len(r.t) == 4  # frames 0..3, the faulted one recorded
    np.testing.assert_allclose(r.q[3] - r.q[0], 3 * 0.01 * case_task.period_s)
    ok = rollout(case_task, FlagLaw(Fault.SINGULAR, 0, case_task.period_s), kin, steps=4,
                 epipolar=False)
    assert ok.status == "not_converged" and len(ok.t) == 4  # not a fatal fault


def test_the_target_moves_as_its_motion_says(case_task):
    import dataclasses

    from simulation.scenario import TargetParams

    r, T = 0.05, 8.0
    circ = dataclasses.replace(case_task, target=TargetParams(motion="circular", radius_m=r,
                                                              period_s=T))
    p0 = circ.X_WT0[:3, 3]
    # a circle in the world x-y plane through the start, one turn per period, along +y first
    np.testing.assert_allclose(circ.X_WT(T / 4)[:3, 3] - p0, [-r, r, 0.0], atol=1e-12)
    np.testing.assert_allclose(circ.X_WT(T / 2)[:3, 3] - p0, [-2 * r, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(circ.X_WT(T)[:3, 3] - p0, 0.0, atol=1e-12)
    np.testing.assert_allclose(circ.X_WT(T / 4)[:3, :3], circ.X_WT0[:3, :3])
    lin = dataclasses.replace(case_task, target=TargetParams(motion="linear",
                                                             velocity_mps=[0.01, -0.02, 0.0]))
    np.testing.assert_allclose(lin.X_WT(3.0)[:3, 3] - p0, [0.03, -0.06, 0.0], atol=1e-12)
    np.testing.assert_allclose(case_task.X_WT(3.0), case_task.X_WT0)  # static
    assert case_task.X_WT(3.0) is not case_task.X_WT0


class EchoLaw(FlagLaw):
    """qdot = 0.01 (k + 1) at frame k; records the qdot_prev each frame received."""

    def __init__(self, period_s):
        super().__init__(None, 10**9, period_s)
        self.seen = []

    def command(self, obs, memory):
        cmd = super().command(obs, memory)
        self.seen.append(np.array(obs.qdot_prev))
        return type(cmd)(cmd.qdot * (memory[0] + 1.0), cmd.memory, cmd.diagnostics)


def test_each_kinematic_frame_receives_the_previous_command(case_task, kin):
    law = EchoLaw(case_task.period_s)
    r = rollout(case_task, law, kin, steps=4, epipolar=False)
    np.testing.assert_allclose(law.seen[0], 0.0)
    for k in range(1, 4):
        np.testing.assert_allclose(law.seen[k], r.qdot[k - 1])
        np.testing.assert_allclose(law.seen[k], 0.01 * k)
