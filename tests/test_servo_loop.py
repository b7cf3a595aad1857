"""The whole Drake loop: convergence, limits, a moving target, and bad scenario files."""

from __future__ import annotations

import numpy as np
import pytest

from models.puma560 import EFFORT_LIMITS, JOINT_LIMITS_RAD
from simulation.build import make_law, resolve_task
from simulation.metrics import feature_error_px
from simulation.scenario import ScenarioError, load_scenario
from simulation.simulate import simulate_task


def test_ibvs_case_study_converges_within_limits(case_study, case_task, kin):
    result = simulate_task(case_task, make_law(case_study, case_task, kin), kinematics=kin)
    m = result.metrics
    assert result.status == "converged", m["message"]
    assert m["final_feature_error_px"] < 1.0
    assert m["time_to_converge_s"] < case_study.duration_s
    q = result.logs["state"][:, :6]
    assert np.all(q >= JOINT_LIMITS_RAD[:, 0]) and np.all(q <= JOINT_LIMITS_RAD[:, 1])
    assert np.all(np.abs(result.logs["torque_requested"]) < EFFORT_LIMITS), "torque saturated"
    assert m["torque_saturation_fraction"] == 0.0
    assert not m["joint_limit_violated"]
    # The ground-truth camera pose error goes to zero with the feature error (Fig. 12).
    assert np.linalg.norm(result.logs["pose_error"][-1]) < 1e-3
    assert np.all(np.isfinite(result.logs["state"]))


def test_diagram_has_the_named_parts(case_study, case_task, kin):
    """The loop's systems, and no more: every system costs the simulator something at every
    plant step, so a static target, the desired features and the frame's logger are no
    systems of their own (anchored geometry, constructor constants, the plant-step logger)."""
    from simulation.servo import build_servo_diagram

    floor = {"plant", "scene_graph", "command_filter", "command_integrator", "desired_state",
             "inverse_dynamics_controller", "effort_limits"}
    servo = build_servo_diagram(case_task, make_law(case_study, case_task, kin))
    names = {s.get_name() for s in servo.diagram.GetSystems()}
    assert names == floor | {"camera_feature_projector", "ibvs_controller", "log_plant_step",
                             "log_plant_step_mux"}
    assert "camera_feature_projector" in servo.diagram.GetGraphvizString()
    # A moving target keeps its trajectory source and TargetPose.
    s = load_scenario("moving_target", ["duration_s=0.1"])
    task = resolve_task(s, kin)
    names = {x.get_name() for x in build_servo_diagram(task, make_law(s, task, kin))
             .diagram.GetSystems()}
    assert {"target", "target_trajectory"} <= names


def _tracking_bound(kin, scenario: str) -> tuple[float, np.ndarray]:
    s = load_scenario(scenario, ["duration_s=6.0"])
    task = resolve_task(s, kin)
    result = simulate_task(task, make_law(s, task, kin), kinematics=kin)
    # A moving target is "tracking" (bounded lag), or "converged" if the lag stays below 1 px.
    assert result.status in ("tracking", "converged"), result.message
    assert result.metrics["tracking_lag_px"] == pytest.approx(
        np.max(feature_error_px(result.logs["uv"], task.uv_desired, result.logs["visible"])[
            result.logs["uv_t"] >= 3.0 - 1e-9]))
    err = feature_error_px(result.logs["uv"], task.uv_desired, result.logs["visible"])
    return float(np.max(err[result.logs["uv_t"] > 3.0])), err


def test_moving_target_is_tracked_with_bounded_error(kin, record_property):
    bound, err = _tracking_bound(kin, "moving_target")
    ff_bound, _ = _tracking_bound(kin, "moving_target_feedforward")
    record_property("tracking_error_bound_px", bound)
    record_property("tracking_error_bound_feedforward_px", ff_bound)
    print(f"moving target: tracking error after 3 s below {bound:.2f} px (plain IBVS), "
          f"{ff_bound:.2f} px (with target-motion feedforward)")
    assert bound < 15.0
    assert err[0] > 5 * bound  # the error did fall from the start to the tracking band
    # Plain IBVS lags by about v / lambda; the feedforward estimate removes most of it.
    assert ff_bound < 0.2 * bound


