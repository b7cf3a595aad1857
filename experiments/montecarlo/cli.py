"""`python run.py montecarlo`: the command line, the configurations, and the run itself."""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

import experiments.montecarlo.judge as judge
from common.signals import stop_exit_code, stop_status
from experiments import parallel
from experiments.cli import (
    add_batch,
    add_meshcat,
    add_output,
    add_overrides,
    float_in,
    int_in,
    seed_arg,
)
from experiments.montecarlo.stream import (
    STREAM_NAME,
    ResumeError,
    TrialStream,
    check_fingerprint,
    drop_duplicates,
    read_stream,
    write_fingerprint,
    write_outputs,
)
from experiments.montecarlo.summary import WORKER_DIED_STATUS, build_summary
from experiments.montecarlo.trials import (
    INTRINSICS_KEY,
    SPEED_KEY,
    Config,
    Job,
    trial_key,
)
from experiments.sampling import MONTECARLO_RANGES, TaskRanges
from simulation.scenario import CONTROLLERS, DEFAULT_SCENARIO, MAX_DURATION_S, ScenarioError

MAX_TRIALS = 100_000  # --trials (per configuration)
MAX_TOTAL_TRIALS = 200_000  # configurations x controllers x trials: rows held by the summary

USAGE = f"""\
    python run.py montecarlo [--controller {'|'.join(CONTROLLERS)}|all]
        [--trials N] [--seed S] [--scenario NAME] [--set KEY=VALUE ...]
        [--sweep KEY=v1,v2,...] [--duration S] [--stop-after S|none] [--kinematic]
        [--workers K] [--backend local|ray] [--address ADDR] [--out DIR] [--resume]
        [--quiet] [--no-progress] [--no-meshcat]"""


NO_STOP = "none"  # --stop-after none: no early stop, every trial runs to --duration


def stop_after_arg(text: str) -> float | None:
    """argparse type of --stop-after: seconds in [0, MAX_DURATION_S], or 'none' (None)."""
    if text.strip().lower() == NO_STOP:
        return None
    try:
        return float_in(0.0, MAX_DURATION_S)(text)
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"{e} (or '{NO_STOP}': no early stop)") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="run.py montecarlo", usage=USAGE.strip(),
        description="Monte Carlo evaluation: N seeded random servo tasks per controller, with "
                    "fault sweeps. Trials stream to OUT/trials.jsonl as they finish; --resume "
                    "redoes only the missing ones.")
    p.add_argument("--controller", default="ibvs", choices=(*CONTROLLERS, "all"),
                   help="the law to run, or all of them (default: %(default)s)")
    p.add_argument("--trials", type=int_in(1, MAX_TRIALS), default=50,
                   help=f"random tasks per configuration (default: %(default)s; at most "
                        f"{MAX_TRIALS}; a run holds at most {MAX_TOTAL_TRIALS} trials in all)")
    p.add_argument("--seed", type=seed_arg, default=0,
                   help="seed of the trials' draws, in [0, 2^32) (default: %(default)s)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help="scenario name or YAML path (default: %(default)s)")
    add_overrides(p)  # also faults.intrinsics_error=F and target.speed_mps=S (see the package)
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=v1,v2,...",
                   help="vary KEY over the values, the others at the baseline (repeatable)")
    p.add_argument("--duration", type=float_in(0.0, MAX_DURATION_S, lo_open=True),
                   help="simulated seconds per trial at most (default: the scenario's)")
    p.add_argument("--stop-after", type=stop_after_arg, default=0.2,
                   help="stop a trial once the measured error stayed below converge_px this "
                        "long (s; default: %(default)s), or 'none': run every trial to "
                        "--duration, a common horizon at which every final error is taken")
    p.add_argument("--kinematic", action="store_true",
                   help="dynamics-free fast path (simulation.kinematic_loop): the Drake "
                        "loop's sensing path (pixel noise, latency, dropout, intrinsics and "
                        "depth errors, sensing.depth true|desired|estimated); refuses torque "
                        "limits and the rendered camera")
    add_batch(p)
    add_output(p, "out/montecarlo")
    add_meshcat(p, starts_meshcat=False)
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out: redo only its missing trials "
                        "(refused if the folder was made with other options)")
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = parser()
    args = p.parse_args(argv)
    if args.address is not None and args.backend != "ray":
        p.error(f"--address {args.address!r} joins a Ray cluster: it needs --backend ray")
    return args


