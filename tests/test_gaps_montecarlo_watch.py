"""Behaviour no test pinned, found by mutation testing (docs/mutation.md, "killable, left"):
montecarlo's flags, trial draws and judged columns; the executor's seeds, its report of broken
jobs and its failed count; the run watch's stops on hand-made error sequences; summarize's
empty-log and depth-status edges; scenario edges and messages. Every expected value is worked
here by hand (or is a documented default).
"""

from __future__ import annotations

import copy
import inspect
import json
import types

import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, DiagramBuilder, EventStatus, LeafSystem

from controllers.base import DIAG_INDEX, DIAGNOSTICS, Fault
from experiments import parallel
from experiments.montecarlo import cli as mc_cli
from experiments.montecarlo import judge
from experiments.montecarlo.trials import draw_trial_scenario
from experiments.sampling import LIMIT_MARGIN_RAD, MONTECARLO_RANGES
from simulation.scenario import Scenario, ScenarioError, load_scenario, validate

# The PUMA 560's joint limits (deg), published: Corke, "A robotics toolbox for MATLAB" (1996).
LIMITS_DEG = np.array([(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100),
                       (-266, 266)], float)


# ----------------------------------------------------------------------------- montecarlo CLI
def test_the_default_seed_is_zero():
    assert mc_cli.parse_args([]).seed == 0  # USAGE: [--seed S], 0 unless given
    assert mc_cli.parse_args(["--seed", "7"]).seed == 7


def test_address_reaches_the_executor(tmp_path, monkeypatch):
    """--backend ray --address A: run() is called with address A (the real run() then runs
    the trials here, in this process, so no Ray cluster is started or joined)."""
    real_run = parallel.run
    calls = []

    def recording_run(fn, jobs, **kwargs):
        inspect.signature(real_run).bind(fn, jobs, **kwargs)  # the real signature accepts it
        calls.append(kwargs)
        return real_run(fn, jobs, workers=1, backend="local", address=None,
                        progress=False)

    monkeypatch.setattr(parallel, "run", recording_run)
    out = tmp_path / "mc"
    rc = mc_cli.main(["--trials", "1", "--duration", "0.2", "--kinematic", "--quiet",
                      "--backend", "ray", "--address", "10.1.2.3:6379", "--out", str(out)])
    assert rc == 0
    assert [c["address"] for c in calls] == ["10.1.2.3:6379"]
    assert calls[0]["backend"] == "ray"
    assert json.loads((out / "summary.json").read_text())["meta"]["backend"] == "ray"


# ----------------------------------------------------------------------------- trials
@pytest.mark.parametrize("seed,trial", [(0, 0), (3, 1), (11, 4)])
def test_a_drawn_trial_is_the_row_it_reports(seed, trial, kin, case_study):
    s, drawn = draw_trial_scenario(case_study, MONTECARLO_RANGES, seed, trial, kin)
    k = s.task
    lo = np.deg2rad(LIMITS_DEG[:, 0]) + LIMIT_MARGIN_RAD
    hi = np.deg2rad(LIMITS_DEG[:, 1]) - LIMIT_MARGIN_RAD
    assert np.all(np.asarray(k.desired_q) >= lo - 1e-12)
    assert np.all(np.asarray(k.desired_q) <= hi + 1e-12)
    assert k.initial_q == []  # the start is the desired posture plus the drawn offset
    assert 1 <= drawn["draws"] <= 200
    assert drawn["task_seed"] == s.seed and 0 <= s.seed < 2**31 - 1
    np.testing.assert_allclose(drawn["desired_q"], k.desired_q, atol=1e-5)
    np.testing.assert_allclose(drawn["initial_offset"], k.initial_joint_offset, atol=1e-5)
    assert drawn["offset_norm_rad"] == pytest.approx(
        np.sqrt(np.sum(np.square(k.initial_joint_offset))), rel=1e-12)
    # The target's depth in the desired camera frame is the z it was placed at.
    assert drawn["target_depth_m"] == pytest.approx(k.target_xyz_in_camera[2], abs=1e-9)
    # The start view sees every mark (else the trial is redrawn).
    from simulation.build import resolve_task
    from vision.marks import observe_marks

    task = resolve_task(s, kin)
    _, _, vis = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT0, task.p_TM)
    assert np.all(vis)


