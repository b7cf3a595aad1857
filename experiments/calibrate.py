"""Calibration in the loop (chapter Section 2.1, Eq. 17-23): the arm's camera views a rig.

    python run.py calibrate [--scenario S] [--poses K] [--noise PX] [--seed S] [--trials T]
        [--out DIR]

The procedure (a rig of marks seen from K random arm postures, a projection matrix per view
by the chapter's least squares or DLT, decomposed into intrinsics and pose) is
simulation.calibration. This module is the study: each view's estimate against the truth
(the scenario's camera and PumaKinematics.X_WC(q)), the noise sweep, and the command.

Outputs (atomic) in --out (default out/calibrate): calibration.json, calibration.txt and
calibration_errors.png (errors against pixel noise, both methods).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from experiments.cli import (
    add_meshcat,
    add_output,
    add_overrides,
    float_in,
    int_in,
    record_stop_in,
    seed_arg,
)
from models.kinematics import PumaKinematics
from simulation.calibration import (
    INTRINSICS,
    View,
    calibration_views,
    intrinsics_from_views,
)
from simulation.scenario import DEFAULT_SCENARIO, Scenario, ScenarioError, true_camera
from vision.camera import PinholeCamera

NOISE_LEVELS = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0)  # px, the --trials sweep


def error_table(views: list[View], camera: PinholeCamera) -> dict[str, dict]:
    """Per error: median and max |value| over the views."""
    errs = [v.errors(camera) for v in views]
    out = {}
    for k in errs[0]:
        x = np.abs([e[k] for e in errs])
        out[k] = {"median_abs": float(np.median(x)), "max_abs": float(np.max(x))}
    return out


def noise_sweep(s: Scenario, kin: PumaKinematics, poses: int, trials: int, seed: int,
                levels=NOISE_LEVELS, progress: bool = True) -> dict:
    """{method: {noise: {error: [values over trials x views]}}} for both methods."""
    from tqdm import tqdm

    camera = true_camera(s)
    out: dict = {}
    bar = tqdm(total=2 * len(levels) * trials, unit="calib", disable=not progress)
    for method in ("lsq", "dlt"):
        out[method] = {}
        for noise in levels:
            acc: dict[str, list] = {}
            for trial in range(trials):
                views = calibration_views(s, kin, poses, noise, method, seed=seed + 1000 * trial)
                for v in views:
                    for k, e in v.errors(camera).items():
                        acc.setdefault(k, []).append(e)
                cal = intrinsics_from_views(views, camera)
                for k in INTRINSICS:
                    acc.setdefault(f"{k}_rel_median_camera", []).append(
                        (getattr(cal, k) - getattr(camera, k)) / getattr(camera, k))
                bar.update()
            out[method][float(noise)] = acc
    bar.close()
    return out


def sweep_statistics(sweep: dict) -> dict:
    """Median and 90th percentile of |error| per method, noise level and error."""
    return {m: {n: {k: {"median_abs": float(np.median(np.abs(v))),
                        "p90_abs": float(np.percentile(np.abs(v), 90))}
                    for k, v in acc.items()}
                for n, acc in levels.items()}
            for m, levels in sweep.items()}


def format_report(label: str, noise: float, method: str, views: list[View],
                  camera: PinholeCamera, cal: PinholeCamera, stats: dict) -> str:
    lines = [f"calibration of {label}: {len(views)} views, noise {noise} px, method {method}",
             f"{'view':>4s} {'fx %':>8s} {'fy %':>8s} {'cx %':>8s} {'cy %':>8s} "
             f"{'rot deg':>8s} {'pos mm':>8s} {'reproj px':>9s}"]
    for i, v in enumerate(views):
        e = v.errors(camera)
        lines.append(f"{i:4d} " + " ".join(f"{100 * e[k + '_rel']:8.3f}" for k in INTRINSICS)
                     + f" {e['rotation_deg']:8.3f} {e['position_mm']:8.2f}"
                     f" {e['reprojection_px']:9.3f}")
    lines.append("calibrated camera (median of the views): "
                 + ", ".join(f"{k} {getattr(cal, k):.2f} (true {getattr(camera, k):.2f})"
                             for k in INTRINSICS))
    lines.append("")
    lines.append("median |error| over trials x views against pixel noise:")
    lines.append(f"{'method':6s} {'noise px':>8s} {'fx %':>7s} {'fy %':>7s} {'cx %':>7s} "
                 f"{'cy %':>7s} {'rot deg':>8s} {'pos mm':>7s}")
    for m, levels in stats.items():
        for n, st in levels.items():
            lines.append(f"{m:6s} {n:8.2f} "
                         + " ".join(f"{100 * st[k + '_rel']['median_abs']:7.3f}"
                                    for k in INTRINSICS)
                         + f" {st['rotation_deg']['median_abs']:8.4f}"
                         f" {st['position_mm']['median_abs']:7.3f}")
    return "\n".join(lines)


def figure_errors(stats: dict, poses: int, trials: int):
    """Errors against pixel noise: intrinsics (%), rotation (deg), position (mm); both methods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.8))
    styles = {"lsq": "-", "dlt": "--"}
    for m, levels in stats.items():
        x = np.array(sorted(levels))
        for i, k in enumerate(INTRINSICS):
            y = [100 * levels[n][k + "_rel"]["median_abs"] for n in x]
            axes[0].plot(x, y, styles[m], marker="o", ms=3, color=f"C{i}", label=f"{k} {m}")
        for ax, key, scale in ((axes[1], "rotation_deg", 1.0), (axes[2], "position_mm", 1.0)):
            med = [scale * levels[n][key]["median_abs"] for n in x]
            p90 = [scale * levels[n][key]["p90_abs"] for n in x]
            ax.plot(x, med, styles[m], marker="o", ms=3, color="C0" if m == "lsq" else "C3",
                    label=f"{m} median")
            ax.plot(x, p90, styles[m], lw=0.8, color="C0" if m == "lsq" else "C3",
                    alpha=0.6, label=f"{m} 90th pct")
    axes[0].set_ylabel("|relative error| (%)")
    axes[0].set_title("intrinsics (median |error|)")
    axes[1].set_ylabel("rotation error (deg)")
    axes[1].set_title("camera orientation R_CW")
    axes[2].set_ylabel("position error (mm)")
    axes[2].set_title("camera position p_WC")
    for ax in axes:
        ax.set_xlabel("pixel noise std (px)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.suptitle(f"projection-matrix calibration from the arm's camera ({poses} views x "
                 f"{trials} trials per point; solid lsq Eq. 20-23, dashed dlt)")
    fig.tight_layout()
    return fig


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help="scenario name or YAML path (default: %(default)s)")
    p.add_argument("--poses", type=int_in(1, 100),
                   help="views, 1..100 (default: the scenario's calibration.poses)")
    p.add_argument("--noise", type=float_in(0.0, 100.0),
                   help="pixel noise std in px (default: the scenario's calibration.noise_px)")
    p.add_argument("--method", choices=("lsq", "dlt"),
                   help="least squares (Eq. 20-23) or DLT (default: the scenario's "
                        "calibration.method)")
    p.add_argument("--seed", type=seed_arg,
                   help="seed of the views' noise, in [0, 2^32) (default: the scenario's seed)")
    p.add_argument("--trials", type=int_in(1, 10_000), default=10,
                   help="trials per noise level of the sweep (default: %(default)s; at most "
                        "10000)")
    add_overrides(p)
    add_output(p, "out/calibrate")
    add_meshcat(p, starts_meshcat=False)
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The flags; their `type=` validators refuse what is out of range (exit 2)."""
    return parser().parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    from common.io import atomic_savefig, atomic_write_json, atomic_write_text
    from simulation.scenario import load_scenario

    args = parse_args(argv)  # None: argparse reads sys.argv[1:]
    items = list(args.overrides)
    for key, val in (("calibration.poses", args.poses), ("calibration.noise_px", args.noise),
                     ("calibration.method", args.method), ("seed", args.seed)):
        if val is not None:
            items.append(f"{key}={val}")
    wall0 = time.perf_counter()
    record_stop_in(Path(args.out) / "calibration.json", "calibrate", scenario=args.scenario)
    print(f"calibrate: {args.scenario} -> {args.out}/", flush=True)
    try:
        s = load_scenario(args.scenario, items)
        kin = PumaKinematics()
        camera = true_camera(s)
        views = calibration_views(s, kin)
        cal = intrinsics_from_views(views, camera)
        levels = tuple(sorted(set(NOISE_LEVELS) | {s.calibration.noise_px}))
        sweep = noise_sweep(s, kin, s.calibration.poses, args.trials, s.seed, levels,
                            progress=not args.quiet)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stats = sweep_statistics(sweep)
    out = Path(args.out)
    report = format_report(args.scenario, s.calibration.noise_px, s.calibration.method, views,
                           camera, cal, stats)
    atomic_write_json(out / "calibration.json", {
        "scenario": args.scenario, "seed": s.seed, "poses": s.calibration.poses,
        "noise_px": s.calibration.noise_px, "method": s.calibration.method,
        "trials_per_level": args.trials,
        "true_camera": {k: getattr(camera, k) for k in INTRINSICS},
        "calibrated_camera": {k: getattr(cal, k) for k in INTRINSICS},
        "views": [{"q": v.q, **v.errors(camera)} for v in views],
        "errors": error_table(views, camera),
        "sweep": stats,
    })
    atomic_write_text(out / "calibration.txt", report + "\n")
    fig = figure_errors(stats, s.calibration.poses, args.trials)
    atomic_savefig(fig, out / "calibration_errors.png")
    print(report)
    print(f"wall time  {time.perf_counter() - wall0:.1f} s")
    print(f"outputs    {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
