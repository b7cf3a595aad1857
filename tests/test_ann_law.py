"""The shipped neural servo in the loop: convergence, port compatibility, OOD, zero at zero."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controllers.ann.checkpoint import CheckpointError
from controllers.ann.inputs import joint_inputs
from controllers.ann.law import AnnLaw
from controllers.base import DIAG_INDEX, Fault
from models.kinematics import PumaKinematics
from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / "controllers" / "ann" / "default.pt"


@pytest.fixture(scope="module")
def setup():
    kin = PumaKinematics()
    s = load_scenario("ann")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)  # simulation.build's ann branch -> AnnLaw.from_checkpoint
    return kin, s, task, law


def observation(task, law, kin, k=5):
    obs = []
    rollout(task, law, kin, steps=k + 1, on_frame=lambda i, o, c: obs.append(o))
    return obs[k]


def test_shipped_checkpoint_servoes_case_study_kinematic_loop(setup):
    kin, _, task, law = setup
    assert isinstance(law, AnnLaw) and law.teacher == "rives"
    r = rollout(task, law, kin, steps=int(task.duration_s / task.period_s))
    err = r.feature_error_px()
    assert err[0] > 50.0  # the case study starts ~100 px away
    assert err[-1] < 1.0, f"final error {err[-1]:.3f} px"
    assert not np.any(r.diagnostics[:, DIAG_INDEX["faults"]].astype(int)
                      & int(Fault.OUT_OF_DISTRIBUTION))


def test_shipped_checkpoint_servoes_case_study_drake_loop(setup):
    from simulation.simulate import simulate_task

    kin, _, task, law = setup
    res = simulate_task(task, law, kinematics=kin, stop_after_converged_s=0.2)
    assert res.metrics["converged"], res.message
    assert res.metrics["final_feature_error_px"] < 1.0


def test_ports_match_ibvs_controller(setup):
    from simulation.servo import build_servo_diagram

    kin, s, task, law = setup
    ibvs = make_law(dataclasses.replace(
        s, controller=dataclasses.replace(s.controller, name="ibvs")), task, kin)

    def ports(servo):
        c = servo.controller
        ins = [(c.get_input_port(i).get_name(), c.get_input_port(i).size())
               for i in range(c.num_input_ports())]
        # The memory output is the law's own (RIVES-taught: RIVES's phase memory): name only.
        outs = [(c.get_output_port(i).get_name(),
                 None if c.get_output_port(i).get_name() == "memory"
                 else c.get_output_port(i).size()) for i in range(c.num_output_ports())]
        return ins, outs

    a, b = ports(build_servo_diagram(task, law)), ports(build_servo_diagram(task, ibvs))
    assert a == b
    assert ("joint_velocity_command", 6) in a[1]


def test_command_does_not_use_the_jacobian_without_newton_steps(setup):
    """newton_steps = 0: a kinematics whose J_C raises gives the same command; the shipped
    scenario's newton_steps = 1 calls the forward J_C once per frame (no inverse)."""
    kin, _, task, law = setup
    obs = observation(task, law, kin)
    calls = []

    class NoJacobian(PumaKinematics):
        def J_C(self, q):  # noqa: N802
            raise AssertionError("the network must not call J_C")

    class Counting(PumaKinematics):
        def J_C(self, q):  # noqa: N802
            calls.append(1)
            return super().J_C(q)

    blind = AnnLaw(law.model, law.meta, task.camera, NoJacobian(), task.period_s, 8)
    plain = AnnLaw(law.model, law.meta, task.camera, kin, task.period_s, 8)
    mem = law.initial_memory()
    np.testing.assert_array_equal(blind.command(obs, mem).qdot, plain.command(obs, mem).qdot)
    assert law.newton_steps == 1
    counted = AnnLaw(law.model, law.meta, task.camera, Counting(), task.period_s, 8,
                     newton_steps=1)
    np.testing.assert_array_equal(counted.command(obs, mem).qdot, law.command(obs, mem).qdot)
    assert len(calls) == 1


def test_zero_command_at_zero_error(setup):
    kin, _, task, law = setup
    obs = observation(task, law, kin)
    obs = dataclasses.replace(obs, uv=obs.uv_desired.copy(), F=None, epipolar_valid=False)
    cmd = law.command(obs, law.initial_memory())
    assert np.array_equal(cmd.qdot, np.zeros(6))


