"""`python run.py train`: the teacher's rollouts and the gain networks of the neural servo.

    python run.py train [--config scenarios/training/default.yaml]
                        [--teacher rives|ibvs|pbvs|ibvs2half|partitioned]
                        [--patterns N] [--epochs E] [--workers K] [--out DIR] [--seed S]
                        [--install [PATH]]

Writes DIR/{ann.pt, learning_curve.png, train.json} and the state shards DIR/shards/ (a rerun
reuses them). --install copies the checkpoint to PATH (default controllers/ann/default.pt),
which is how the shipped checkpoints are made.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
from pathlib import Path

from common.paths import PROJECT_ROOT
from controllers.ann.teachers import TEACHERS
from experiments.cli import (
    MAX_STEPS,
    MAX_TASKS,
    add_batch,
    add_output,
    int_in,
    out_file_arg,
    record_stop_in,
    seed_arg,
    yaml_file_arg,
)
from experiments.training.train import TRAINING_DIR

DEFAULT_CHECKPOINT = PROJECT_ROOT / "controllers" / "ann" / "default.pt"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py train", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(TRAINING_DIR / "default.yaml"), type=yaml_file_arg,
                   help="training config YAML (default: scenarios/training/default.yaml)")
    p.add_argument("--teacher", choices=TEACHERS,
                   help="the law whose inverse maps the networks learn (not ann; default: "
                        "the config's teacher)")
    p.add_argument("--patterns", type=int_in(1, MAX_TASKS),
                   help=f"teacher rollouts (tasks; at most {MAX_TASKS}; default: the config's "
                        "patterns)")
    p.add_argument("--epochs", type=int_in(1, MAX_STEPS),
                   help="epochs of the image and trans networks (default: the config's "
                        "networks.epochs)")
    add_batch(p, default_help="the config's workers")  # and --backend, --address
    add_output(p, None, "the config's out_dir")  # --out, --quiet (alias --no-progress)
    p.add_argument("--seed", type=seed_arg,
                   help="training seed, in [0, 2^32) (default: the config's seed)")
    p.add_argument("--install", nargs="?", const=str(DEFAULT_CHECKPOINT), type=out_file_arg,
                   metavar="PATH", help="copy the checkpoint to PATH "
                   "(default controllers/ann/default.pt)")
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    from experiments import parallel
    from experiments.training.train import check_config, load_train_config, train_pipeline

    parallel.use_backend(args.backend, args.address)

    try:
        cfg = load_train_config(args.config)
        over = {k: v for k, v in (("teacher", args.teacher), ("patterns", args.patterns),
                                  ("seed", args.seed),
                                  ("workers", args.workers)) if v is not None}
        cfg = dataclasses.replace(cfg, **over)
        if args.epochs is not None:
            cfg = dataclasses.replace(cfg, networks=dataclasses.replace(cfg.networks,
                                                                        epochs=args.epochs))
        check_config(cfg, f"{args.config} (with command-line overrides)")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or cfg.out_dir)
    if not out.is_absolute():
        out = Path.cwd() / out
    record_stop_in(out / "train.json", "train", config=str(args.config), note="the finished "
                   "pattern shards in shards/ are kept; a rerun with the same config reuses them")
    print(f"training: teacher {cfg.teacher}, {cfg.patterns} tasks x {cfg.steps} steps, "
          f"seed {cfg.seed}, {cfg.workers} worker(s) -> {out}/", flush=True)
    s = train_pipeline(cfg, out, progress=not args.quiet)
    print(format_train_summary(s))
    if args.install:
        dest = Path(args.install)
        from common.io import atomic_write

        atomic_write(dest, lambda p: shutil.copyfile(s["checkpoint"], p))
        print(f"installed           {dest} ({dest.stat().st_size / 1024:.0f} kB)")
    ckpt = Path(args.install) if args.install else Path(s["checkpoint"])
    print(f"use it              python run.py ann --set controller.ann.checkpoint={ckpt}\n"
          f"                    python run.py compare --checkpoint {ckpt}")
    return 0


def format_train_summary(s: dict) -> str:
    lines = [f"teacher             {s['teacher']} ({s['tasks']} tasks, {s['n_states']} states "
             f"in {s['generation_time_s']:.1f} s)"]
    for name, h in s["nets"].items():
        lines.append(f"network {name:11s} val relative RMS error {h['val_rel_rmse']:.3g} "
                     f"(best epoch {h['best_epoch']}, {h['n_train']} train / {h['n_val']} val "
                     f"samples)")
    lines.append(f"times               states {s['generation_time_s']:.1f} s + fits "
                 f"{s['train_time_s']:.1f} s = {s['pipeline_time_s']:.1f} s; CPU time "
                 f"{s['cpu_time_s']:.1f} s (all processes), load average "
                 f"{s['load_average'][0]:.1f} on {os.cpu_count()} cores")
    lines.append(f"checkpoint          {s['checkpoint']}")
    lines.append(f"total wall time     {s['total_time_s']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