def test_the_base_scenario_is_left_alone(kin, case_study):
    before = copy.deepcopy(case_study)
    draw_trial_scenario(case_study, MONTECARLO_RANGES, 0, 0, kin)
    assert case_study == before


def test_desired_postures_are_clipped_to_the_limits_less_the_margin(kin, case_study):
    """A family wide enough that the drawn desired postures fall past the joint limits:
    the kept draw (the `draws`-th of the trial's stream) is clipped, by hand, to
    [lower limit + margin, upper limit - margin]; joints land on both edges."""
    import dataclasses

    from experiments.montecarlo.trials import TASK_STREAM, trial_rng
    from experiments.sampling import draw_task_values

    wide = dataclasses.replace(MONTECARLO_RANGES, posture_range_rad=[4.0] * 6)
    lo = np.deg2rad(LIMITS_DEG[:, 0]) + LIMIT_MARGIN_RAD
    hi = np.deg2rad(LIMITS_DEG[:, 1]) - LIMIT_MARGIN_RAD
    at_lo = at_hi = 0
    for trial in range(6):
        s, drawn = draw_trial_scenario(case_study, wide, 1, trial, kin)
        rng = trial_rng(1, trial, TASK_STREAM)
        for _ in range(drawn["draws"]):  # each attempt: the four task draws, then a seed
            d = draw_task_values(case_study.task, wide, rng)
            rng.integers(0, 2**31 - 1)
        q = np.asarray(s.task.desired_q)
        np.testing.assert_allclose(q, np.minimum(np.maximum(d.q_desired, lo), hi), atol=1e-12)
        at_lo += int(np.sum(np.isclose(q, lo, rtol=0, atol=1e-12)))
        at_hi += int(np.sum(np.isclose(q, hi, rtol=0, atol=1e-12)))
    assert at_lo >= 1 and at_hi >= 1


def test_the_draw_count_of_a_first_draw_that_is_valid(kin, case_study):
    """draws = attempts made: 1 when the first values drawn are kept. With every limit and
    view check passed on the first try, the kept values are the stream's first draw."""
    from experiments.montecarlo.trials import TASK_STREAM, trial_rng
    from experiments.sampling import draw_task_values

    counts = []
    for trial in range(4):
        s, drawn = draw_trial_scenario(case_study, MONTECARLO_RANGES, 0, trial, kin)
        counts.append(drawn["draws"])
        first = draw_task_values(case_study.task, MONTECARLO_RANGES,
                                 trial_rng(0, trial, TASK_STREAM))
        same = np.allclose(s.task.target_xyz_in_camera, first.target_xyz, atol=1e-12)
        assert same == (drawn["draws"] == 1)
    assert 1 in counts


# ----------------------------------------------------------------------------- judge
def test_the_judge_needs_a_settled_status_and_a_true_error_below_the_threshold(case_task, kin):
    q_d = np.asarray(case_task.q_desired)  # the marks land on their desired pixels: 0 px
    ok = judge._judge(case_task, kin, "converged", q_d, 0.0)
    assert ok["final_true_error_px"] == pytest.approx(0.0, abs=1e-6)
    assert ok["converged"] is True
    for status in ("not_converged", "tracking"):
        assert judge._judge(case_task, kin, status, q_d, 0.0)["converged"] is True
    for status in ("diverged", "target_lost", "nonfinite", "exception", "error"):
        assert judge._judge(case_task, kin, status, q_d, 0.0)["converged"] is False
    far = judge._judge(case_task, kin, "converged", np.asarray(case_task.q0), 0.0)
    assert far["final_true_error_px"] > case_task.converge_px and far["converged"] is False


def _drake_row(depth: str, kin):
    from simulation.build import make_law, resolve_task

    s = load_scenario("case_study", ["duration_s=0.1", f"sensing.depth={depth}"])
    task = resolve_task(s, kin)
    return judge._run_drake(task, make_law(s, task, kin), kin, 0.2)


