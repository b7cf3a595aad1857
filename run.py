#!/usr/bin/env python3
"""PUMA 560 visual servoing in Drake: run scenarios, train the network, compare, evaluate.

    python run.py [SCENARIO] [--list] [--no-meshcat] [--serve] [--out DIR] [--set key=value ...]
    python run.py train [--teacher rives|ibvs] [--patterns N] [--workers K] [--out DIR]
    python run.py compare [...]      network vs teacher (the chapter's Figs. 10-14)
    python run.py montecarlo [...]   seeded random trials with fault sweeps
    python run.py calibrate [...]    projection-matrix calibration from the arm's camera

SCENARIO is a name from scenarios/ (see --list) or a path to a YAML file; the default is the
chapter's case study. Exit codes: 0 converged, 1 ran but did not converge or failed at run
time (the status says how), 2 bad input (the message names it).
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

COMMANDS = {
    "train": "experiments.training.cli",
    "compare": "experiments.compare",
    "montecarlo": "experiments.montecarlo",
    "calibrate": "experiments.calibrate",
    "versus": "experiments.versus",
}


def scenario_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="run.py",
        description="Simulate a visual-servo scenario (default: the chapter's case study). "
        f"Other commands: {', '.join(COMMANDS)} (run.py COMMAND --help).",
    )
    p.add_argument("scenario", nargs="?", default=None, help="scenario name or YAML path")
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument("--no-meshcat", action="store_true", help="do not start Meshcat")
    p.add_argument("--serve", action="store_true", help="keep the live Meshcat page open")
    p.add_argument("--out", default=None, help="output root (default: the scenario's, out/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.name=rives")
    return p


def list_scenarios() -> None:
    from simulation.scenario import load_scenario, scenario_names

    for name in scenario_names():
        s = load_scenario(name)
        print(f"{name:24s} [{s.controller.name:5s}] {s.description}")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        import importlib

        return importlib.import_module(COMMANDS[argv[0]]).main(argv[1:])
    parser = scenario_parser()
    args = parser.parse_args(argv)
    if args.serve and args.no_meshcat:
        parser.error("--serve keeps the Meshcat page open; it cannot go with --no-meshcat")
    from simulation.scenario import DEFAULT_SCENARIO

    try:
        if args.list:
            list_scenarios()
            return 0
        from experiments.runner import run_named

        return run_named(args.scenario or DEFAULT_SCENARIO, args.overrides, args.out,
                         use_meshcat=not args.no_meshcat, serve=args.serve)
    except ValueError as e:  # ScenarioError, CheckpointError, VisionError: bad input
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