def split_special(items: list[str], source: str) -> tuple[list[str], dict]:
    """Separate the Monte Carlo keys (scalar intrinsics level, target speed) from --set items."""
    from pydrake.common.yaml import yaml_load

    generic, special = [], {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"{source} {item!r}: expected key=value")
        key, raw = (x.strip() for x in item.split("=", 1))
        if key in (INTRINSICS_KEY, SPEED_KEY):
            try:
                v = yaml_load(data=f"v: {raw}")["v"]
            except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
                raise ScenarioError(f"{source} {item!r}: value does not parse: {e}") from e
            if key == INTRINSICS_KEY and isinstance(v, list):
                generic.append(item)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise ScenarioError(f"{source} {item!r}: '{key}' must be a number, got {raw!r}")
            if key == INTRINSICS_KEY and not 0 <= v < 0.5:
                raise ScenarioError(f"{source} {item!r}: '{key}' must be in [0, 0.5)")
            if key == SPEED_KEY and not 0 <= v <= 2.0:
                raise ScenarioError(f"{source} {item!r}: '{key}' must be in [0, 2] m/s")
            special[key] = float(v)
        else:
            generic.append(item)
    return generic, special


def parse_sweep(item: str) -> tuple[str, list]:
    """'KEY=v1,v2,...' -> (KEY, [v1, v2, ...]); values are YAML ([..] lists allowed)."""
    from pydrake.common.yaml import yaml_load

    if "=" not in item:
        raise ScenarioError(f"--sweep {item!r}: expected KEY=v1,v2,...")
    key, raw = (x.strip() for x in item.split("=", 1))
    try:
        values = yaml_load(data=f"v: [{raw}]")["v"]
    except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
        raise ScenarioError(f"--sweep {item!r}: values do not parse: {e}") from e
    if not key or not values:
        raise ScenarioError(f"--sweep {item!r}: expected KEY=v1,v2,...")
    return key, values


def _yaml_value(v) -> str:
    """A parsed YAML value as YAML text, as a user types it: true / false / null, numbers,
    [a, b], words bare (double-quoted only if bare text would read back as another value).
    The configuration's label and its --set override."""
    if isinstance(v, list):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, str):
        from pydrake.common.yaml import yaml_load

        try:
            if yaml_load(data=f"v: {v}")["v"] == v:
                return v
        except Exception:  # noqa: BLE001, S110 - not valid bare: quoted below
            pass
        return json.dumps(v)
    return repr(v)


def _scenario_word(s, key: str) -> str | None:
    """The scenario's value at a dotted key if it is a word (a str field), else None."""
    v = s
    for part in key.split("."):
        if not hasattr(v, part):
            return None
        v = getattr(v, part)
    return v if isinstance(v, str) else None


def make_config(scenario_name: str, base_items: list[str], duration_s: float | None, label: str,
                sweep: tuple[str, object] | None = None) -> Config:
    """Load and validate one configuration's scenario (errors name the --set / --sweep)."""
    from simulation.scenario import load_scenario

    generic, special = split_special(base_items, "--set")
    key = value = None
    swept = []
    if sweep is not None:
        key, value = sweep
        swept = [f"{key}={_yaml_value(value)}"]
        g, sp = split_special(swept, "--sweep")
        generic += g
        special.update(sp)
    duration = [] if duration_s is None else [f"duration_s={duration_s}"]
    s = load_scenario(scenario_name, [*duration, *generic])
    if key is not None:  # a word key holds what the scenario made of it (true, not True)
        word = _scenario_word(s, key)
        value = value if word is None else word
    return Config(label=label, scenario=s, intrinsics_level=special.get(INTRINSICS_KEY),
                  speed_mps=special.get(SPEED_KEY), sweep_key=key or "", sweep_value=value,
                  overrides=list(base_items) + swept)