def test_a_drake_trial_reports_its_depth_errors(kin):
    """sensing.depth=desired: the controller gets the desired depths, which differ from the
    true ones at the start (the arm is away from the goal): a median and a larger p95."""
    row = _drake_row("desired", kin)
    p50, p95 = row["depth_rel_err_p50"], row["depth_rel_err_p95"]
    assert p50 is not None and p95 is not None
    assert 0.0 < p50 < p95 < 1.0
    truth = _drake_row("true", kin)  # the received depths are the truth: no error columns
    assert truth["depth_rel_err_p50"] is None and truth["depth_rel_err_p95"] is None


# ----------------------------------------------------------------------------- parallel
def test_job_seeds_are_63_bit():
    seeds = [parallel.job_seed(b, j) for b in (0, 1, 2**32 - 1) for j in range(200)]
    assert all(0 <= s < 2**63 for s in seeds)
    assert max(seeds) >= 2**61  # they use the 63 bits (all 600 below 2^61: p = 4^-600)
    assert any(s % 2 for s in seeds)  # a shifted-left seed would always be even
    # The top 63 of the first 64-bit word of SeedSequence([base, crc32(repr(id))]), by hand.
    import zlib

    word = np.random.SeedSequence([5, zlib.crc32(b"'a'")]).generate_state(1, np.uint64)[0]
    assert parallel.job_seed(5, "a") == int(word) // 2


def test_the_failed_count_the_bar_shows(monkeypatch):
    import tqdm as tqdm_module

    postfixes = []

    class Bar(tqdm_module.tqdm):
        def set_postfix(self, *args, **kwargs):
            postfixes.append(kwargs.get("failed"))
            return super().set_postfix(*args, **kwargs)

    monkeypatch.setattr(tqdm_module, "tqdm", Bar)
    fails = ["", "raise", "", "raise", "raise", ""]
    jobs = [parallel.ProbeJob(i, n=3, fail=f) for i, f in enumerate(fails)]
    outs = list(parallel.run(parallel.probe, jobs, workers=1, backend="local",
                             progress=False))
    assert [o.ok for o in outs] == [f == "" for f in fails]
    # No failure yet: no postfix; then the running count of failed jobs, once per job after.
    assert postfixes == [1, 1, 2, 3, 3]


def test_broken_jobs_are_reported_in_job_order():
    """Jobs in flight when a worker died are retried one at a time, in job order: the dying
    ones are reported as WorkerDied in that order, the innocent ones get their results."""
    fails = ["", "die", "", "die", "", ""]
    jobs = [parallel.ProbeJob(i, n=3, seconds=0.3 if f == "" else 0.0, fail=f)
            for i, f in enumerate(fails)]
    src = parallel._Source(jobs, window=100)
    try:
        outs = list(parallel._run_local(parallel.probe, src, 3))
    finally:
        parallel.close_pool()
    assert sorted(o.index for o in outs) == list(range(6))
    died = [o.index for o in outs if o.error == parallel.WORKER_DIED]
    assert died == [1, 3]
    assert all(o.ok for o in outs if o.index not in (1, 3))
    # The first three were in flight when job 1 died: retried alone, in order 0, 1, 2.
    assert [o.index for o in outs[:3]] == [0, 1, 2]


# ----------------------------------------------------------------------------- the watch
class _Diagnostics(LeafSystem):
    """The controller's stand-in: its diagnostics output is a parameter the test sets."""

    def __init__(self):
        super().__init__()
        n = len(DIAGNOSTICS)
        self.DeclareNumericParameter(BasicVector(np.zeros(n)))
        self.diagnostics_port = self.DeclareVectorOutputPort(
            "diagnostics", n, lambda c, out: out.SetFromVector(
                c.get_numeric_parameter(0).get_value()))