def test_out_of_distribution_is_flagged(setup):
    kin, _, task, law = setup
    obs = observation(task, law, kin)
    mem = law.initial_memory()
    ok = law.command(obs, mem).diagnostics
    assert ok[DIAG_INDEX["ood_score"]] <= law.ood_margin
    assert not int(ok[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION)
    far = dataclasses.replace(obs, q=obs.q + np.array([0, 1.5, 0, 0, 0, 0]))
    d = law.command(far, mem).diagnostics
    assert int(d[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION)
    # the excess by hand, on the joint network's sin(q2) input column
    lo, hi = (np.asarray(v) for v in law.meta["ood_range"]["joint"][:2])
    x = joint_inputs(far.q)[0]
    excess = max(lo[0] - x[0], x[0] - hi[0]) / (hi[0] - lo[0])
    assert excess > law.ood_margin and d[DIAG_INDEX["ood_score"]] >= excess - 1e-12


@pytest.mark.parametrize("ckpt", ["default.pt", "ibvs_taught.pt"])
def test_ood_flag_at_the_edge_of_every_input(ckpt):
    """Each input of each network, moved from the box centre to just inside / just beyond
    its box edge plus the margin (both sides): not flagged / flagged."""
    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.ood import OOD_MARGIN, box_excess

    meta = load_checkpoint(ROOT / "controllers" / "ann" / ckpt)[1]
    for name, rng in meta["ood_range"].items():
        lo, hi = np.asarray(rng[0]), np.asarray(rng[1])
        mid = 0.5 * (lo + hi)
        span = np.maximum(hi - lo, 1e-6)
        assert box_excess(mid, lo, hi) == 0.0 and box_excess(hi, lo, hi) == 0.0
        for i in range(len(lo)):
            for sign, edge in ((1, hi[i]), (-1, lo[i])):
                x = mid.copy()
                x[i] = edge + sign * 0.99 * OOD_MARGIN * span[i]
                assert box_excess(x, lo, hi) <= OOD_MARGIN, (name, i, sign)
                x[i] = edge + sign * 1.01 * OOD_MARGIN * span[i]
                assert box_excess(x, lo, hi) > OOD_MARGIN, (name, i, sign)
                assert box_excess(x, lo, hi) == pytest.approx(1.01 * OOD_MARGIN)


def test_ood_policies_teacher_and_stop(setup):
    """An OOD frame: `teacher` commands exactly the analytic teacher's qdot (same memory) and
    keeps the flag; `stop` commands zero and ends a kinematic rollout with its own status;
    `continue` keeps the network's command."""
    kin, s, task, law = setup
    obs = observation(task, law, kin)
    mem = law.initial_memory()
    far = dataclasses.replace(obs, q=obs.q + np.array([0, 0.4, 0, 0, 0, 0]))

    def with_policy(policy):
        sc = dataclasses.replace(s, controller=dataclasses.replace(
            s.controller, ann=dataclasses.replace(s.controller.ann,
                                                  on_out_of_distribution=policy)))
        return make_law(sc, task, kin)

    teacher = make_law(dataclasses.replace(s, controller=dataclasses.replace(
        s.controller, name="rives")), task, kin)
    net = with_policy("continue").command(far, mem)
    t = with_policy("teacher").command(far, mem)
    ref = teacher.command(far, mem)
    assert int(net.diagnostics[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION)
    np.testing.assert_array_equal(t.qdot, ref.qdot)
    assert np.max(np.abs(net.qdot - ref.qdot)) > 1e-6  # the network's own differs
    assert int(t.diagnostics[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION)
    stop = with_policy("stop")
    c = stop.command(far, mem)
    assert np.array_equal(c.qdot, np.zeros(6))
    assert int(c.diagnostics[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION_STOP)
    # a start outside the box: the kinematic loop ends at frame 0 with the named status
    far_task = dataclasses.replace(task, q0=task.q0 + np.array([0, 0, 0, 0, 0, 0.75]))
    r = rollout(far_task, stop, kin, steps=20)
    assert r.status == "out_of_distribution" and len(r.t) == 1
    # inside the box the policy changes nothing
    np.testing.assert_array_equal(stop.command(obs, mem).qdot, law.command(obs, mem).qdot)


def test_missing_marks_keep_servoing(setup):
    """Two hidden marks: the masked image network keeps a finite, non-zero command (no
    TARGET_LOST); two left is too few."""
    kin, _, task, law = setup
    obs = observation(task, law, kin)
    vis = obs.visible.copy()
    vis[[3, 6]] = False
    d = law.command(dataclasses.replace(obs, visible=vis, F=None, epipolar_valid=False),
                    law.initial_memory())
    flags = int(d.diagnostics[DIAG_INDEX["faults"]])
    assert flags & int(Fault.FEW_VISIBLE) and not flags & int(Fault.TARGET_LOST)
    assert np.all(np.isfinite(d.qdot)) and np.linalg.norm(d.qdot) > 0
    vis2 = np.zeros(8, bool)
    vis2[:2] = True
    d2 = law.command(dataclasses.replace(obs, visible=vis2, F=None, epipolar_valid=False),
                     law.initial_memory())
    assert int(d2.diagnostics[DIAG_INDEX["faults"]]) & int(Fault.TARGET_LOST)
    assert np.array_equal(d2.qdot, np.zeros(6))


def test_period_mismatch_is_an_error(setup):
    kin, _, task, law = setup
    with pytest.raises(CheckpointError, match="control period of 0.02 s, the task runs at 0.01"):
        AnnLaw.from_checkpoint(DEFAULT, task.camera, kin, 0.01, 8)
    with pytest.raises(CheckpointError, match="trained on 8 features, but the task has 6"):
        AnnLaw.from_checkpoint(DEFAULT, task.camera, kin, 0.02, 6)


def test_shipped_checkpoint_is_small_and_documented():
    import torch

    assert DEFAULT.stat().st_size < 800_000  # three gain networks (factored form), ~136 k weights
    d = torch.load(DEFAULT, weights_only=True)
    assert d["teacher"] in ("rives", "ibvs")
    assert d["provenance"]["config"]["scenario"]
    assert d["provenance"]["code_version"]


def test_shipped_ibvs_taught_checkpoint_servoes_the_case_study():
    """The second shipped network (IBVS teacher) loads with its checks and converges."""
    from controllers.ann.checkpoint import load_checkpoint

    _, meta = load_checkpoint(ROOT / "controllers" / "ann" / "ibvs_taught.pt", num_points=8)
    assert meta["teacher"] == "ibvs"
    kin = PumaKinematics()
    s = load_scenario("ann_ibvs")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    r = rollout(task, law, kin, steps=int(task.duration_s / task.period_s))
    assert r.feature_error_px()[-1] < 1.0


def test_newton_step_refines_the_joint_map_with_the_forward_jacobian(setup):
    """newton_steps = 1: qdot1 = qdot0 + M (V - J_C qdot0); the camera-twist residual
    |J_C qdot - V| falls from the network's error to about its square (checked: >= 20x)."""
    kin, _, task, law = setup
    obs = observation(task, law, kin, k=3)
    mem = law.initial_memory()
    refined = AnnLaw(law.model, law.meta, task.camera, kin, task.period_s, 8,
                     newton_steps=1)
    plain = AnnLaw(law.model, law.meta, task.camera, kin, task.period_s, 8)
    V, _ = plain.twist(obs, mem, np.zeros(len(plain.command(obs, mem).diagnostics)))
    q0 = plain.command(obs, mem).qdot
    q1 = refined.command(obs, mem).qdot
    J = kin.J_C(obs.q)
    r0, r1 = np.linalg.norm(J @ q0 - V), np.linalg.norm(J @ q1 - V)
    assert r0 > 1e-6 and r1 < r0 / 20, (r0, r1)
    with pytest.raises(ValueError, match="newton_steps"):
        AnnLaw(law.model, law.meta, task.camera, kin, task.period_s, 8, newton_steps=4)


@pytest.mark.parametrize("item, key", [
    ("controller.ann.on_out_of_distribution=pause", "on_out_of_distribution"),
    ("controller.ann.ood_margin=-0.1", "ood_margin"),
    ("controller.ann.newton_steps=7", "newton_steps"),
])
def test_bad_ood_and_newton_settings_name_the_key(item, key):
    with pytest.raises(ValueError, match=rf"controller\.ann\.{key}"):
        load_scenario("ann", [item])


def test_stop_policy_ends_the_drake_loop_with_its_status(setup):
    """on_out_of_distribution: stop, a start beyond the joint box: the Drake run ends at its
    first frame with status out_of_distribution (named, with its time)."""
    from simulation.simulate import simulate_task

    kin, s, task, _ = setup
    sc = load_scenario("ann", ["controller.ann.on_out_of_distribution=stop"])
    far = dataclasses.replace(task, q0=task.q0 + np.array([0, 0, 0, 0, 0, 0.75]))
    res = simulate_task(far, make_law(sc, far, kin), kinematics=kin)
    assert res.status == "out_of_distribution", res.message
    assert res.end_time_s < 0.1 and "training box" in res.message
