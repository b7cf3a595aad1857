#!/usr/bin/env python3
"""Real-time factor of the full visual-servo loop against a floor measured in the same run.

Floor: the same plant, command filter, integrator, InverseDynamicsController and effort
limits, driven by a constant zero joint-rate command (no camera, estimator or controller).
Full: the case-study diagram (projector, epipolar estimator when the law reads F, which
computes F only for the frames whose command reads it, controller, the logger) with the
IBVS, RIVES or network controller at the camera rate; for a law that does not read F (IBVS),
the same loop estimating F every frame is measured beside it.
Targets: full / floor <= 1.5 (issue 12), <= 1.8 (issue 25) for each controller. Times are
CPU seconds of this process (time.process_time) by default, which on a shared machine track
the unloaded wall time far better than the wall clock (--clock wall for the wall clock);
floor and full runs are interleaved and medians are quoted. A cProfile pass then says where
the full loop's time goes. The default of 21 repeats: one sample is ~0.3 s of CPU, and on
this project's 2-core machines the median of 7 moved from run to run by up to 0.25 for the
same code (the network 1.67-1.92 in seven runs), the median of 21 by 0.02 (1.72-1.74).

`--against DIR` (a checkout of other code, e.g. `git worktree add /tmp/base main`) measures
the floor and the full loops of this code and of DIR's, each repeat in two processes of its
own, alternated (so load drifts hit both alike), and prints both codes' ratios and their
change instead (no profile).

`--lower-bound` adds, for each controller, the same diagram with the projector's and the
controller's per-frame updates no-ops (no_op_updates): what the diagram's systems, events and
logger cost without the frame's Python work.

    python benchmarks/closed_loop.py [--controller ibvs|rives|ann|all] [--repeats 21]
                                     [--duration 5] [--rate 50] [--clock cpu|wall]
                                     [--no-profile] [--lower-bound] [--against DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# Whose code runs: this tree, not whichever the editable install points at (an --against
# worker: the other checkout's, named by CLOSED_LOOP_CODE).
CODE = Path(os.environ.get("CLOSED_LOOP_CODE", ROOT))
if str(CODE) not in sys.path:
    sys.path.insert(0, str(CODE))

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import ConstantVectorSource  # noqa: E402

from controllers.base import needs_fundamental  # noqa: E402
from models.kinematics import PumaKinematics  # noqa: E402
from simulation.build import make_law, resolve_task  # noqa: E402
from simulation.scenario import load_scenario  # noqa: E402
from simulation.servo import add_arm, add_joint_rate_control, build_servo_diagram  # noqa: E402
from simulation.simulate import simulate_task  # noqa: E402


def floor_simulator(task):
    builder = DiagramBuilder()
    plant, _, model, _ = add_arm(builder, task)
    command = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    integrator, _, _ = add_joint_rate_control(
        builder, plant, model, task, command.get_output_port()
    )
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(ctx), model, task.q0)
    integrator.set_integral_value(integrator.GetMyMutableContextFromRoot(ctx), task.q0)
    return sim


def full_simulator(task, law, epipolar=None):
    servo = build_servo_diagram(task, law, epipolar=epipolar)
    sim = Simulator(servo.diagram)
    servo.set_initial_conditions(sim.get_mutable_context(), task.q0)
    return sim


@contextlib.contextmanager
def no_op_updates():
    """Diagrams built inside have the projector's and the controller's per-frame updates as
    no-ops (so the estimator, which computes F when the controller reads it, is idle too):
    the diagram's own cost without the frame's Python work. A measurement only."""
    from diagrams.feature_projector import CameraFeatureProjector
    from diagrams.servo_controller import VisualServoController

    saved = CameraFeatureProjector._sample, VisualServoController._update
    CameraFeatureProjector._sample = VisualServoController._update = (
        lambda self, context, discrete_state: None)
    try:
        yield
    finally:
        CameraFeatureProjector._sample, VisualServoController._update = saved


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
SCENARIOS = {"ibvs": "case_study", "rives": "rives", "ann": "ann", "ann_no_newton": "ann"}
# The network without issue 22's Newton step (controller.ann.newton_steps: 0), the law the
# issues' baselines (2.23 in issues 21 and 25) measured: the like-for-like row for the
# sensing path's cost; "ann" is the shipped law (one Newton step, one forward J_C a frame).
EXTRA_OVERRIDES = {"ann_no_newton": ["controller.ann.newton_steps=0"]}


def scenario_of(name: str, overrides: list[str]):
    """The scenario a benchmark row `name` (a SCENARIOS key) runs, with the run's overrides."""
    return load_scenario(SCENARIOS[name], overrides + EXTRA_OVERRIDES.get(name, []))