class _Rig:
    """A real Drake diagram for simulate._Watch: the PUMA's plant and a diagnostics source
    whose vector (the error, the faults) and the arm's state are set frame by frame."""

    def __init__(self, period_s=0.25, converge_px=1.0, divergence_frames=3, stop_after=None):
        from pydrake.multibody.plant import MultibodyPlant

        from models.puma560 import add_puma560
        from simulation.simulate import _Watch

        builder = DiagramBuilder()
        plant = builder.AddSystem(MultibodyPlant(0.0))
        model = add_puma560(plant)
        plant.Finalize()
        src = builder.AddSystem(_Diagnostics())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant, self.model, self.src = plant, model, src
        servo = types.SimpleNamespace(controller=src, plant=plant, model=model)
        self.task = types.SimpleNamespace(period_s=period_s, converge_px=converge_px,
                                          divergence_frames=divergence_frames)
        self.watch = _Watch(servo, self.task, stop_after)

    def frame(self, k, err=0.0, faults=0, state=None):
        """The watch's call at frame time k T with this error (px), faults and arm state."""
        diag = np.zeros(len(DIAGNOSTICS))
        diag[DIAG_INDEX["feature_error_px"]] = err
        diag[DIAG_INDEX["faults"]] = int(faults)
        diag[DIAG_INDEX["n_visible"]] = 4
        self.src.GetMyMutableContextFromRoot(self.context).get_mutable_numeric_parameter(
            0).SetFromVector(diag)
        x = np.zeros(12) if state is None else state  # the plant holds the PUMA alone
        self.plant.GetMyMutableContextFromRoot(self.context).SetContinuousState(x)
        self.context.SetTime(k * self.task.period_s)
        return self.watch(self.context).severity() == \
            EventStatus.Severity.kReachedTermination

    def run(self, errors, first_k=2):
        """Frames first_k, first_k + 1, ... with these errors; the frame it stopped at."""
        for i, e in enumerate(errors):
            if self.frame(first_k + i, e):
                return first_k + i
        return None


def test_stop_after_converged_holds_exactly_that_long():
    # T = 0.25 s (exact in binary), stop_after = 0.5 s = 2 frames: below 1 px from frame 4
    # (t = 1.0 s) on, held 0.5 s at frame 6 (t = 1.5 s).
    rig = _Rig(stop_after=0.5)
    assert rig.run([5.0, 3.0, 0.5, 0.4, 0.3, 0.2, 0.1]) == 6
    assert rig.watch.status == "converged"
    assert rig.watch.message == "converged, held 0.5 s"
    # An error back above the threshold restarts the clock: below at 4, above at 5, below
    # from 6 (t = 1.5 s): held 0.5 s at frame 8.
    rig = _Rig(stop_after=0.5)
    assert rig.run([5.0, 3.0, 0.5, 2.0, 0.5, 0.5, 0.5, 0.5]) == 8
    # Without stop_after the run never stops for convergence.
    assert _Rig(stop_after=None).run([0.1] * 10) is None


def test_divergence_is_against_the_first_error_and_ten_times_the_threshold():
    # divergence_frames = 3: three growths in a row, and err > max(10 px, 2 x errors[0]).
    # errors[0] = 8 at frame 2: the bar is 16 px. 9 < 12 < 16 < 16.5: the third growth, at
    # 16 px, is on the bar (not past it), the fourth (16.5 px) stops the run at frame 6.
    rig = _Rig()
    assert rig.run([8.0, 9.0, 12.0, 16.0, 16.5]) == 6
    assert rig.watch.status == "diverged"
    assert rig.watch.message == "feature error grew for 3 frames, 16.5 px at t = 1.500 s"
    # The second error (30) is not the reference: 8 -> 30 -> 31 -> 32 grows 3 times, and
    # 32 > 2 x 8 stops it at frame 5 (a reference of 30 would need 60 px).
    rig = _Rig()
    assert rig.run([8.0, 30.0, 31.0, 32.0]) == 5
    # A small start: the 10 x converge_px floor (10 px) rules. 1 -> 2 -> 3 -> 9.9 grows
    # three times but stays under 10 px; 10.5 stops it.
    rig = _Rig()
    assert rig.run([1.0, 2.0, 3.0, 9.9, 10.5]) == 6
    # Growth interrupted: no stop however large the error.
    assert _Rig().run([8.0, 30.0, 29.0, 40.0, 39.0, 50.0]) is None


def test_the_nonfinite_stops_and_their_messages():
    rig = _Rig()
    x = np.zeros(12)
    x[7] = np.nan
    assert rig.frame(0, state=x)  # at the very first frame (t = 0), before any command
    assert rig.watch.status == "nonfinite"
    assert rig.watch.message == "non-finite arm state at t = 0.000 s"
    rig = _Rig()
    assert not rig.frame(0) and not rig.frame(1)
    assert rig.frame(3, faults=Fault.NONFINITE)
    assert rig.watch.status == "nonfinite"
    assert rig.watch.message == "non-finite command at t = 0.750 s"
    # A frame time seen twice is looked at once.
    rig = _Rig()
    assert not rig.frame(1)
    assert not rig.frame(1, state=x)


