"""Every shipped scenario that says it is the chapter's case study has its camera, target and
task: only the controller differs. The deliberately different scenarios are listed with the
keys they change, and the training configs' base scenarios are the case study's task.

The known answer is the case study as the chapter states it, typed here (not read from
case_study.yaml): camera 800 px, 640 x 480, 50 Hz; the 14 x 10 x 8 cm static box 0.45 m in
front of the desired camera, turned (10, -15, 20) deg; the 6-joint start offset.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load
from scipy.spatial.transform import Rotation

from common.paths import PROJECT_ROOT
from simulation.build import resolve_task
from simulation.scenario import load_scenario, scenario_names
from vision.marks import observe_marks

CASE_STUDY = {
    "camera.fx": 800.0, "camera.fy": 800.0, "camera.cx": 320.0, "camera.cy": 240.0,
    "camera.width": 640, "camera.height": 480, "camera.rate_hz": 50.0,
    "camera.model": "projected",
    "target.size_m": [0.14, 0.10, 0.08], "target.motion": "static",
    "task.desired_q": [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708],
    "task.target_xyz_in_camera": [0.0, 0.0, 0.45],
    "task.target_rpy_deg_in_camera": [10.0, -15.0, 20.0],
    "task.initial_joint_offset": [-0.04, 0.05, -0.04, 0.10, 0.08, 0.30],
    "task.initial_q": [],
}

# The scenarios that are not the case study on purpose, and the only keys of camera, target
# and task in which they differ from it.
DELIBERATELY_DIFFERENT = {
    "large_rotation": {"task.initial_joint_offset"},
    "wrist_singularity": {"task.initial_joint_offset"},
    "moving_target": {"target.motion", "target.radius_m", "target.period_s"},
    "moving_target_feedforward": {"target.motion", "target.radius_m", "target.period_s"},
}
CASE_STUDY_SCENARIOS = [n for n in scenario_names() if n not in DELIBERATELY_DIFFERENT]
TRAINING_CONFIGS = sorted((PROJECT_ROOT / "scenarios" / "training").glob("*.yaml"))


def _flat(s) -> dict:
    """{'camera.fx': 800.0, ...} of a Scenario's camera, target and task sections."""
    return {f"{sec}.{k}": v for sec in ("camera", "target", "task")
            for k, v in dataclasses.asdict(getattr(s, sec)).items()}


def test_the_case_study_is_the_chapters():
    flat = _flat(load_scenario("case_study"))
    assert {k: flat[k] for k in CASE_STUDY} == CASE_STUDY


def test_the_lists_name_shipped_scenarios():
    """A renamed scenario must not drop out of the check unnoticed."""
    assert set(DELIBERATELY_DIFFERENT) <= set(scenario_names())
    assert {"case_study", "rives", "pbvs", "ibvs2half", "partitioned", "ann",
            "ann_partitioned"} <= set(CASE_STUDY_SCENARIOS)


@pytest.mark.parametrize("name", CASE_STUDY_SCENARIOS)
def test_case_study_scenarios_have_its_camera_target_and_task(name):
    s = load_scenario(name)
    case = load_scenario("case_study")
    flat, ref = _flat(s), _flat(case)
    assert {k: flat[k] for k in CASE_STUDY} == CASE_STUDY
    assert {k for k in ref if flat[k] != ref[k]} == set()
    assert (s.seed, s.duration_s, s.faults, s.sensing) == (0, 5.0, case.faults, case.sensing)


@pytest.mark.parametrize("name", sorted(DELIBERATELY_DIFFERENT))
def test_deliberately_different_scenarios_differ_only_where_listed(name):
    flat, ref = _flat(load_scenario(name)), _flat(load_scenario("case_study"))
    assert {k for k in ref if flat[k] != ref[k]} == DELIBERATELY_DIFFERENT[name]


@pytest.mark.parametrize("name", ["pbvs", "ibvs2half", "partitioned", "rives"])
def test_resolved_task_turns_the_target_as_the_chapter_and_starts_at_99_5_px(name, kin):
    """The target's rotation in the desired camera frame against scipy's roll-pitch-yaw
    (R = Rz(yaw) Ry(pitch) Rx(roll), extrinsic x-y-z), and the start error: the case study's
    99.5 px RMS (README; the square target of the scenario defaults gives 101.8 px)."""
    task = resolve_task(load_scenario(name), kin)
    R_CdT = np.linalg.inv(task.X_TCd)[:3, :3]
    R_ref = Rotation.from_euler("xyz", [10.0, -15.0, 20.0], degrees=True).as_matrix()
    np.testing.assert_allclose(R_CdT, R_ref, atol=1e-12)
    uv0, _, vis0 = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT0, task.p_TM)
    assert vis0.all()
    rms = np.sqrt(np.mean(np.sum((uv0 - task.uv_desired) ** 2, axis=1)))
    assert abs(rms - 99.5) < 0.05


@pytest.mark.parametrize("path", TRAINING_CONFIGS, ids=lambda p: p.stem)
def test_training_configs_base_task_is_the_case_study(path):
    """Each config says its base scenario is the case study's task (its comment); the
    scenario it names must be one."""
    base = yaml_load(filename=str(path))["scenario"]
    assert base in CASE_STUDY_SCENARIOS
    assert {k: v for k, v in _flat(load_scenario(base)).items() if k in CASE_STUDY} == CASE_STUDY
