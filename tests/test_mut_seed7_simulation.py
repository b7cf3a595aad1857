"""simulation/: the real gaps and the tested messages among the survivors of the fresh
seed-7 mutation sample (docs/mutation.md, "simulation/: fresh seeds 7 and 8"): a task
resolved from a scenario keeps its own faults, the kinematic loop's per-frame callback, the
preflight's start view of a moving target, the run monitor's first frame, the state logged
at a quarter frame that is no whole number of plant steps, and the scenario errors that
state their rule, against hand values and the documented behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.preflight import check_task_runs
from simulation.scenario import ScenarioError, load_scenario
from simulation.simulate import simulate_task


def test_a_resolved_task_keeps_its_faults_when_the_scenario_changes(kin):
    """resolve_task copies the scenario's parameter groups: editing the scenario afterwards
    (as a study does between trials) leaves the task as it was resolved."""
    s = load_scenario("case_study", ["faults.intrinsics_error=[0.02, 0, 0, 0]"])
    task = resolve_task(s, kin)
    s.faults.intrinsics_error[0] = 0.5
    s.target.size_m[0] = 1.0
    assert task.faults.intrinsics_error == [0.02, 0.0, 0.0, 0.0]
    assert task.target.size_m[0] == pytest.approx(0.14)


def test_the_rollout_calls_on_frame_with_each_frames_index_observation_and_command(kin):
    """on_frame(k, obs, command) every frame: k = 0, 1, ..., the observation of frame k
    (its time k T) and the command whose rates the rollout logs and applies."""
    s = load_scenario("case_study")
    task = resolve_task(s, kin)
    seen = []
    r = rollout(task, make_law(s, task, kin), kin, steps=5,
                on_frame=lambda k, obs, cmd: seen.append((k, obs.t, cmd.qdot.copy())))
    assert [k for k, _, _ in seen] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([t for _, t, _ in seen], 0.02 * np.arange(5), atol=1e-12)
    np.testing.assert_array_equal(np.stack([q for _, _, q in seen]), r.qdot)
    assert np.abs(r.qdot).max() > 0.0


def test_the_preflight_looks_at_a_moving_target_where_it_starts(kin):
    """The start view is the target's pose at t = 0: a target moving away at 3 m/s (out of
    view within a second) starts in view, so the task may run."""
    s = load_scenario("case_study", ["target.motion=linear", "target.velocity_mps=[3.0, 0, 0]"])
    task = resolve_task(s, kin)
    check_task_runs(task, kin, "moving")  # nothing raised
    s_away = load_scenario("case_study", ["task.initial_joint_offset=[1.0, 0, 0, 0, 0, 0]"])
    with pytest.raises(Exception, match="no mark is in view at the start"):
        check_task_runs(resolve_task(s_away, kin), kin, "away")


def test_the_run_monitor_stops_at_the_first_frame_that_lost_the_target(kin):
    """The camera turned away (the base 1 rad off): the first command (t = 1 ms, frame 0)
    flags TARGET_LOST, and the monitor, which looks at every frame time from T = 20 ms on,
    stops there, naming that time."""
    s = load_scenario("case_study", ["duration_s=0.1",
                                     "task.initial_joint_offset=[1.0, 0, 0, 0, 0, 0]"])
    task = resolve_task(s, kin)
    r = simulate_task(task, make_law(s, task, kin))
    assert r.status == "target_lost"
    assert r.end_time_s == pytest.approx(0.02, abs=1e-9)
    assert r.message == "target lost at t = 0.020 s (0 marks visible)"


def test_the_state_is_logged_every_quarter_frame_when_that_is_no_whole_number_of_steps(kin):
    """30 Hz: T / 4 = 8.33 ms is not a multiple of the 1 ms plant step, so the state has a
    logger of its own at T / 4 (named "state"), from the start posture at t = 0."""
    s = load_scenario("case_study", ["duration_s=0.1", "camera.rate_hz=30"])
    task = resolve_task(s, kin)
    r = simulate_task(task, make_law(s, task, kin))
    t = r.logs["state_t"]
    np.testing.assert_allclose(t[:4], np.arange(4) / 120.0, atol=1e-12)
    assert len(t) == 13  # 0, 1/120, ..., 12/120 = 0.1 s
    np.testing.assert_allclose(r.logs["state"][0, :6], task.q0, atol=1e-12)


@pytest.mark.parametrize("sets, message", [
    (["controller.ibvs.depth_policy=median"],
     "'controller.ibvs.depth_policy' must be current, desired or mean"),
    (["controller.gain_schedule=adaptive", "controller.adaptive.lambda_prime_0=2e6"],
     r"'controller.adaptive.lambda_prime_0' must be in \[0, 1e6\], got 2000000.0"),
    (["torque_control.ki=-1"], r"'torque_control.ki' must be in \[0, 1e6\]"),
])
def test_scenario_errors_state_the_rule(sets, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario("case_study", sets)


def test_an_unreadable_scenario_file_is_refused_naming_it_and_why(tmp_path):
    """A file that is not UTF-8 text (a binary dropped in by mistake) is refused as a
    ScenarioError naming the file and the decoder's reason (was: a bare UnicodeDecodeError,
    which run.py printed without the file's name)."""
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00 not text")
    with pytest.raises(ScenarioError,
                       match=f"cannot read scenario file {path}: .*codec can't decode"):
        load_scenario(str(path))


def test_a_frame_every_plant_step_shares_the_plant_step_logger():
    """frame_sample_stride's documented m for T = dt: every frame time k T is k x 1 x dt
    (a run cannot ask for it: validate keeps T >= 2 dt; the function is exact either way)."""
    from simulation.servo import frame_sample_stride

    assert frame_sample_stride(0.001, 0.001, 0.5) == 1
    assert frame_sample_stride(0.002, 0.001, 0.5) == 2
