"""Every shipped scenario loads, overrides apply, and run.py lists them."""

from __future__ import annotations

import pytest

import run
from simulation.scenario import ScenarioError, load_scenario, scenario_names


@pytest.mark.parametrize("name", scenario_names())
def test_shipped_scenarios_load_and_resolve(name, kin):
    from simulation.build import resolve_task

    s = load_scenario(name)
    assert s.description, f"{name} needs a description for --list"
    task = resolve_task(s, kin)
    assert task.uv_desired.shape == (8, 2)


def test_set_overrides_apply_and_fail_clearly():
    s = load_scenario("case_study", ["controller.ibvs.gain=2.5", "duration_s=1", "seed=7"])
    assert s.controller.ibvs.gain == 2.5 and s.duration_s == 1.0 and s.seed == 7
    with pytest.raises(ScenarioError, match="unknown key 'controller.ibvs.gian'"):
        load_scenario("case_study", ["controller.ibvs.gian=2"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        load_scenario("case_study", ["duration_s"])
    with pytest.raises(ScenarioError, match="controller.name"):
        load_scenario("case_study", ["controller.name=pid"])


def test_run_list_and_error_exit_code(capsys):
    assert run.main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in scenario_names():
        assert name in out
    assert run.main(["case_study", "--no-meshcat", "--set", "camera.fx=0"]) == 2
    assert "camera.fx" in capsys.readouterr().err


@pytest.mark.parametrize("override, key", [
    ("seed=-1", "seed"),
    ("divergence_frames=0", "divergence_frames"),
    ("target.radius_m=-0.1", "target.radius_m"),
    ("torque_control.ki=-1", "torque_control.ki"),
    ("task.initial_joint_offset=[0, 0, 0, 0, 0, 6.0]", "task.initial_joint_offset"),
])
def test_more_out_of_range_values_are_named(override, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario("case_study", [override])
