"""The scenario wins (issue 21, item 2): the network takes its gains and thresholds from the
scenario; the checkpoint's recorded teacher parameters are compared, each difference is
reported in the run summary, and what the network cannot serve is refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.ann.errors import CheckpointError
from controllers.ann.teacher_params import resolve_teacher_params
from experiments.report import format_summary
from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario

IBVS_TAUGHT = "controller.ann.checkpoint=controllers/ann/ibvs_taught.pt"


def _law(overrides, kin):
    s = load_scenario("case_study", ["controller.name=ann", *overrides])
    task = resolve_task(s, kin)
    return task, make_law(s, task, kin)


def test_the_ibvs_taught_network_runs_at_the_scenarios_gain(kin):
    """V = -gain M_img e, qdot = M_J(q) V: the first command is linear in the gain."""
    task, law4 = _law([IBVS_TAUGHT], kin)
    _, law2 = _law([IBVS_TAUGHT, "controller.ibvs.gain=2.5"], kin)
    assert law4.parameter_notes == []
    assert law2.parameter_notes == [
        "controller.ibvs.gain = 2.5 (the checkpoint's teacher ran with 4.0)"]
    q4 = rollout(task, law4, kin, steps=1).qdot[0]
    q2 = rollout(task, law2, kin, steps=1).qdot[0]
    assert np.abs(q4).max() > 0.05
    np.testing.assert_allclose(q2, q4 * 2.5 / 4.0, rtol=1e-12, atol=1e-15)


def test_the_rives_taught_network_takes_the_scenarios_rives_section(kin):
    _, law = _law(["controller.rives.gain=3", "controller.rives.final_px=5",
                   "controller.rives.switch_threshold=0.02"], kin)
    r = law.rives
    assert (law.gain, r.gain, r.final_px, r.switch_threshold) == (3.0, 3.0, 5.0, 0.02)
    assert len(law.parameter_notes) == 3
    assert "controller.rives.final_px = 5.0 (the checkpoint's teacher ran with 3.0)" in \
        law.parameter_notes


@pytest.mark.parametrize("overrides, key", [
    ([IBVS_TAUGHT, "controller.ibvs.depth_policy=mean"], "controller.ibvs.depth_policy"),
    ([IBVS_TAUGHT, "controller.ibvs.feedforward=0.5"], "controller.ibvs.feedforward"),
    ([IBVS_TAUGHT, "controller.ibvs.secondary_gain=0.5"], "controller.ibvs.secondary_gain"),
    (["controller.rives.variant=egt"], "controller.rives.variant"),
    (["camera.rate_hz=25"], "control period"),
])
def test_what_the_network_cannot_serve_is_refused_by_name(overrides, key, kin):
    with pytest.raises(CheckpointError, match=key.replace(".", r"\.")):
        _law(overrides, kin)


def test_resolution_rules():
    meta = {"teacher": "ibvs", "teacher_params": {"gain": 4.0, "depth_policy": "current"}}
    params, notes = resolve_teacher_params(meta, None)
    assert params == meta["teacher_params"] and notes == []
    params, notes = resolve_teacher_params(meta, {"gain": 4.0, "new_key": 1})
    assert params == {"gain": 4.0, "depth_policy": "current", "new_key": 1}
    assert notes == ["controller.ibvs.new_key = 1 (not recorded in the checkpoint)"]
    with pytest.raises(CheckpointError,
                       match=r"<in memory>: controller\.ibvs\.depth_policy = 'mean'"):
        resolve_teacher_params(meta, {"depth_policy": "mean"})


def test_the_run_summary_reports_the_differences_and_the_depth_source():
    m = {"time_to_converge_s": 1.0, "first_below_threshold_s": 1.0, "converge_px": 1.0,
         "status": "converged", "message": "", "controller": "ann", "seed": 0,
         "initial_feature_error_px": 99.5, "final_feature_error_px": 0.0, "iterations": 50,
         "peak_torque_Nm": 1.0, "torque_saturation_fraction": 0.0,
         "peak_joint_speed_rad_s": 1.0, "camera_path_length_m": 0.05,
         "joint_limit_violated": False, "faults": {}, "wall_time_s": 1.0, "end_time_s": 5.0,
         "real_time_factor": 5.0, "sensing_depth": "estimated",
         "depth_relative_error": {"median": 0.0123, "p95": 0.0456, "max": 0.1},
         "depth_estimate_failed_frames": 2,
         "controller_parameters": ["controller.rives.gain = 3.0 (the checkpoint's teacher "
                                   "ran with 4.0)"]}
    text = format_summary("case_study", m)
    assert ("depth               estimated, relative error median 1.23 %, p95 4.56 %, "
            "2 frames without a pose (fallback)") in text
    assert ("parameter           controller.rives.gain = 3.0 (the checkpoint's teacher ran "
            "with 4.0)") in text
    m["sensing_depth"] = "true"
    assert "depth               true (the simulator's exact depths: an oracle)" in \
        format_summary("case_study", m)
