#!/usr/bin/env python3
"""Frames per second of the kinematic fast path (simulation.kinematic_loop.rollout).

The case study's 250 frames (5 s at 50 Hz) per rollout, for each controller. With
`--against DIR` (a checkout of older code, e.g. `git worktree add /tmp/base <commit>`), the
same measurement runs on that code too, interleaved with this code's in separate processes,
and the ratio new/old is printed. Times are the process's CPU time (time.process_time),
which on a shared machine tracks the unloaded wall time far better than the wall clock.
Target (issue 12): x3 against the code before the speed work (docs/speed.md).

    python benchmarks/kinematic.py [--controller ibvs|rives|ann|all] [--repeats 5]
                                   [--rollouts 4] [--against DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {"ibvs": "case_study", "rives": "rives", "ann": "ann"}


def measure(controller: str, rollouts: int) -> float:
    """Frames per second of `rollouts` back-to-back rollouts (laws built outside the timing)."""
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task
    from simulation.kinematic_loop import rollout
    from simulation.scenario import load_scenario

    kin = PumaKinematics()
    s = load_scenario(SCENARIOS[controller])
    task = resolve_task(s, kin)
    laws = [make_law(s, task, kin) for _ in range(rollouts + 1)]
    rollout(task, laws.pop(), kin, steps=10)  # warm-up
    frames = 0
    t0 = time.process_time()
    for law in laws:
        frames += len(rollout(task, law, kin).t)
    return frames / (time.process_time() - t0)


def _in_process(code_dir: Path, controller: str, rollouts: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(code_dir)}
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", controller,
         "--rollouts", str(rollouts)],
        cwd=code_dir, env=env, check=True, capture_output=True, text=True,
    ).stdout
    return float(json.loads(out.strip().splitlines()[-1])["fps"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="all", choices=[*SCENARIOS, "all"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rollouts", type=int, default=4)
    ap.add_argument("--against", type=Path, default=None,
                    help="a checkout of older code to measure in the same run")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps({"fps": measure(args.worker, args.rollouts)}))
        return 0
    names = list(SCENARIOS) if args.controller == "all" else [args.controller]
    print(f"kinematic fast path, case study (250 frames per rollout), {args.rollouts} rollouts "
          f"per sample, median of {args.repeats} samples, each in its own process")
    head = f"{'controller':10s}{'frames/s':>10s}"
    if args.against:
        head += f"{'against':>10s}{'ratio':>8s}"
    print(head)
    for name in names:
        new, old = [], []
        for _ in range(args.repeats):  # interleaved, so load drifts hit both alike
            new.append(_in_process(ROOT, name, args.rollouts))
            if args.against:
                old.append(_in_process(args.against.resolve(), name, args.rollouts))
        row = f"{name:10s}{np.median(new):10.0f}"
        if args.against:
            ratio = np.median(new) / np.median(old)
            row += f"{np.median(old):10.0f}{ratio:8.2f}  (target >= 3: " \
                   f"{'met' if ratio >= 3 else 'NOT met'})"
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
