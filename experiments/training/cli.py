"""`python run.py train`: generate the teacher's patterns and train the neural servo.

    python run.py train [--config scenarios/training/default.yaml] [--teacher rives|ibvs]
                        [--patterns N] [--workers K] [--out DIR] [--seed S] [--install [PATH]]

Writes DIR/{dataset.npz, ann_<form>.pt, learning_curve.png, train.json}. --install copies the
default form's checkpoint to PATH (default controllers/ann/default.pt), which is how the
shipped checkpoint is made.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
from pathlib import Path

from common.paths import PROJECT_ROOT
from experiments.cli import add_batch
from experiments.training.train import TRAINING_DIR

DEFAULT_CHECKPOINT = PROJECT_ROOT / "controllers" / "ann" / "default.pt"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py train", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(TRAINING_DIR / "default.yaml"),
                   help="training config YAML (default: scenarios/training/default.yaml)")
    p.add_argument("--teacher", choices=("rives", "ibvs"), default=None)
    p.add_argument("--patterns", type=int, default=None, help="teacher rollouts (tasks)")
    p.add_argument("--dagger-rounds", type=int, default=None)
    p.add_argument("--epochs", type=int, default=None)
    add_batch(p, default_help="the config's workers")  # and --backend, --address
    p.add_argument("--out", default=None, help="output directory (default: config's out_dir)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--install", nargs="?", const=str(DEFAULT_CHECKPOINT), default=None,
                   metavar="PATH", help="copy the default form's checkpoint to PATH "
                   "(default controllers/ann/default.pt)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    from experiments import parallel
    from experiments.training.train import check_config, load_train_config, train_pipeline

    parallel.use_backend(args.backend, args.address)

    try:
        cfg = load_train_config(args.config)
        over = {k: v for k, v in (("teacher", args.teacher), ("patterns", args.patterns),
                                  ("dagger_rounds", args.dagger_rounds), ("seed", args.seed),
                                  ("workers", args.workers)) if v is not None}
        cfg = dataclasses.replace(cfg, **over)
        if args.epochs is not None:
            cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim,
                                                                     epochs=args.epochs))
        check_config(cfg, f"{args.config} (with command-line overrides)")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or cfg.out_dir)
    if not out.is_absolute():
        out = Path.cwd() / out
    print(f"training: teacher {cfg.teacher}, {cfg.patterns} tasks x {cfg.steps} steps, "
          f"{cfg.dagger_rounds} DAgger rounds of {cfg.dagger_patterns}, forms {cfg.forms}, "
          f"{cfg.workers} workers -> {out}/")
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
    lines = [f"teacher             {s['teacher']} "
             f"({s['patterns_teacher']} patterns in {s['teacher_generation_time_s']:.1f} s)"]
    for form, f in s["forms"].items():
        last = f["rounds"][-1]
        if "nets" in f:  # factored: one line per gain network
            for name, h in f["nets"].items():
                lines.append(f"{form + ' ' + name:19s} val relative RMS error "
                             f"{h['val_rel_rmse']:.3g} (best epoch {h['best_epoch']}, "
                             f"{h['n_train']} train / {h['n_val']} val samples)")
            lines.append(f"{form:19s} generation {f['generation_time_s']:.1f} s + fits "
                         f"{f['train_time_s']:.1f} s = {f['pipeline_time_s']:.1f} s")
        else:
            lines.append(
                f"{form:19s} val loss {last['best_val']:.3g}, val dq RMSE "
                f"{last['val_dq_rmse_rad']:.2e} rad, {f['n_patterns']} patterns; generation "
                f"{f['generation_time_s']:.1f} s + training {f['train_time_s']:.1f} s = "
                f"{f['pipeline_time_s']:.1f} s")
        if "cpu_time_s" in f:
            lines.append(f"{'':19s} CPU time {f['cpu_time_s']:.1f} s (all processes), load "
                         f"average {f['load_average'][0]:.1f} on {os.cpu_count()} cores")
    lines.append(f"default form        {s['default_form']} -> {s['checkpoint']}")
    lines.append(f"total wall time     {s['total_time_s']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
