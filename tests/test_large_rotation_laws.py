"""The point of the new laws (issue 23): on `large_rotation` (100 deg about the optical axis)
IBVS's camera retreats about 0.30 m along its axis; PBVS, 2 1/2-D and partitioned IBVS keep
it within 0.05 m, and each converges. Kinematic fast path (the same law objects, projection
and kinematics as the Drake loop); the retreat is the largest -z of the ground-truth p_CdC."""

from __future__ import annotations

import numpy as np
import pytest

from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario


def _run(name, kin):
    s = load_scenario("large_rotation", [f"controller.name={name}"])
    task = resolve_task(s, kin)
    r = rollout(task, make_law(s, task, kin), kin, stop_when_converged=True)
    return r, max(0.0, -float(np.min(r.pose_error[:, 2])))


def test_ibvs_retreats(kin):
    r, retreat = _run("ibvs", kin)
    assert r.status == "converged"
    assert retreat > 0.2


@pytest.mark.parametrize("name", ["pbvs", "ibvs2half", "partitioned"])
def test_the_laws_designed_against_the_retreat_stay_within_5_cm(name, kin):
    r, retreat = _run(name, kin)
    assert r.status == "converged", r.message
    assert retreat < 0.05
