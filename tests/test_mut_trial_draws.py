"""A Monte Carlo trial's draws stay inside the family's ranges and its fault levels are the
configuration's (experiments.montecarlo.trials, experiments.sampling).

README / the package docstring: trial i's task is drawn around the scenario's within the
ranges' half-widths (the goal posture clipped inside the joint limits), its start sees every
mark; a scalar intrinsics level is +-level on each of fx, fy, cx, cy; a target speed is a
linear motion at that speed in the desired image plane; a scenario's own linear motion keeps
its speed, a circular one its radius and period within x [0.75, 1.25]. Written against
surviving mutants of experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from experiments.montecarlo.trials import (
    Config,
    _draw_motion,
    apply_fault_levels,
    draw_trial_scenario,
)
from experiments.sampling import MONTECARLO_RANGES, TaskRanges
from simulation.scenario import Scenario, load_scenario
from vision.marks import observe_marks

LIMITS = np.deg2rad([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100],
                     [-266, 266]])


@pytest.mark.parametrize("trial", [0, 1, 7])
def test_a_trials_task_lies_in_the_family_and_starts_in_view(trial, kin):
    from simulation.build import resolve_task

    base = load_scenario("case_study")
    r = MONTECARLO_RANGES
    s, drawn = draw_trial_scenario(base, r, 3, trial, kin)
    k, b = s.task, base.task
    assert np.all(np.abs(np.subtract(k.desired_q, b.desired_q)) <= np.add(r.posture_range_rad,
                                                                            1e-12))
    assert np.all(np.abs(np.subtract(k.target_xyz_in_camera, b.target_xyz_in_camera))
                  <= np.add(r.target_xyz_range_m, 1e-12))
    assert np.all(np.abs(np.subtract(k.target_rpy_deg_in_camera, b.target_rpy_deg_in_camera))
                  <= np.add(r.target_rpy_range_deg, 1e-12))
    assert np.all(np.abs(k.initial_joint_offset) <= np.add(r.displacement_rad, 1e-12))
    assert k.initial_q == []
    q0 = np.add(k.desired_q, k.initial_joint_offset)
    assert np.all((q0 >= LIMITS[:, 0]) & (q0 <= LIMITS[:, 1]))
    task = resolve_task(s, kin)
    _, _, vis = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT0, task.p_TM)
    assert vis.all()
    assert 0 <= s.seed < 2**31 - 1 and drawn["task_seed"] == s.seed
    assert drawn["draws"] >= 1
    assert drawn["offset_norm_rad"] == pytest.approx(np.linalg.norm(k.initial_joint_offset))
    assert drawn["target_depth_m"] == pytest.approx(k.target_xyz_in_camera[2])
    np.testing.assert_allclose(drawn["desired_q"], k.desired_q, atol=5e-6)
    np.testing.assert_allclose(drawn["initial_offset"], k.initial_joint_offset, atol=5e-6)
    assert base.task.initial_joint_offset == Scenario().task.initial_joint_offset  # untouched
    again, d2 = draw_trial_scenario(base, r, 3, trial, kin)
    assert again == s and d2 == drawn
    other, _ = draw_trial_scenario(base, r, 3, trial + 100, kin)
    assert other.task.desired_q != k.desired_q


def test_a_family_without_width_gives_the_base_task(kin):
    base = load_scenario("case_study")
    zero = TaskRanges([0.0] * 6, [0.0] * 3, [0.0] * 3, [0.0] * 6)
    s, drawn = draw_trial_scenario(base, zero, 0, 0, kin)
    np.testing.assert_allclose(s.task.desired_q, base.task.desired_q)
    np.testing.assert_allclose(s.task.initial_joint_offset, 0.0)
    assert drawn["draws"] == 1 and drawn["offset_norm_rad"] == 0.0


def test_the_fault_levels_are_the_configurations(kin):
    base = load_scenario("case_study")
    cfg = Config("c", base, intrinsics_level=0.05, speed_mps=0.02)
    for trial in range(4):
        s = copy.deepcopy(base)
        out = apply_fault_levels(s, cfg, 1, trial, kin)
        e = np.asarray(s.faults.intrinsics_error)
        np.testing.assert_allclose(np.abs(e), 0.05)
        v = np.asarray(s.target.velocity_mps)
        assert s.target.motion == "linear"
        assert np.linalg.norm(v) == pytest.approx(0.02)
        z_Cd = kin.X_WC(np.asarray(s.task.desired_q))[:3, 2]
        assert v @ z_Cd == pytest.approx(0.0, abs=1e-12)  # in the desired image plane
        assert out == {"intrinsics_error": e.tolist(), "target_velocity_mps": v.tolist()}
    signs = {tuple(np.sign(apply_fault_levels(copy.deepcopy(base), cfg, 1, t, kin)
                           ["intrinsics_error"])) for t in range(12)}
    assert len(signs) > 1  # random signs, per trial
    none = Config("n", base)
    s = copy.deepcopy(base)
    assert apply_fault_levels(s, none, 1, 0, kin) == {"intrinsics_error": [0.0] * 4,
                                                      "target_velocity_mps": [0.0] * 3}
    assert s == base
    s = copy.deepcopy(base)
    apply_fault_levels(s, Config("z", base, speed_mps=0.0), 1, 0, kin)
    assert s.target.motion == "static"


def test_the_scenarios_own_motion_keeps_its_size(kin):
    s = load_scenario("case_study", ["target.motion=linear", "target.velocity_mps=[0.03, 0, 0.04]"])
    _draw_motion(s, 0, 2, kin)
    v = np.asarray(s.target.velocity_mps)
    assert np.linalg.norm(v) == pytest.approx(0.05)
    assert v @ kin.X_WC(np.asarray(s.task.desired_q))[:3, 2] == pytest.approx(0.0, abs=1e-12)
    c = load_scenario("case_study", ["target.motion=circular", "target.radius_m=0.1",
                                     "target.period_s=8"])
    radii, periods = [], []
    for trial in range(20):
        s = copy.deepcopy(c)
        _draw_motion(s, 0, trial, kin)
        radii.append(s.target.radius_m)
        periods.append(s.target.period_s)
    assert 0.075 <= min(radii) and max(radii) <= 0.125 and np.ptp(radii) > 0.02
    assert 6.0 <= min(periods) and max(periods) <= 10.0 and np.ptp(periods) > 1.0
    static = load_scenario("case_study")
    s = copy.deepcopy(static)
    _draw_motion(s, 0, 0, kin)
    assert s == static


def test_task_ranges_must_be_non_negative_and_of_their_lengths():
    TaskRanges().check("r.yaml")
    for bad in (TaskRanges(posture_range_rad=[0.1] * 5), TaskRanges(target_xyz_range_m=[-0.1,
                                                                                          0, 0]),
                TaskRanges(target_rpy_range_deg=[0, 0, float("nan")]),
                TaskRanges(displacement_rad=[0.1] * 7)):
        with pytest.raises(ValueError, match=r"r.yaml: ranges\.\w+ must be \d non-negative"):
            bad.check("r.yaml")
