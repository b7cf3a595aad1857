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


def test_the_lower_bound_rows_diagram_runs_no_frame_work_and_the_next_one_does(kin):
    """--lower-bound's no_op_updates: a diagram built inside never commands (the controller's
    update is a no-op, so the estimator is never read) and keeps its first frame; one built
    after it runs the loop again."""
    from benchmarks.closed_loop import full_simulator, no_op_updates

    s = load_scenario("rives", ["duration_s=0.1"])
    task = resolve_task(s, kin)
    sims = []
    with no_op_updates():
        sims.append(full_simulator(task, make_law(s, task, kin)))
    sims.append(full_simulator(task, make_law(s, task, kin)))
    moved = []
    for sim in sims:
        sim.AdvanceTo(0.1)
        q = sim.get_system().GetSubsystemByName("plant").GetPositions(
            sim.get_system().GetSubsystemByName("plant").GetMyContextFromRoot(
                sim.get_context()))
        moved.append(float(abs(q - task.q0).max()))
    assert moved[0] < 1e-6 < 1e-3 < moved[1]
