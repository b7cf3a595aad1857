#!/usr/bin/env python3
"""The final-error figure of the new laws' Monte Carlo (docs/laws.md, README's Results).

    python tools/laws_montecarlo_figure.py [RUN ...] [--out PNG]

Overlays the empirical CDFs of the noise-free final RMS feature error (px) of several
`run.py montecarlo` runs, one curve per run and controller, labelled `LAW` or `LAW, faults`
(a run with --set overrides; the title names them), and beside them the CDFs of the true
settling time (from when the noise-free error stays below converge_px; a trial that never
settles leaves its curve below 1). The title says when the final errors were taken: at a
common horizon (runs with --stop-after none) or when each trial stopped; runs that took them
differently are refused, as one figure must compare like with like. A RUN is a Monte Carlo
output folder (its summary.json and trials.csv) or a stored summary docs/results/NAME.json
with its trials beside it in NAME.trials.csv. Default: the eight runs docs/laws.md's table
quotes (pbvs, ibvs2half, partitioned and the baseline ibvs; without and with the combined
faults) -> the figure in docs/figures. Each run's trials are checked against its summary
(the trial count and the p50 final error of every controller), so a trials file of another
run is refused. Bad input is exit 2 with a message naming the file; the figure is written
atomically.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")

RESULTS = ROOT / "docs" / "results"
LAWS = ("pbvs", "ibvs2half", "partitioned")
BASELINE = "ibvs"  # the project's baseline law, drawn beside them
DEFAULT_RUNS = tuple(RESULTS / f"montecarlo_{law}{cond}.json"
                     for law in (*LAWS, BASELINE) for cond in ("", "_faults"))
DEFAULT_OUT = ROOT / "docs" / "figures" / "laws_montecarlo_final_error.png"
MAX_RUNS = 20  # curves of one figure (matplotlib's colour cycle C0..C9, twice)
P50_RTOL = 1e-9  # the summary's p50 is one trial's error (inverted CDF): the same float
FAULTS_PREFIX = "faults."
META_KEYS = ("trials_per_config", "loop")  # what the title reads of each summary's meta


class RunError(ValueError):
    """A run that cannot be drawn (missing, unreadable, or its trials are not its summary's)."""


@dataclass
class Run:
    """One Monte Carlo run: its summary (summary.json) and each controller's final errors."""

    path: Path
    summary: dict
    errors: dict[str, list[float]]  # controller -> noise-free final RMS error per trial (px)
    # controller -> true settling time per trial (s; inf: never settled); None: a run whose
    # trials.csv has no true_time_to_converge_s column (made before it was recorded)
    settle: dict[str, list[float]] | None = None

    @property
    def overrides(self) -> list[str]:
        return list(self.summary["meta"].get("overrides") or [])

    @property
    def horizon(self) -> str:
        """When the run took its final errors: 'at the D s horizon' (--stop-after none),
        'once held below C px for S s' (--stop-after S), '' if its meta does not say."""
        meta = self.summary["meta"]
        if "stop_after_converged_s" not in meta:
            return ""
        stop = meta["stop_after_converged_s"]
        if stop is None:
            return f"at the {float(meta['duration_s']):g} s horizon"
        return f"once held below converge_px for {float(stop):g} s"


def run_files(run: Path) -> tuple[Path, Path]:
    """(summary, trials) of a RUN: a folder's summary.json and trials.csv, or NAME.json and
    NAME.trials.csv beside it."""
    if run.is_dir():
        return run / "summary.json", run / "trials.csv"
    return run, run.with_suffix(".trials.csv")


def _error_px(text: str) -> float:
    """A trials.csv final error: a float ('inf', 'nan' too); empty (a trial that failed
    before it measured one) is inf, as the summary counts it."""
    return math.inf if text.strip() == "" else float(text)


_settle_s = _error_px  # a settling time: empty (never settled, or failed) is inf likewise
SETTLE_KEY = "true_time_to_converge_s"


def load_run(run: Path) -> Run:
    """The run at `run` (see run_files), checked against its summary (RunError naming the
    file otherwise)."""
    from experiments.montecarlo.stream import read_summary

    summary_path, trials_path = run_files(run)
    for p in (summary_path, trials_path):
        if not p.is_file():
            raise RunError(f"{p}: no such file (the run {run})")
    try:
        summary = read_summary(summary_path)
        controllers = [c for c, st in summary["controllers"].items() if "error" not in st]
        missing = [k for k in META_KEYS if k not in summary["meta"]]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise RunError(f"{summary_path}: not a Monte Carlo summary ({type(e).__name__}: {e})") \
            from None
    if missing:
        raise RunError(f"{summary_path}: not a Monte Carlo summary (meta has no "
                       f"{', '.join(missing)})")
    errors: dict[str, list[float]] = {c: [] for c in controllers}
    settle: dict[str, list[float]] | None = {c: [] for c in controllers}
    try:
        with open(trials_path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if SETTLE_KEY not in (reader.fieldnames or []):
                settle = None
            for n, row in enumerate(reader, start=2):
                if row.get("controller") in errors:
                    key = "final_true_error_px"
                    try:
                        errors[row["controller"]].append(_error_px(row[key]))
                        if settle is not None:
                            key = SETTLE_KEY
                            settle[row["controller"]].append(_settle_s(row[key]))
                    except (KeyError, TypeError, ValueError, AttributeError) as e:
                        raise RunError(f"{trials_path}:{n}: no {key} "
                                       f"({type(e).__name__}: {e})") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise RunError(f"{trials_path}: cannot be read ({e})") from None
    for c in controllers:
        st, e = summary["controllers"][c], errors[c]
        if len(e) != st["trials"]:
            raise RunError(f"{trials_path}: {len(e)} trials of {c}, its summary "
                           f"{summary_path} counts {st['trials']}: not the same run")
        finite = [x for x in e if not math.isnan(x)]
        p50 = float(np.quantile(finite, 0.5, method="inverted_cdf")) if finite else None
        want = st.get("final_error_px_p50")
        same = (p50 is None and want is None) or (
            p50 is not None and want is not None
            and (p50 == want or math.isclose(p50, want, rel_tol=P50_RTOL)))
        if not same:
            raise RunError(f"{trials_path}: the p50 final error of {c} is {p50}, its summary "
                           f"{summary_path} says {want}: not the same run")
    return Run(run, summary, errors, settle)


def curves(runs: list[Run], settle: bool = False) -> dict[str, list[float]]:
    """Legend label -> final errors (px), or with `settle` true settling times (s), in the
    order of the runs: `LAW`, or `LAW, faults` for a run with overrides."""
    out: dict[str, list[float]] = {}
    for r in runs:
        for c, e in (r.settle if settle else r.errors).items():
            label = c + (", faults" if r.overrides else "")
            if label in out:
                raise RunError(f"{r.path}: a second run labelled {label!r}; give each law "
                               "and condition once")
            out[label] = e
    return out


def horizon(runs: list[Run]) -> str:
    """The runs' common horizon (Run.horizon); RunError naming two runs that differ."""
    for r in runs[1:]:
        if r.horizon != runs[0].horizon:
            raise RunError(f"{r.path}: its final errors were taken "
                           f"{r.horizon or '(not recorded)'}, those of {runs[0].path} "
                           f"{runs[0].horizon or '(not recorded)'}: one figure compares "
                           "final errors taken alike (re-run with the same --stop-after "
                           "and --duration)")
    return runs[0].horizon if runs else ""


def title(runs: list[Run]) -> str:
    """What the trials are, when their final errors were taken, and the overrides of the
    runs with faults."""
    trials = sorted({int(r.summary["meta"]["trials_per_config"]) for r in runs})
    loops = sorted({str(r.summary["meta"]["loop"]) for r in runs})
    when = horizon(runs)
    head = (f"final feature error{' ' + when if when else ''}, {'/'.join(map(str, trials))} "
            f"{'/'.join(loops).replace('drake', 'Drake')}-loop trials per law")
    sets = list(dict.fromkeys(", ".join(o.removeprefix(FAULTS_PREFIX) for o in r.overrides)
                              for r in runs if r.overrides))
    return head + "".join(f"\n(faults: {s})" for s in sets)


def plot_settle_cdf(ax, times: dict[str, list[float]]) -> None:
    """On `ax`: the empirical CDF of each label's true settling times (s), colour C<i> for the
    i-th label; a trial that never settled (inf) counts in n but draws no step, so the curve
    ends at the fraction that settled."""
    for i, (label, values) in enumerate(times.items()):
        t = np.sort(np.asarray(values, float))
        finite = t[np.isfinite(t)]
        if len(t) == 0 or len(finite) == 0:
            continue
        ax.step(finite, np.arange(1, len(finite) + 1) / len(t), where="post", color=f"C{i}",
                label=label)
    ax.set_xlabel("true settling time to converge_px (s)")
    ax.set_ylabel("fraction of trials")
    ax.grid(alpha=0.3)


def figure(runs: list[Run]):
    """The figure: one CDF of the final errors per run and controller
    (experiments.report_montecarlo) and, when every run recorded them, one of the true
    settling times beside it."""
    import matplotlib.pyplot as plt

    from experiments.report_montecarlo import plot_final_error_cdf

    head = title(runs)
    both = bool(runs) and all(r.settle is not None for r in runs)
    if both:
        fig, (ax, ax_t) = plt.subplots(1, 2, figsize=(11.0, 4.6),
                                       gridspec_kw={"width_ratios": [1.4, 1.0]})
        plot_settle_cdf(ax_t, curves(runs, settle=True))
        ax_t.set_title("true settling time (the noise-free error below converge_px from "
                       "then on)", fontsize=9)
    else:
        fig, ax = plt.subplots(figsize=(7.0, 4.3))
    plot_final_error_cdf(ax, curves(runs))
    ax.legend(fontsize=8, loc="center")  # the gap between the clean and the faulted runs
    ax.set_title(head, fontsize=9)
    fig.tight_layout()
    return fig


def png_arg(text: str) -> Path:
    """argparse type of --out: a .png file whose folder can be written (probed)."""
    from experiments.cli import out_file_arg

    if Path(text).suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"{text}: expected a .png file")
    return Path(out_file_arg(text))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tools/laws_montecarlo_figure.py",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="*", type=Path, metavar="RUN",
                   help=f"Monte Carlo output folders or stored summaries NAME.json (trials in "
                        f"NAME.trials.csv), at most {MAX_RUNS} (default: the eight of "
                        "docs/laws.md's table in docs/results)")
    p.add_argument("--out", type=png_arg, default=DEFAULT_OUT,
                   help=f"the PNG to write (default: {DEFAULT_OUT.relative_to(ROOT)})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    paths = args.runs or list(DEFAULT_RUNS)
    if len(paths) > MAX_RUNS:
        print(f"error: {len(paths)} runs, at most {MAX_RUNS} in one figure", file=sys.stderr)
        return 2
    try:
        runs = [load_run(p) for p in paths]
        fig = figure(runs)
    except RunError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import matplotlib.pyplot as plt

    from common.io import atomic_savefig

    try:
        out = atomic_savefig(fig, args.out)
    finally:
        plt.close(fig)
    times = curves(runs, settle=True) if all(r.settle is not None for r in runs) else {}
    for label, e in curves(runs).items():
        line = (f"{label:24s} {len(e):4d} trials, final error p50 "
                f"{np.quantile(e, 0.5, method='inverted_cdf'):.3g} px, max {max(e):.3g} px")
        if label in times:
            t = times[label]
            line += (f"; settling time p50 {np.quantile(t, 0.5, method='inverted_cdf'):.2f} s,"
                     f" max {max(t):.2f} s")
        print(line)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
