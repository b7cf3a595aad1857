"""The depth-source figure and table from Monte Carlo folders swept over sensing.depth.

    python -m experiments.report_depth OUT.png FOLDER[:LABEL[:NAME]] ...

Each FOLDER is a `run.py montecarlo ... --sweep sensing.depth=true,desired,estimated` output
(its trials.jsonl); LABEL names its fault setting (default: the folder's name; folders with
the same label are pooled), NAME renames its controllers (e.g. ann_ibvs for a run of the
IBVS-taught checkpoint, which reports as ann). Left: the
share of trials converged per controller and depth source, one group per folder; right: the
relative error of the depths the controller received (per trial median and 95th percentile,
the distribution over trials). The table (stdout, markdown) quotes the same numbers.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402

SOURCES = ("true", "desired", "estimated")


def load_rows(folder: Path, name: str = "", groups=None) -> dict[tuple[str, str], list[dict]]:
    """{(controller, source): [trial rows]} of one Monte Carlo folder (added to `groups`);
    `name`, if given, replaces the controller's name."""
    groups = defaultdict(list) if groups is None else groups
    for line in (folder / "trials.jsonl").read_text().splitlines():
        r = json.loads(line)
        r = r.get("row", r)
        groups[(name or r["controller"], str(r["sweep_value"]).lower())].append(r)
    return groups


def summarize(rows: list[dict]) -> dict:
    """Convergence, true final error, iterations and the depth error of one group."""
    conv = [bool(r.get("converged")) for r in rows]
    p50 = [r["depth_rel_err_p50"] for r in rows if r.get("depth_rel_err_p50") is not None]
    p95 = [r["depth_rel_err_p95"] for r in rows if r.get("depth_rel_err_p95") is not None]
    it = [r["iterations"] for r in rows if r.get("iterations") is not None]
    err = [r["final_true_error_px"] for r in rows if r.get("final_true_error_px") is not None]
    return {"trials": len(rows), "converged": float(np.mean(conv)) if conv else float("nan"),
            "failures": sorted({r["status"] for r in rows if not r.get("converged")}),
            "err_p50": float(np.median(err)) if err else float("nan"),
            "iterations_p50": float(np.median(it)) if it else float("nan"),
            "depth_p50": np.asarray(p50), "depth_p95": np.asarray(p95)}


def _pct(x: float) -> str:
    """A relative error as a percentage, small ones in scientific notation."""
    return f"{100 * x:.2f} %" if x >= 1e-4 or x == 0.0 else f"{100 * x:.1e} %"


def figure_depth(labels: list[str], controllers: list[str], groups_at: list[tuple],
                 out: Path) -> None:
    """Left: the share converged per (folder label, depth source, controller); right: the
    per-trial 95th percentiles of the received depths' relative error (%), written to
    `out`. `groups_at` holds (x position, controller index, source, summarize(...))."""
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11.0, 4.0))
    width = 0.8 / max(1, len(controllers))
    xt = [j * (len(SOURCES) + 1) + s for j in range(len(labels)) for s in range(len(SOURCES))]
    xl = [f"{src}\n{label}" if s == 1 else src for label in labels
          for s, src in enumerate(SOURCES)]
    for x0, i, src, m in groups_at:
        x = x0 - 0.4 + (i + 0.5) * width
        ax0.bar(x, 100 * m["converged"], width, color=f"C{i}",
                label=controllers[i] if x0 == 0 else None)
        if len(m["depth_p95"]) and src != "true":
            ax1.boxplot(100 * m["depth_p95"], positions=[x], widths=0.8 * width,
                        showfliers=True, boxprops={"color": f"C{i}"},
                        medianprops={"color": f"C{i}"})
    for ax in (ax0, ax1):
        ax.set_xticks(xt, xl, fontsize=7)
        ax.grid(alpha=0.3, axis="y")
    ax0.set_ylabel("trials converged (%)")
    ax0.set_ylim(80, 100.5)
    ax0.legend(fontsize=8, loc="lower left")
    ax0.set_title("convergence by depth source", fontsize=9)
    ax1.set_ylabel("per-trial 95th percentile of |Z - Z_true| / Z_true (%)")
    ax1.set_title("error of the depths received (desired, estimated)", fontsize=9)
    fig.tight_layout()
    atomic_savefig(fig, out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or len(argv) > 10:
        print("usage: python -m experiments.report_depth OUT.png FOLDER[:LABEL] ... "
              "(1 to 9 folders)", file=sys.stderr)
        return 2
    out, specs = Path(argv[0]), argv[1:]
    pooled: dict[str, dict] = {}
    for spec in specs:
        folder, label, name = (spec.split(":") + ["", ""])[:3]
        path = Path(folder)
        if not (path / "trials.jsonl").is_file():
            print(f"error: {path}/trials.jsonl does not exist", file=sys.stderr)
            return 2
        label = label or path.name
        pooled[label] = load_rows(path, name, pooled.get(label))
    runs = list(pooled.items())
    controllers = sorted({c for _, g in runs for c, _ in g})
    print("| faults | controller | depth | trials | converged | final err p50 (px) | "
          "iterations p50 | depth rel. error: median of trial medians / of trial p95 / "
          "worst trial p95 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    groups_at = []  # (x position, controller index, source, summary) of each bar
    for j, (label, groups) in enumerate(runs):
        for s, src in enumerate(SOURCES):
            x0 = j * (len(SOURCES) + 1) + s
            for i, c in enumerate(controllers):
                rows = groups.get((c, src))
                if not rows:
                    continue
                m = summarize(rows)
                groups_at.append((x0, i, src, m))
                d50, d95 = m["depth_p50"], m["depth_p95"]
                dtext = (f"{_pct(np.median(d50))} / {_pct(np.median(d95))} / "
                         f"{_pct(d95.max())}" if len(d95) else "-")
                fails = (" (" + ", ".join(m["failures"]) + ")") if m["failures"] else ""
                print(f"| {label} | {c} | {src} | {m['trials']} | "
                      f"{100 * m['converged']:.1f} %{fails} | {m['err_p50']:.3f} | "
                      f"{m['iterations_p50']:.0f} | {dtext} |")
    figure_depth([label for label, _ in runs], controllers, groups_at, out)
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