# ----------------------------------------------------------------------------- summarize
def _hand_logs(task, errors=(5.0, 2.0, 0.5)):
    T, N = len(errors), task.num_points
    uv = np.array([(task.uv_desired + np.array([0.6, 0.8]) * e).reshape(-1) for e in errors])
    state = np.zeros((T, 12))
    state[:, :6] = task.q_desired
    t = 0.02 * np.arange(T)
    return {"uv": uv, "uv_t": t, "visible": np.ones((T, N)), "state": state, "state_t": t,
            "torque_requested": np.zeros((0, 6)), "torque_requested_t": np.zeros(0),
            "torque": np.zeros((0, 6)), "diagnostics": np.zeros((T, len(DIAGNOSTICS))),
            "diagnostics_t": t, "pose_error": np.zeros((T, 6))}


def test_an_empty_torque_log_is_not_saturated(case_task, kin):
    from simulation.simulate import summarize

    m = summarize(case_task, _hand_logs(case_task), "ibvs", None, "", 0.04, 1.0, kin)
    assert m["torque_saturation_fraction"] == 0.0
    assert m["peak_torque_Nm"] == 0.0
    assert m["final_feature_error_px"] == pytest.approx(0.5)


def test_a_depth_status_log_counts_failed_poses_only_for_estimated_depths(case_task, kin):
    import dataclasses

    from simulation.simulate import summarize

    logs = _hand_logs(case_task)
    logs["depth_status"] = np.zeros((3, 3))  # no pose in any frame
    for depth, failed in (("true", None), ("desired", None), ("estimated", 3)):
        task = dataclasses.replace(case_task, sensing=dataclasses.replace(case_task.sensing,
                                                                           depth=depth))
        m = summarize(task, logs, "ibvs", None, "", 0.04, 1.0, kin)
        assert m["depth_estimate_failed_frames"] == failed, depth


# ----------------------------------------------------------------------------- scenario
def test_a_one_pixel_high_image_is_accepted():
    s = copy.deepcopy(Scenario())
    s.camera.height, s.camera.cy = 1, 0.5
    validate(s, "edge.yaml")  # [1, 16384] px: 1 is the lower edge
    s.camera.width, s.camera.cx = 1, 0.5
    validate(s, "edge.yaml")
    s.camera.height = 0
    with pytest.raises(ScenarioError, match="camera.width/height"):
        validate(s, "edge.yaml")


def test_a_nested_nonfinite_value_names_the_file_and_the_key():
    """Every key has a range check that refuses nan first, so the last net (a key added
    without one) is called directly."""
    from simulation.scenario import _check_finite

    s = copy.deepcopy(Scenario())
    s.controller.adaptive.lambda_0 = float("inf")  # two levels down
    with pytest.raises(ScenarioError) as e:
        _check_finite(s, "my_scenario.yaml")
    assert str(e.value) == ("my_scenario.yaml: 'controller.adaptive.lambda_0' must be finite, "
                            "got inf")
    s = copy.deepcopy(Scenario())
    s.target.velocity_mps[1] = float("nan")
    with pytest.raises(ScenarioError) as e:
        _check_finite(s, "my_scenario.yaml")
    assert str(e.value) == "my_scenario.yaml: 'target.velocity_mps[1]' must be finite, got nan"


def test_the_usage_line_names_every_controller_and_every_flag(monkeypatch):
    """montecarlo's usage line is written by hand: it names each law --controller takes and
    each option the parser has (it said ibvs|rives|ann|all after three laws were added, and
    left out --stop-after, --no-progress and --no-meshcat)."""
    import argparse

    usage = mc_cli.USAGE
    assert "[--controller ibvs|rives|ann|pbvs|ibvs2half|partitioned|all]" in usage
    flags = set()
    parse = argparse.ArgumentParser.parse_args

    def capture(self, args=None, namespace=None):
        flags.update(o for a in self._actions for o in a.option_strings if o.startswith("--"))
        return parse(self, args, namespace)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    mc_cli.parse_args([])
    assert "--trials" in flags and "--resume" in flags
    assert sorted(f for f in flags - {"--help"} if f"[{f}" not in usage) == []
