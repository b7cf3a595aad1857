"""The laws: the real gap among the survivors of the fresh seed-7 mutation sample
(docs/mutation.md, "vision/, laws and diagrams/: fresh seed 6", its seed 7 of the laws):
every law's initial memory has the law's memory_size() entries, the size of the
controller's memory output (diagrams.servo_controller). Seed 7's other real gap, RIVES's
deferred record on a visible subset, is tested in tests/test_mut_seed6_laws.py."""

from __future__ import annotations

import pytest

from controllers.rives import MEMORY


@pytest.mark.parametrize("scenario, size", [
    ("case_study", 0), ("partitioned", 0), ("ibvs2half", 0), ("rives", len(MEMORY)),
    ("pbvs", 13), ("moving_target_feedforward", 4 * 8 + 1)])
def test_each_laws_initial_memory_has_its_memory_size(scenario, size, kin):
    """The controller's memory output holds the law's memory_size() floats, starting from
    initial_memory() (diagrams.servo_controller): the two agree for every law. IBVS, 2 1/2-D
    and the partitioned law keep none; RIVES its MEMORY; PBVS its pose estimate (13); IBVS
    with the target-motion feedforward the last error and its rate (2 x 2N) and a flag."""
    from diagrams.servo_controller import VisualServoController
    from simulation.build import make_law, resolve_task
    from simulation.scenario import load_scenario

    s = load_scenario(scenario)
    law = make_law(s, resolve_task(s, kin), kin)
    assert law.memory_size() == size and len(law.initial_memory()) == size
    ctl = VisualServoController(law, 8)
    assert ctl.memory_port.size() == size