def timed(make, duration: float, clock=time.process_time) -> float:
    sim = make()
    sim.Initialize()
    t0 = clock()
    sim.AdvanceTo(duration)
    return clock() - t0


def worker(names: list[str], overrides: list[str], duration: float, clock) -> dict:
    """One sample of the floor and of each controller's full loop (s), this process's code."""
    kin = PumaKinematics()
    cases = {n: scenario_of(n, overrides) for n in names}
    tasks = {n: resolve_task(s, kin) for n, s in cases.items()}
    makes = {"floor": lambda: floor_simulator(tasks[names[0]])}
    for n, s in cases.items():
        makes[n] = lambda s=s, n=n: full_simulator(tasks[n], make_law(s, tasks[n], kin))
    for make in makes.values():  # a short warm-up: first-call costs are not the loop's
        timed(make, min(duration, 0.2), clock)
    return {n: timed(make, duration, clock) for n, make in makes.items()}


def _sample_of(code_dir: Path, args, names: list[str]) -> dict:
    """worker() run by `code_dir`'s copy of this script's code, in a process of its own."""
    env = {**os.environ, "CLOSED_LOOP_CODE": str(code_dir)}
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", ",".join(names),
         "--duration", str(args.duration), "--rate", str(args.rate), "--clock", args.clock],
        cwd=code_dir, env=env, check=False, capture_output=True, text=True)
    if proc.returncode != 0:  # e.g. an older checkout without the ann_no_newton row
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise SystemExit(f"error: the code in {code_dir} could not measure {names}: {last} "
                         "(pick the rows it has with --controller)")
    out = proc.stdout
    return json.loads(out.strip().splitlines()[-1])


