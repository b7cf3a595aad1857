#!/usr/bin/env python3
"""PUMA 560 visual servoing in Drake: run scenarios, train the network, compare, evaluate.

    python run.py [SCENARIO] [--list] [--no-meshcat] [--serve] [--meshcat-host HOST]
                  [--out DIR] [--set key=value ...]
    python run.py train [...]        teacher states + the gain networks of the neural servo
    python run.py compare [...]      network vs teacher (the chapter's Figs. 10-14)
    python run.py versus [...]       the controllers from the same start
    python run.py montecarlo [...]   seeded random trials with fault sweeps
    python run.py calibrate [...]    projection-matrix calibration from the arm's camera

SCENARIO is a name from scenarios/ (see --list) or a path to a YAML file; the default is the
chapter's case study. Exit codes: 0 converged (or tracking a moving target), 1 ran but did
not converge or failed at run time (the status says how), 2 bad input (the message names it).
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

COMMANDS = {
    "train": ("experiments.training.cli", "teacher states + the gain networks of the neural servo"),
    "compare": ("experiments.compare", "network vs teacher (the chapter's Figs. 10-14)"),
    "versus": ("experiments.versus", "the controllers from the same start"),
    "montecarlo": ("experiments.montecarlo", "seeded random trials with fault sweeps"),
    "calibrate": ("experiments.calibrate", "projection-matrix calibration (Sec. 2.1)"),
}


def scenario_parser() -> argparse.ArgumentParser:
    from experiments.cli import add_meshcat, add_overrides, out_dir_arg

    p = argparse.ArgumentParser(
        prog="run.py",
        description="Simulate a visual-servo scenario (default: the chapter's case study). "
        f"Other commands: {', '.join(COMMANDS)} (run.py COMMAND --help).",
    )
    p.add_argument("scenario", nargs="?", default=None, help="scenario name or YAML path")
    p.add_argument("--list", action="store_true", help="list the scenarios and commands")
    add_meshcat(p, starts_meshcat=True)
    p.add_argument("--serve", action="store_true", help="keep the live Meshcat page open")
    p.add_argument("--out", default=None, type=out_dir_arg,
                   help="output root (default: the scenario's, out/)")
    add_overrides(p)
    return p


def list_scenarios() -> None:
    from simulation.scenario import load_scenario, scenario_names

    names = scenario_names()
    width = max(len(n) for n in [*names, *COMMANDS]) + 2
    print("scenarios (run.py NAME):")
    for name in names:
        s = load_scenario(name)
        print(f"  {name:{width}s}[{s.controller.name}] {s.description}")
    print("commands (run.py COMMAND --help):")
    for name, (_, what) in COMMANDS.items():
        print(f"  {name:{width}s}{what}")


def check_first_word(word: str) -> None:
    """A first word that is neither a command, a scenario nor a YAML path: say which it is not."""
    from simulation.scenario import ScenarioError, scenario_names

    if word.endswith((".yaml", ".yml")) or word in scenario_names():
        return
    known = [*COMMANDS, *scenario_names()]
    close = difflib.get_close_matches(word, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ScenarioError(f"unknown command or scenario {word!r}{hint}: commands are "
                        f"{', '.join(COMMANDS)}; scenarios are {', '.join(scenario_names())} "
                        "(run.py --list)")


def main(argv: list[str] | None = None) -> int:
    """Every command: exit 2 on bad input (no traceback), 130 / 143 on SIGINT / SIGTERM."""
    import threading

    from common.signals import handle_stop_signals, stop_exit_code, stop_status

    argv = list(sys.argv[1:] if argv is None else argv)
    if threading.current_thread() is threading.main_thread():
        handle_stop_signals()
    try:
        return _main(argv)
    except KeyboardInterrupt as e:  # a command that did not catch it: what it wrote stays
        from experiments.cli import write_stop_record

        command = argv[0] if argv and argv[0] in COMMANDS else "run"
        path = write_stop_record(stop_status(e))
        where = f" ({path} says how it ended)" if path else ""
        print(f"\n{stop_status(e)}: run.py {command} stopped; the files it finished are "
              f"kept{where}", file=sys.stderr)
        return stop_exit_code(e)


def _main(argv: list[str]) -> int:
    if argv and argv[0] in COMMANDS:
        import importlib

        from controllers.ann.checkpoint import CheckpointError
        from experiments.parallel import ParallelError
        from simulation.scenario import ScenarioError

        try:
            return importlib.import_module(COMMANDS[argv[0]][0]).main(argv[1:])
        except (ScenarioError, ParallelError, CheckpointError) as e:  # bad input, named
            print(f"error: {e}", file=sys.stderr)
            return 2
    try:
        if argv and not argv[0].startswith("-"):
            check_first_word(argv[0])
        parser = scenario_parser()
        args = parser.parse_args(argv)
        if args.serve and args.no_meshcat:
            parser.error("--serve keeps the Meshcat page open; it cannot go with --no-meshcat")
        from simulation.scenario import DEFAULT_SCENARIO

        if args.list:
            list_scenarios()
            return 0
        from experiments.runner import run_named

        return run_named(args.scenario or DEFAULT_SCENARIO, args.overrides, args.out,
                         use_meshcat=not args.no_meshcat, serve=args.serve,
                         meshcat_host=args.meshcat_host)
    except ValueError as e:  # ScenarioError, CheckpointError, VisionError: bad input
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