def make_configs(args: argparse.Namespace) -> list[Config]:
    if not args.sweep:
        return [make_config(args.scenario, args.overrides, args.duration, "baseline")]
    configs = []
    for item in args.sweep:
        key, values = parse_sweep(item)
        for v in values:
            configs.append(make_config(args.scenario, args.overrides, args.duration,
                                       f"{key}={_yaml_value(v)}", (key, v)))
    return configs


def check_controllers(names: list[str], config: Config) -> dict[str, str]:
    """{name: error message} for the controllers that cannot be built on the baseline task."""
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task
    from simulation.preflight import check_task_runs
    from simulation.scenario import validate

    kin = PumaKinematics()
    check_task_runs(resolve_task(config.scenario, kin), kin, f"--scenario {config.label}")
    errors = {}
    for name in names:
        s = copy.deepcopy(config.scenario)
        s.controller.name = name
        try:
            # The scenario's own checks with this controller (e.g. sensing.depth with pbvs,
            # which never reads the depths), as every trial will run them.
            validate(s, f"--controller {name}")
            make_law(s, resolve_task(s, kin), kin)
        except Exception as e:  # noqa: BLE001 - reported by name, the others still run
            errors[name] = f"{type(e).__name__}: {e}"
    return errors


def check_kinematic(configs: list[Config]) -> None:
    """Refuse, by key and reason, what the kinematic path cannot model (ScenarioError): the
    check of simulation.kinematic_loop, on every configuration before any trial runs."""
    from simulation.kinematic_loop import unmodelled

    for cfg in configs:
        bad = unmodelled(cfg.scenario.faults, cfg.scenario.camera.model)
        if bad:
            raise ScenarioError(f"--kinematic: the kinematic path cannot model "
                                f"{', '.join(bad)} ({cfg.label}); drop --kinematic to use "
                                "the Drake loop")


def fingerprint(args: argparse.Namespace, configs: list[Config], controllers: list[str],
                family: TaskRanges) -> dict:
    """What decides the trials' results (not the backend, the workers or the output folder)."""
    return {
        "scenario": args.scenario, "trials_per_config": args.trials, "seed": args.seed,
        "loop": "kinematic" if args.kinematic else "drake", "controllers": controllers,
        "stop_after_converged_s": args.stop_after, "duration_s": args.duration,
        "overrides": args.overrides, "sweeps": args.sweep, "family": asdict(family),
        "configs": [{"label": c.label, "scenario": asdict(c.scenario),
                     "intrinsics_level": c.intrinsics_level, "speed_mps": c.speed_mps}
                    for c in configs],
    }