def against(args, names: list[str]) -> None:
    """Both codes' full loop / floor, samples alternated between them (see the docstring)."""
    other = args.against.resolve()
    if not (other / "simulation" / "servo.py").is_file():
        raise SystemExit(f"error: --against {args.against}: not a checkout of this project")
    samples = {"this": [], "against": []}
    for _ in range(args.repeats):
        samples["this"].append(_sample_of(ROOT, args, names))
        samples["against"].append(_sample_of(other, args, names))
    ratios = {}
    for code, runs in samples.items():
        floor = float(np.median([r["floor"] for r in runs]))
        ratios[code] = {n: float(np.median([r[n] for r in runs])) / floor for n in names}
        ratios[code]["floor"] = floor
    print(f"closed loop, {args.duration:.1f} sim s, median of {args.repeats} samples per code, "
          f"alternated, each in its own process, {args.clock} time; against {other}")
    print(f"{'full loop / floor':22s}{'this':>8s}{'against':>9s}{'change':>9s}")
    print(f"{'floor (s)':22s}{ratios['this']['floor']:8.3f}{ratios['against']['floor']:9.3f}")
    for n in names:
        a, b = ratios["this"][n], ratios["against"][n]
        print(f"{n:22s}{a:8.2f}{b:9.2f}{100 * (a / b - 1):+8.1f}%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="all", choices=[*SCENARIOS, "all"])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--clock", default="cpu", choices=list(CLOCKS))
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--lower-bound", action="store_true",
                    help="also the diagrams with the per-frame updates no-ops")
    ap.add_argument("--against", type=Path, default=None,
                    help="a checkout of other code to measure in the same run")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not 1 <= args.repeats <= 100:
        raise SystemExit(f"error: --repeats must be in [1, 100], got {args.repeats}")
    clock = CLOCKS[args.clock]
    names = list(SCENARIOS) if args.controller == "all" else [args.controller]
    overrides = [f"camera.rate_hz={args.rate}", f"duration_s={args.duration}"]
    if args.worker:
        print(json.dumps(worker(args.worker.split(","), overrides, args.duration, clock)))
        return
    if args.against:
        against(args, names)
        return
    kin = PumaKinematics()
    cases = {}
    for name in names:
        s = scenario_of(name, overrides)
        cases[name] = (s, resolve_task(s, kin))
    task0 = cases[names[0]][1]

    floor, full = [], {name: [] for name in names}
    run = {name: [] for name in names}
    # Laws that do not read F run without the estimator; the same loop with it is measured
    # alongside (the cost of the per-frame work the law does not read).
    with_f = [name for name, (s, task) in cases.items()
              if not needs_fundamental(make_law(s, task, kin))]
    full_f = {name: [] for name in with_f}
    no_op = {name: [] for name in names} if args.lower_bound else {}
    for _ in range(args.repeats):  # interleaved, so drifts in machine load hit all alike
        floor.append(timed(lambda: floor_simulator(task0), args.duration, clock))
        for name, (s, task) in cases.items():
            full[name].append(timed(lambda s=s, task=task: full_simulator(
                task, make_law(s, task, kin)), args.duration, clock))
            if name in full_f:
                full_f[name].append(timed(lambda s=s, task=task: full_simulator(
                    task, make_law(s, task, kin), epipolar=True), args.duration, clock))
            if name in no_op:
                with no_op_updates():
                    no_op[name].append(timed(lambda s=s, task=task: full_simulator(
                        task, make_law(s, task, kin)), args.duration, clock))
            law = make_law(s, task, kin)
            t0 = clock()
            simulate_task(task, law, kinematics=kin)
            run[name].append(clock() - t0)
    f = float(np.median(floor))
    print(f"closed loop, {args.duration:.1f} sim s, camera {args.rate:.0f} Hz, plant 1 kHz, "
          f"median of {args.repeats}, {args.clock} time")
    print(f"{'':31s}{'time (s)':>10s}{'RTF':>8s}{'ratio':>8s}  target <= 1.5 (1.8)")
    print(f"{'floor (IDC, no vision)':31s}{f:10.3f}{args.duration / f:8.2f}{1.0:8.2f}")
    for name in names:
        g = float(np.median(full[name]))
        verdict = "met" if g / f <= 1.5 else ("<= 1.8 met" if g / f <= 1.8 else "NOT met")
        print(f"{f'full loop ({name})':31s}{g:10.3f}{args.duration / g:8.2f}{g / f:8.2f}  "
              f"{verdict}")
        if name in full_f:
            h = float(np.median(full_f[name]))
            print(f"{'  same, estimating F':31s}{h:10.3f}{args.duration / h:8.2f}"
                  f"{h / f:8.2f}  (F not read by {name}: {100 * (1 - g / h):.1f} % saved)")
        if name in no_op:
            h = float(np.median(no_op[name]))
            print(f"{'  same, updates no-op':31s}{h:10.3f}{args.duration / h:8.2f}"
                  f"{h / f:8.2f}  (the diagram's own cost: the lower bound)")
    print("a whole run as run.py does it (simulate_task: build, run with its watch, logs, "
          "summary):")
    for name in names:
        g = float(np.median(run[name]))
        print(f"{f'simulate_task ({name})':31s}{g:10.3f}{args.duration / g:8.2f}{g / f:8.2f}")
    if args.no_profile:
        return

    # Where the time goes.
    s, task = cases[names[0]]
    sim = full_simulator(task, make_law(s, task, kin))
    sim.Initialize()
    prof = cProfile.Profile()
    prof.enable()
    sim.AdvanceTo(args.duration)
    prof.disable()
    stats = pstats.Stats(prof)
    root = str(Path(__file__).resolve().parent.parent)
    total = max(v[3] for v in stats.stats.values())  # the outermost call (AdvanceTo)
    rows = [
        (cum, ncalls, f"{Path(file).relative_to(root)}:{func}")
        for (file, _, func), (_, ncalls, _, cum, _) in stats.stats.items()
        if file.startswith(root) and ".venv" not in file and "benchmarks" not in file
    ]
    print(f"\nwhere the full loop's time goes ({names[0]}; cProfile, cumulative; "
          f"AdvanceTo = {total:.3f} s):")
    print(f"{'function':64s}{'calls':>7s}{'s':>8s}{'share':>8s}")
    for cum, n, name in sorted(rows, reverse=True)[:12]:
        print(f"{name:64s}{n:7d}{cum:8.3f}{100 * cum / total:7.1f}%")

if __name__ == "__main__":
    main()
