"""A law declares whether it reads F; the Drake loop estimates F only for a law that does.

IBVS and the IBVS-taught network never read F: their loop has no EpipolarEstimator, and
their trajectories are those of the loop with it (the event times are kept). RIVES and the
RIVES-taught network read F: the estimator is there and its F reaches the law.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.base import needs_fundamental
from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario
from simulation.servo import build_servo_diagram
from simulation.simulate import simulate_task


def _system_names(servo) -> set[str]:
    return {s.get_name() for s in servo.diagram.GetSystems()}


@pytest.mark.parametrize(("scenario", "reads_f"), [
    ("case_study", False), ("rives", True), ("ann", True), ("ann_ibvs", False)])
def test_each_law_declares_whether_it_reads_f(kin, scenario, reads_f):
    s = load_scenario(scenario, [])
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    assert needs_fundamental(law) is reads_f
    servo = build_servo_diagram(task, law)
    assert ("epipolar_estimator" in _system_names(servo)) is reads_f
    assert (servo.estimator is not None) is reads_f


def test_an_undeclared_law_gets_f(kin, case_task):
    """A law that says nothing about F is given it (the safe default)."""
    s = load_scenario("case_study", [])
    law = make_law(s, case_task, kin)

    class Undeclared:
        name, period_s = law.name, law.period_s
        memory_size, initial_memory, command = (law.memory_size, law.initial_memory,
                                                law.command)

    assert needs_fundamental(Undeclared())
    assert "epipolar_estimator" in _system_names(build_servo_diagram(case_task, Undeclared()))


def test_ibvs_without_the_estimator_follows_the_same_trajectory(kin, case_task):
    """Same joint trajectory and commands as the loop that estimates F (to 1e-12 rad)."""
    task = dataclasses.replace(case_task, duration_s=1.5)
    s = load_scenario("case_study", [])
    lean = simulate_task(task, make_law(s, task, kin), kinematics=kin)
    full = simulate_task(task, make_law(s, task, kin), kinematics=kin, epipolar=True)
    assert "fundamental" not in lean.logs and "fundamental" in full.logs
    assert full.logs["epipolar_status"][1, 0] == 1.0  # F was estimated (valid while displaced)
    for key in ("state", "command", "uv"):
        assert lean.logs[key].shape == full.logs[key].shape
        np.testing.assert_allclose(lean.logs[key], full.logs[key], rtol=0, atol=1e-12)
    assert lean.status == full.status and lean.end_time_s == full.end_time_s


def test_rives_reads_the_estimated_f(kin):
    """The F the RIVES controller sees is the estimator's (nonzero, valid while displaced)."""
    s = load_scenario("rives", ["duration_s=0.2"])
    task = resolve_task(s, kin)
    r = simulate_task(task, make_law(s, task, kin), kinematics=kin)
    F = r.logs["fundamental"][2].reshape(3, 3)
    assert r.logs["epipolar_status"][2, 0] == 1.0
    assert np.linalg.norm(F) == pytest.approx(1.0, abs=1e-9)
    # The logged features satisfy the epipolar constraint uv_d^T F uv = 0 (sub-pixel).
    uv = r.logs["uv"][2].reshape(-1, 2)
    x, xd = np.c_[uv, np.ones(len(uv))], np.c_[task.uv_desired, np.ones(len(uv))]
    assert np.max(np.abs(np.einsum("ni,ij,nj->n", xd, F, x))) < 1e-3
