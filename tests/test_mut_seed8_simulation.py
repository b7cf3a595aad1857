"""simulation/: the real gaps and the tested messages among the survivors of the fresh
seed-8 mutation sample (docs/mutation.md, "simulation/: fresh seeds 7 and 8"): the plant's
step from the scenario, a run stopped once held converged, a rendered run's detected depths
and its target drawn once, which runs report failed depth estimates, a one-frame observe
with estimated depths, the calibration's method argument, the tracking lag of one frame,
and the scenario errors that state their rule or name the list item, against hand values
and the documented behaviour."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph

from simulation.build import make_law, resolve_task
from simulation.calibration import calibration_views
from simulation.metrics import tracking_lag_px
from simulation.scenario import ScenarioError, load_scenario
from simulation.servo import build_servo_diagram
from simulation.simulate import simulate_task
from simulation.task import observe
from vision.marks import observe_marks


def _run(kin, sets, **kw):
    s = load_scenario("case_study", sets)
    task = resolve_task(s, kin)
    return task, simulate_task(task, make_law(s, task, kin), **kw)


def test_the_plant_steps_at_the_scenarios_plant_time_step(kin):
    s = load_scenario("case_study", ["duration_s=0.1",
                                     "torque_control.plant_time_step_s=0.0005"])
    task = resolve_task(s, kin)
    servo = build_servo_diagram(task, make_law(s, task, kin))
    assert servo.plant.time_step() == 0.0005


def test_a_run_held_converged_for_stop_after_is_stopped_there(kin):
    """Started at the goal (no joint offset): the monitor reads the error from t = 2T =
    0.04 s on, below 1 px from then, so with stop_after_converged_s 0.1 the run stops at
    0.04 + 0.1 = 0.14 s as converged."""
    _, r = _run(kin, ["duration_s=1.0", "task.initial_joint_offset=[0, 0, 0, 0, 0, 0]"],
                stop_after_converged_s=0.1)
    assert r.status == "converged" and r.message == "converged, held 0.1 s"
    assert r.end_time_s == pytest.approx(0.14, abs=1e-9)


def test_a_rendered_run_logs_its_detected_depths_and_their_error(kin):
    """The rendered camera's depths at the detected marks are logged beside the projected
    ones, and the run reports their relative error (a few % at most here, 0.06 s)."""
    task, r = _run(kin, ["duration_s=0.06", "camera.model=rendered"])
    assert r.logs["depth_detected"].shape == r.logs["depth_projected"].shape == (3, 8)
    err = r.metrics["detected_depth_relative_error"]
    assert err is not None and 0.0 < err["median"] < 0.05


def test_a_rendered_moving_target_is_drawn_once(kin):
    """With the rendered camera the target's box and marks are the renderer's geometry
    (illustration role too); the target system registers none of its own, so each mark is
    drawn once."""
    s = load_scenario("case_study", ["camera.model=rendered", "target.motion=linear",
                                     "target.velocity_mps=[0.01, 0, 0]"])
    task = resolve_task(s, kin)
    servo = build_servo_diagram(task, make_law(s, task, kin))
    sg = next(x for x in servo.diagram.GetSystems() if isinstance(x, SceneGraph))
    insp = sg.model_inspector()
    names = Counter(insp.GetName(g) for g in insp.GetAllGeometryIds(Role.kIllustration))
    assert max(names.values()) == 1
    assert "target::mark0_render" in names
    assert not {"target::body", "target::mark0"} & set(names)


@pytest.mark.parametrize("depth, failed", [("desired", None), ("true", None),
                                           ("estimated", 0)])
def test_failed_depth_estimates_are_counted_only_for_estimated_depths(kin, depth, failed):
    """depth_estimate_failed_frames counts PnP failures; the desired depths also pass
    through a DepthSource (and log its status) but estimate nothing: None, as for the
    true depths. The case study's PnP never fails (0)."""
    _, r = _run(kin, ["duration_s=0.06", f"sensing.depth={depth}"])
    assert ("depth_status" in r.logs) is (depth != "true")
    assert r.metrics["depth_estimate_failed_frames"] == failed


def test_a_one_frame_observe_estimates_the_depths_from_no_pose(kin):
    """observe without a SensingState starts afresh: PnP from the noise-free frame alone
    gives the true depths (by the projection of the marks) to rounding."""
    s = load_scenario("case_study", ["sensing.depth=estimated"])
    task = resolve_task(s, kin)
    obs = observe(task, kin, task.q0, 0)
    _, Z, _ = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT(0.0), task.p_TM)
    np.testing.assert_allclose(obs.Z, Z, rtol=0, atol=1e-9)


def test_the_calibration_method_argument_replaces_the_scenarios(kin):
    """calibration_views(..., method="dlt") on an lsq scenario is the dlt scenario's
    calibration (the same seeded views and noise), not the lsq one."""
    s = load_scenario("case_study", ["calibration.noise_px=1.0"])
    assert s.calibration.method == "lsq"
    dlt = load_scenario("case_study", ["calibration.noise_px=1.0", "calibration.method=dlt"])
    by_argument = calibration_views(s, kin, poses=3, method="dlt")
    by_key = calibration_views(dlt, kin, poses=3)
    lsq = calibration_views(s, kin, poses=3)
    for a, b, c in zip(by_argument, by_key, lsq, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_allclose(a.K, b.K, rtol=1e-12)
        assert np.abs(a.K - c.K).max() > 1e-6  # the two methods differ on noisy pixels


def test_the_tracking_lag_of_one_frame_is_its_error():
    assert tracking_lag_px(np.array([0.0]), np.array([3.5]), 0.5) == 3.5
    assert tracking_lag_px(np.zeros(0), np.zeros(0), 0.5) is None
    # the last half of 0..0.3 s: t >= 0.15 s, max(2, 1) = 2
    assert tracking_lag_px(np.array([0.0, 0.1, 0.2, 0.3]), np.array([9.0, 5.0, 2.0, 1.0]),
                           0.5) == 2.0


@pytest.mark.parametrize("sets, message", [
    (["controller.pbvs.max_rms_px=2000"],
     r"'controller.pbvs.max_rms_px' must be in \(0, 1000\] px, got 2000.0"),
    (["calibration.rig_distance_m=5"], r"'calibration.rig_distance_m' must be in \[0.2, 2\] m"),
    (["task.initial_q=[0, 0.6, -2.9, 0, 2.0, 1.5708]"],
     r"'task.initial_q' puts the arm outside the joint limits: "
     r"\[0.0, 0.6, -2.9, 0.0, 2.0, 1.571\]"),
    (["task.desired_q=[0, 0.6, abc, 0, -0.5, 1.5708]"],
     r"key 'task.desired_q\[2\]' must be a number, got 'abc'"),
])
def test_scenario_errors_state_the_rule_or_name_the_item(sets, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario("case_study", sets)
