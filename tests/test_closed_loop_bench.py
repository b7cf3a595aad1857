"""benchmarks/closed_loop.py's rows run the scenarios they name: `ann_no_newton` is the
shipped network without its Newton step (the law the issues' 2.23 baseline measured), every
other row its scenario as shipped, each with the run's overrides."""

from benchmarks.closed_loop import SCENARIOS, scenario_of
from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario


def test_each_row_runs_its_scenario_and_the_no_newton_row_has_no_newton_step(kin):
    run = ["duration_s=1.0"]
    for name in ("ibvs", "rives", "ann"):
        assert scenario_of(name, run) == load_scenario(SCENARIOS[name], run)
    shipped, bare = scenario_of("ann", run), scenario_of("ann_no_newton", run)
    assert shipped.controller.ann.newton_steps == 1 and bare.controller.ann.newton_steps == 0
    assert bare.duration_s == 1.0
    law = make_law(bare, resolve_task(bare, kin), kin)
    assert law.newton_steps == 0
