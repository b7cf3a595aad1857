"""metrics.json of a run from hand-made logs (simulation.simulate.summarize), worked by hand.

Five camera frames whose feature errors are set by construction (every mark shifted by the
same pixel vector), a state log at twice the camera rate with one sample past a joint limit
and one past a velocity limit, a requested torque at the effort limit, a camera that backs
away by 3 cm: each metric is the value README's summary describes, computed here on paper.
Written against surviving mutants of simulation/ (docs/mutation.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.base import DIAG_INDEX, DIAGNOSTICS, Fault
from simulation.scenario import TargetParams
from simulation.simulate import summarize

# Published / assumed PUMA 560 limits (docs/puma560_model.md), by hand.
EFFORT_NM = np.array([97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
VELOCITY_RAD_S = np.array([8.0, 10.0, 10.0, 5.0, 5.0, 5.0])
Q1_MAX_RAD = np.deg2rad(225.0)
ERRORS_PX = [5.0, 2.0, 0.5, 0.8, 0.3]


def logs_of(task, errors=ERRORS_PX):
    T, N = len(errors), task.num_points
    uv = np.array([(task.uv_desired + np.array([0.6, 0.8]) * e).reshape(-1) for e in errors])
    S = 2 * T
    state = np.zeros((S, 12))
    state[:, :6] = task.q_desired
    state[:, 0] += np.linspace(0.0, 0.09, S)  # the waist turns: the camera moves
    state[7, 1] = Q1_MAX_RAD + 0.01  # past joint 1's upper limit at t = 0.07 s
    state[:, 6:] = 0.5
    state[3, 6 + 3] = -5.5  # past joint 3's velocity limit (5 rad/s) at t = 0.03 s
    tau_req = np.zeros((S, 6))
    tau_req[4] = 0.5 * EFFORT_NM
    tau_req[6, 2] = -EFFORT_NM[2]  # at the limit: saturated, at t = 0.06 s
    tau = tau_req.copy()
    tau[5, 4] = -17.5
    diag = np.zeros((T, len(DIAGNOSTICS)))
    diag[:, DIAG_INDEX["jacobian_condition"]] = [10, 30, -40, 20, 5]
    diag[:, DIAG_INDEX["damping"]] = [0, 0.01, 0.03, 0, 0]
    diag[3:, DIAG_INDEX["faults"]] = int(Fault.SINGULAR)
    pose_error = np.zeros((T, 6))
    pose_error[:, 2] = [0.0, -0.01, -0.03, -0.02, 0.01]
    t_frames = 0.02 * np.arange(T)
    t_state = 0.01 * np.arange(S)
    return {"uv": uv, "uv_t": t_frames, "visible": np.ones((T, N)),
            "state": state, "state_t": t_state, "torque_requested": tau_req,
            "torque_requested_t": t_state, "torque": tau, "diagnostics": diag,
            "diagnostics_t": t_frames, "pose_error": pose_error}


def test_the_metrics_of_a_converged_run(case_task, kin):
    logs = logs_of(case_task)
    m = summarize(case_task, logs, "ibvs", None, "", 0.08, 0.04, kin)
    assert m["status"] == "converged" and m["converged"] is True
    assert m["message"] == "held below 1.0 px to the end"
    assert m["final_feature_error_px"] == pytest.approx(0.3)
    assert m["initial_feature_error_px"] == pytest.approx(5.0)
    assert m["time_to_converge_s"] == pytest.approx(0.04)  # below 1 px from frame 2 on
    assert m["iterations"] == 2
    assert m["first_below_threshold_s"] == pytest.approx(0.04)
    assert m["converge_px"] == 1.0 and m["frames"] == 5
    assert m["tracking_lag_px"] is None  # a static target
    assert m["peak_torque_Nm"] == pytest.approx(EFFORT_NM[1] / 2)
    assert m["torque_saturation_fraction"] == pytest.approx(1 / 10)
    assert m["peak_joint_speed_rad_s"] == pytest.approx(5.5)
    assert m["velocity_limit_exceeded"] is True and m["joint_limit_violated"] is True
    assert m["max_camera_retreat_m"] == pytest.approx(0.03)
    assert m["max_jacobian_condition"] == pytest.approx(40.0)
    assert m["max_damping"] == pytest.approx(0.03)
    assert m["faults"]["singular"] == {"first_time_s": pytest.approx(0.06), "frames": 2}
    assert m["faults"]["torque_saturated"]["first_time_s"] == pytest.approx(0.06)
    assert m["faults"]["torque_saturated"]["frames"] == 1
    assert m["faults"]["joint_limit_exceeded"] == {
        "first_time_s": pytest.approx(0.07), "frames": 1, "fraction": pytest.approx(0.1)}
    assert m["faults"]["velocity_limit_exceeded"]["first_time_s"] == pytest.approx(0.03)
    assert m["end_time_s"] == 0.08 and m["wall_time_s"] == 0.04
    assert m["real_time_factor"] == pytest.approx(2.0)
    assert m["controller"] == "ibvs" and m["seed"] == case_task.seed
    assert m["sensing_depth"] == "true" and m["depth_relative_error"] is None
    assert m["depth_estimate_failed_frames"] is None
    # the camera's path: its positions at the camera rate (every 2nd state sample)
    p = np.array([kin.X_WC(q)[:3, 3] for q in logs["state"][::2, :6]])
    assert m["camera_path_length_m"] == pytest.approx(
        np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)), rel=1e-9)


def test_the_status_of_a_run_that_did_not_converge(case_task, kin):
    logs = logs_of(case_task, [5.0, 2.0, 0.5, 0.8, 1.5])
    m = summarize(case_task, logs, "rives", None, "", 0.08, 0.0, kin)
    assert m["status"] == "not_converged" and m["converged"] is False
    assert m["message"] == f"did not reach 1.0 px in {case_task.duration_s} s"
    assert m["time_to_converge_s"] is None and m["iterations"] is None
    assert m["first_below_threshold_s"] == pytest.approx(0.04)
    assert m["real_time_factor"] is None  # no wall time
    # a status the watch gave is kept, and is never converged even below the threshold
    m = summarize(case_task, logs_of(case_task), "ibvs", "diverged", "grew", 0.08, 1.0, kin)
    assert (m["status"], m["message"], m["converged"]) == ("diverged", "grew", False)
    m = summarize(case_task, logs_of(case_task), "ibvs", "converged", "early", 0.08, 1.0, kin)
    assert (m["status"], m["message"], m["converged"]) == ("converged", "early", True)


def test_a_moving_target_is_tracked_with_its_lag_over_the_last_half(case_task, kin):
    moving = dataclasses.replace(case_task, target=TargetParams(
        motion="linear", velocity_mps=[0.01, 0.0, 0.0]))
    logs = logs_of(moving, [5.0, 2.0, 0.5, 1.6, 1.2])
    m = summarize(moving, logs, "ibvs", None, "", 0.08, 1.0, kin)
    # the last half of 0 .. 0.08 s: frames at 0.04, 0.06, 0.08 s
    assert m["tracking_lag_px"] == pytest.approx(1.6)
    assert m["status"] == "tracking"
    assert m["message"] == ("following the moving target, lag <= 1.60 px over the last 50 % "
                            "of the run")
    m = summarize(moving, logs_of(moving), "ibvs", None, "", 0.08, 1.0, kin)
    assert m["status"] == "converged" and m["tracking_lag_px"] == pytest.approx(0.8)


def test_the_depth_error_of_a_run_with_another_depth_source(case_task, kin):
    est = dataclasses.replace(case_task, sensing=dataclasses.replace(case_task.sensing,
                                                                      depth="estimated"))
    logs = logs_of(est)
    T, N = logs["uv"].shape[0], est.num_points
    logs["depth_true"] = np.full((T, N), 0.5)
    logs["depth"] = np.full((T, N), 0.5)
    logs["depth"][0, 0] = 0.55  # 10 % off, once
    logs["depth_status"] = np.ones((T, 3))
    logs["depth_status"][[1, 3], 0] = 0.0  # two frames without a pose
    m = summarize(est, logs, "ibvs", None, "", 0.08, 1.0, kin)
    assert m["depth_relative_error"]["max"] == pytest.approx(0.1)
    assert m["depth_relative_error"]["median"] == pytest.approx(0.0)
    assert m["depth_estimate_failed_frames"] == 2
    assert m["sensing_depth"] == "estimated"


def test_an_empty_log_gives_infinite_errors_not_a_crash(case_task, kin):
    logs = logs_of(case_task)
    logs["uv"], logs["uv_t"] = logs["uv"][:0], logs["uv_t"][:0]
    logs["visible"] = logs["visible"][:0]
    m = summarize(case_task, logs, "ibvs", None, "", 0.0, 1.0, kin)
    assert m["final_feature_error_px"] == np.inf and m["status"] == "not_converged"
    assert m["frames"] == 1