def test_bad_scenario_file_names_key_and_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera:\n  fxx: 800\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml.*unknown key 'camera\.fxx'"):
        load_scenario(str(bad))
    bad.write_text("camera:\n  rate_hz: -5\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml.*camera\.rate_hz"):
        load_scenario(str(bad))
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def test_frame_logs_are_aligned_with_frame_times(case_study, case_task, kin):
    """Row k of a camera-rate log is the frame taken at k T from the posture at k T."""
    from vision.marks import observe_marks

    task = resolve_task(load_scenario("case_study", ["duration_s=0.3"]), kin)
    result = simulate_task(task, make_law(case_study, task, kin), kinematics=kin)
    logs = result.logs
    T = task.period_s
    np.testing.assert_allclose(logs["uv_t"][:5], T * np.arange(5), atol=1e-12)
    for k in (0, 1, 5, 12):
        i = int(np.flatnonzero(np.isclose(logs["state_t"], k * T))[0])
        uv, _, _ = observe_marks(task.camera, kin.X_WC(logs["state"][i, :6]), task.X_WT0,
                                 task.p_TM)
        np.testing.assert_allclose(logs["uv"][k], uv.reshape(-1), atol=1e-9)
    # The command logged at frame k is the law's answer to frame k.
    law = make_law(case_study, task, kin)
    from controllers.base import Observation

    k = 5
    i = int(np.flatnonzero(np.isclose(logs["state_t"], k * T))[0])
    uv = logs["uv"][k].reshape(-1, 2)
    q = logs["state"][i, :6]
    from vision.marks import observe_marks as om

    _, Z, vis = om(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)
    # The controller reads the arm state 1 ms after the frame; use that posture.
    j = int(np.flatnonzero(logs["state_t"] >= k * T + 1e-3 - 1e-12)[0])
    expected = law.command(Observation(uv, task.uv_desired, Z, vis, logs["state"][j, :6]),
                           law.initial_memory()).qdot
    assert np.linalg.norm(logs["command"][k] - expected) < 0.05 * np.linalg.norm(expected)


def test_kinematic_loop_agrees_with_the_drake_loop(case_study, case_task, kin):
    """The dynamics-free fast path and the torque-controlled loop reach the goal alike."""
    from simulation.kinematic_loop import rollout

    law = make_law(case_study, case_task, kin)
    fast = rollout(case_task, law, kin, steps=int(case_study.duration_s * case_task.rate_hz))
    drake = simulate_task(case_task, make_law(case_study, case_task, kin), kinematics=kin)
    err_fast = fast.feature_error_px()
    err_drake = feature_error_px(drake.logs["uv"], case_task.uv_desired, drake.logs["visible"])
    # IBVS with the exact L makes the error decay by (1 - gain T) = 0.92 per frame. The
    # kinematic loop applies q += qdot T exactly: 0.91993-0.91999 per frame over frames
    # 20-55 (measured), so 1e-3. The torque loop (filter + computed-torque tracking) lags
    # the command in the first frames, then decays at nearly the same rate: 0.9183-0.9201
    # (measured), so 3e-3.
    gain_T = law.gain * case_task.period_s
    for err, tol in ((err_fast, 1e-3), (err_drake, 3e-3)):
        np.testing.assert_allclose(err[21:56] / err[20:55], 1.0 - gain_T, atol=tol)
    # Sampled every 10 frames over the first 60 (99 px down to 1 px), the two curves differ
    # by at most 16.8 % (measured: the Drake loop is 14 % above at frame 5, then 13-17 %
    # below after the transient); rtol 0.2. No atol: every sample is above 1 px.
    k = np.arange(0, 60, 10)
    assert np.all(err_fast[k] > 1.0)
    np.testing.assert_allclose(err_drake[k], err_fast[k], rtol=0.2, atol=0.0)
    assert err_fast[-1] < 1e-3 and err_drake[-1] < 1e-3
    np.testing.assert_allclose(fast.q[-1], drake.logs["state"][-1, :6], atol=1e-4)
