"""Tables and figures of a Monte Carlo run (experiments.montecarlo), written atomically."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402

# (header, summary key, format): headers are at most WIDTH - 2 characters, so that two
# spaces always separate neighbouring columns.
COLUMNS = (
    ("trials", "trials", "{:d}"),
    ("conv", "convergence_rate", "{:.1%}"),
    # The true (noise-free) final error: 3 significant digits, for the 1e-4 px of a run to a
    # fixed horizon (--stop-after none) as for the tenths of one stopped at converge_px.
    ("true p50 px", "final_error_px_p50", "{:.3g}"),
    ("true p95 px", "final_error_px_p95", "{:.3g}"),
    ("meas p50 px", "measured_final_error_px_p50", "{:.3g}"),
    ("iters p50", "iterations_to_converge_median", "{:.0f}"),
    ("settle p50", "true_time_to_converge_s_p50", "{:.2f}"),  # s: the true error < 1 px
    ("NaN", "nan_count", "{:d}"),
    ("exc", "uncaught_exceptions", "{:d}"),
    ("died", "worker_deaths", "{:d}"),
)
WIDTH = 13
# The final-error CDF's left edge (px): below what a run to a fixed horizon reaches without
# faults (3e-5 to 5e-4 px at 3 s on the case study's family).
ERROR_FLOOR_PX = 1e-6
NAME = 10  # the controller column's least width (wider for a longer name)


def _fmt(fmt: str, v) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):  # "inf" as summary.json writes it (experiments.montecarlo.stream)
        return v
    return fmt.format(v)


def format_rows(stats: dict[str, dict]) -> list[str]:
    """One line per controller: the COLUMNS and the failures by cause."""
    name_w = max([NAME, *(len(n) + 1 for n in stats)])
    head = f"{'controller':{name_w}s}" + "".join(f"{h:>{WIDTH}s}" for h, _, _ in COLUMNS) \
        + "  failures"
    lines = [head]
    for name, st in stats.items():
        if "error" in st:
            lines.append(f"{name:{name_w}s}  NOT BUILT: {st['error']}")
            continue
        cells = "".join(f"{_fmt(f, st.get(k)):>{WIDTH}s}" for _, k, f in COLUMNS)
        fails = ", ".join(f"{k} {v}" for k, v in st["failures"].items()) or "none"
        lines.append(f"{name:{name_w}s}{cells}  {fails}")
        if st.get("fault_flags"):
            lines.append(f"{'':{name_w}s}  trials with runtime faults: "
                         + ", ".join(f"{k} {v}" for k, v in st["fault_flags"].items()))
    return lines


def format_table(summary: dict) -> str:
    """The printed summary: overall per controller, then per configuration if there are several."""
    meta = summary["meta"]
    lines = [f"Monte Carlo on {meta['scenario']} ({meta['loop']} loop, seed {meta['seed']}, "
             f"{meta['trials_per_config']} trials per configuration, backend "
             f"{meta.get('backend', 'local')}, {meta['workers'] or 'all'} worker(s), "
             f"status {meta['status']}, wall {meta['wall_time_s']:.1f} s)"]
    configs = summary["configs"]
    if len(configs) == 1:
        if configs[0]["overrides"]:
            lines.append("overrides: " + " ".join(configs[0]["overrides"]))
        lines += format_rows(summary["controllers"])
        return "\n".join(lines)
    lines.append("all configurations pooled:")
    lines += format_rows(summary["controllers"])
    for cfg in configs:
        lines.append("")
        lines.append(f"[{cfg['label']}]")
        lines += format_rows(cfg["controllers"])
    return "\n".join(lines)


def _numeric(v) -> float:
    """A sweep value as an x coordinate: numbers as is, lists by their max |entry|."""
    if isinstance(v, list | tuple):
        return float(np.max(np.abs(np.asarray(v, float)))) if len(v) else 0.0
    return float(v)


def figure_success_vs_sweep(summary: dict, key: str, ax=None):
    """Convergence rate against one swept key, one line per controller."""
    cfgs = [c for c in summary["configs"] if c["sweep_key"] == key]
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.0, 3.8))
    controllers = [c for c, st in summary["controllers"].items() if "error" not in st]
    try:
        x = [_numeric(c["sweep_value"]) for c in cfgs]
    except (TypeError, ValueError):  # words (sensing.depth=true,desired,...): in sweep order
        x = list(range(len(cfgs)))
        ax.set_xticks(x, [str(c["sweep_value"]).lower() for c in cfgs])
    order = np.argsort(x)
    for i, name in enumerate(controllers):
        y = [c["controllers"][name]["convergence_rate"] or 0.0 for c in cfgs]
        ax.plot(np.asarray(x)[order], 100 * np.asarray(y)[order], "o-", color=f"C{i}",
                label=name)
    ax.set_xlabel(key)
    ax.set_ylabel("trials converged (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    n = summary["meta"]["trials_per_config"]
    ax.set_title(f"success rate vs {key} ({n} trials per point)", fontsize=9)
    return fig


def figure_all_sweeps(summary: dict, keys: list[str]):
    """One panel per swept key (figure_success_vs_sweep), 3 per row."""
    cols = min(3, len(keys))
    rows = int(np.ceil(len(keys) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    for ax, key in zip(axes.ravel(), keys, strict=False):
        figure_success_vs_sweep(summary, key, ax)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig


def plot_final_error_cdf(ax, errors: dict[str, list[float]]) -> None:
    """On `ax`: the empirical CDF of each label's final RMS feature errors (px, log x from
    ERROR_FLOOR_PX, where smaller errors are drawn; a non-finite error is drawn at 1e4 px),
    colour C<i> for the i-th label, and the 1 px line."""
    for i, (label, values) in enumerate(errors.items()):
        e = np.sort(np.asarray(values, float))
        if len(e) == 0:
            continue
        e = np.where(np.isfinite(e), e, 1e4)
        ax.step(np.maximum(e, ERROR_FLOOR_PX), np.arange(1, len(e) + 1) / len(e), where="post",
                color=f"C{i}", label=f"{label} ({len(e)} trials)")
    thr = 1.0
    ax.axvline(thr, color="k", ls="--", lw=0.8, label=f"{thr} px")
    ax.set_xscale("log")
    ax.set_xlabel("final RMS feature error, noise-free (px)")
    ax.set_ylabel("fraction of trials")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)


def figure_final_error(rows: list[dict], summary: dict):
    """Empirical CDF of the final RMS feature error per controller (log x)."""
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    controllers = [c for c, st in summary["controllers"].items() if "error" not in st]
    plot_final_error_cdf(ax, {name: [float(r.get("final_true_error_px", np.inf)) for r in rows
                                     if r["controller"] == name] for name in controllers})
    ax.set_title("final feature error, all trials")
    return fig


def write_figures(out_dir: Path, rows: list[dict], summary: dict) -> list[Path]:
    paths = []
    figs = {"final_error_cdf.png": figure_final_error(rows, summary)}
    keys = list(dict.fromkeys(c["sweep_key"] for c in summary["configs"] if c["sweep_key"]))
    for key in keys:
        figs[f"success_vs_{key.replace('.', '_')}.png"] = figure_success_vs_sweep(summary, key)
    if len(keys) > 1:
        figs["success_vs_all_sweeps.png"] = figure_all_sweeps(summary, keys)
    for name, fig in figs.items():
        paths.append(atomic_savefig(fig, Path(out_dir) / name))
        plt.close(fig)
    return paths