def failed_row(out: parallel.Outcome) -> dict:
    """The row of a trial the executor reports as failed (its worker died, or run_trial
    itself raised): recorded, with the error and its traceback, like any other trial."""
    job: Job = out.job
    died = out.error == parallel.WORKER_DIED
    return {"config": job.config.label, "sweep_key": job.config.sweep_key,
            "sweep_value": job.config.sweep_value, "controller": job.controller,
            "trial": job.trial, "status": WORKER_DIED_STATUS if died else "exception",
            "message": out.traceback.splitlines()[0] if died and out.traceback else out.error,
            "traceback": out.traceback, "converged": False, "wall_time_s": out.wall_time_s}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)  # None: argparse reads sys.argv[1:]
    if args.workers is None and args.backend == "local":
        args.workers = max(1, os.cpu_count() or 1)
    out_dir = Path(args.out)
    try:
        configs = make_configs(args)
        if args.kinematic:
            check_kinematic(configs)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    requested = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    total = len(configs) * len(requested) * args.trials
    if total > MAX_TOTAL_TRIALS:
        print(f"error: --trials {args.trials} x {len(requested)} controller(s) x "
              f"{len(configs)} configuration(s) = {total} trials, more than the "
              f"{MAX_TOTAL_TRIALS} a run may hold (the summary keeps a row per trial in "
              "memory); split the run", file=sys.stderr)
        return 2
    try:
        unbuildable = check_controllers(requested, configs[0])
    except ScenarioError as e:  # the baseline task cannot run (simulation.preflight)
        print(f"error: {e}", file=sys.stderr)
        return 2
    for name, err in unbuildable.items():
        print(f"error: controller {name!r} cannot be built: {err}", file=sys.stderr)
    controllers = [c for c in requested if c not in unbuildable]
    if not controllers:
        return 2
    family = copy.deepcopy(MONTECARLO_RANGES)
    jobs = [Job(ci, c, i, cfg, family, args.seed, args.stop_after, args.kinematic)
            for ci, cfg in enumerate(configs) for c in controllers for i in range(args.trials)]
    fp = fingerprint(args, configs, controllers, family)
    stream_path = out_dir / STREAM_NAME
    try:
        if args.resume:
            check_fingerprint(out_dir, fp)
            rows = read_stream(stream_path)
            rows, repeated = drop_duplicates(
                stream_path, rows, lambda r: trial_key(r["config"], r["controller"], r["trial"]))
            if repeated:
                print(f"note: {stream_path} held {len(repeated)} duplicate row(s) of finished "
                      f"trials ({', '.join(repeated[:3])}{', ...' if len(repeated) > 3 else ''})"
                      "; each trial is counted once (its first row)", file=sys.stderr)
        else:
            rows = []
            if stream_path.is_file() and stream_path.stat().st_size:
                print(f"note: {stream_path} of an earlier run is replaced "
                      "(--resume continues it instead)", file=sys.stderr)
            write_fingerprint(out_dir, fp)
    except ResumeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    wanted = {j.id: j for j in jobs}
    done = {trial_key(r["config"], r["controller"], r["trial"]) for r in rows}
    stray = done - set(wanted)
    if stray:
        print(f"error: {stream_path} holds trials this run does not have: {sorted(stray)[:3]}",
              file=sys.stderr)
        return 2
    todo = [j for j in jobs if j.id not in done]
    meta = {
        "scenario": args.scenario, "trials_per_config": args.trials, "seed": args.seed,
        "backend": args.backend, "workers": args.workers,
        "duration_s": configs[0].scenario.duration_s,
        "stop_after_converged_s": args.stop_after,
        "loop": "kinematic" if args.kinematic else "drake", "controllers": controllers,
        "family": asdict(family), "overrides": args.overrides, "sweeps": args.sweep,
        "status": "running", "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "resumed_trials": len(rows) if args.resume else 0,
    }
    wall0 = time.perf_counter()
    resumed = f", {len(rows)} done before (resumed)" if args.resume else ""
    print(f"montecarlo: {len(jobs)} trials ({len(configs)} configuration(s) x "
          f"{len(controllers)} controller(s) x {args.trials}){resumed}: "
          f"{'/'.join(controllers)} on {args.scenario}, seed {args.seed}, {meta['loop']} loop, "
          f"backend {args.backend}, {args.workers or 'all'} worker(s) -> {out_dir}/", flush=True)
    status = "finished"
    stream = TrialStream(stream_path, fresh=not args.resume)
    try:
        desc = f"montecarlo {'/'.join(controllers)} ({meta['loop']})"
        for out in parallel.run(judge.run_trial, todo, workers=args.workers,
                                backend=args.backend, address=args.address, desc=desc,
                                unit="trial", progress=not args.quiet):
            rows.append(stream.append(out.result if out.ok else failed_row(out)))
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: the finished trials are kept
        status = stop_status(e)
        print(f"{status}: {len(rows)} of {len(jobs)} trials done and kept in {stream_path} "
              "(--resume continues)", file=sys.stderr)
    except parallel.ParallelError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        stream.close()
    meta["status"] = status
    meta["wall_time_s"] = time.perf_counter() - wall0
    summary = build_summary(rows, configs, controllers, meta, unbuildable)
    write_outputs(out_dir, rows, summary, final=True)
    from experiments.report_montecarlo import format_table

    print(format_table(summary))
    print(f"wall time {meta['wall_time_s']:.1f} s; outputs in {out_dir}/")
    if status != "finished":
        return stop_exit_code(status)
    return 1 if unbuildable else 0
