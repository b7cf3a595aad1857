"""Controllers head to head from the same start in the Drake loop.

    python run.py versus [--controllers ibvs,rives] [--scenario case_study] [--out DIR]
                         [--duration S] [--set key=value ...] [--no-meshcat]

Each controller runs the scenario with only `controller.name` changed (its own parameters
from the scenario's controller.<name> section or the defaults), through
experiments.runner.run_scenario, so every run also has its usual outputs in DIR/<name>/.
The table (versus.json, printed) has per controller: iterations and time to converge_px,
peak joint speed, camera path length, the camera's largest retreat along its axis, final
feature error, peak torque (and the RIVES phase switch); versus.png overlays the feature
paths (one panel each), the camera paths (top and side views) and the camera's position
along its optical axis over time. Adding a controller is listing it:
`--controllers ibvs,rives,ann` (the network's checkpoint must exist; if not, the command
stops before simulating anything); `--controllers all` runs every registered law (ibvs,
rives, ann, pbvs, ibvs2half, partitioned).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig, atomic_write_json  # noqa: E402
from common.paths import project_path  # noqa: E402
from common.signals import STOP_STATUSES, stop_exit_code, stop_status  # noqa: E402
from experiments.cli import add_meshcat, add_output, add_overrides, float_in  # noqa: E402
from experiments.report import plot_feature_paths  # noqa: E402
from models.kinematics import PumaKinematics  # noqa: E402
from simulation.build import resolve_task  # noqa: E402
from simulation.metrics import camera_positions
from simulation.scenario import (  # noqa: E402
    CONTROLLERS,
    MAX_DURATION_S,
    Scenario,
    ScenarioError,
    load_scenario,
    resolve_scenario_path,
)

DEFAULT_CONTROLLERS = "ibvs,rives"
LINESTYLES = ("-", "--", "-.", ":")

# (json key, printed header, format)
COLUMNS = (
    ("controller", "controller", "{}"),
    ("status", "status", "{}"),
    ("iterations", "iter to {px} px", "{}"),
    ("time_to_converge_s", "t to {px} px (s)", "{:.2f}"),
    ("peak_joint_speed_rad_s", "peak qdot (rad/s)", "{:.3f}"),
    ("camera_path_length_m", "cam path (m)", "{:.3f}"),
    ("max_camera_retreat_m", "retreat (m)", "{:.3f}"),
    ("final_feature_error_px", "final err (px)", "{:.3f}"),
    ("peak_torque_Nm", "peak torque (N m)", "{:.1f}"),
    ("phase_switch_time_s", "phase switch (s)", "{:.2f}"),
)


class VersusError(RuntimeError):
    """A controller cannot be run (unknown, or its checkpoint is missing)."""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py versus", description=__doc__.split("\n\n")[0])
    p.add_argument("--controllers", default=DEFAULT_CONTROLLERS,
                   help=f"comma-separated, from {CONTROLLERS}, or all "
                        f"(default {DEFAULT_CONTROLLERS})")
    p.add_argument("--scenario", default="case_study",
                   help="scenario name or YAML path (default: %(default)s)")
    p.add_argument("--duration", type=float_in(0.0, MAX_DURATION_S, lo_open=True),
                   help="override duration_s (s; default: the scenario's)")
    add_output(p, None)
    add_overrides(p)
    add_meshcat(p, starts_meshcat=False)
    return p


def parse_controllers(text: str) -> list[str]:
    """'ibvs,pbvs' -> ['ibvs', 'pbvs']; 'all' -> every controller of CONTROLLERS."""
    if text.strip() == "all":
        return list(CONTROLLERS)
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise VersusError("--controllers: give at least one controller name")
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        raise VersusError(f"--controllers: unknown {bad}, expected names from {CONTROLLERS}")
    if len(set(names)) != len(names):
        raise VersusError(f"--controllers: {names} lists a controller twice")
    return names


def controller_scenario(name_or_path: str, controller: str, overrides: list[str]) -> Scenario:
    return load_scenario(name_or_path, [*overrides, f"controller.name={controller}"])


def check_available(controller: str, scenario: Scenario) -> None:
    """Fail early, with what to do, if `controller` cannot be built (the ann checkpoint)."""
    if controller != "ann":
        return
    path = project_path(scenario.controller.ann.checkpoint)
    if not path.is_file():
        raise VersusError(
            f"controller ann: checkpoint {path} (controller.ann.checkpoint) does not exist; "
            "train the network first (python run.py train) or point "
            "--set controller.ann.checkpoint=PATH at one"
        )
    try:
        import controllers.ann.law  # noqa: F401
    except ImportError as e:
        raise VersusError(f"controller ann: cannot import controllers.ann.law ({e})") from e


def camera_path(logs: dict, kin: PumaKinematics, stride: int = 4) -> np.ndarray:
    """Camera positions p_WC (K, 3) m along the run (every `stride`-th state sample)."""
    return camera_positions(kin, logs["state"], stride)


def table_row(controller: str, metrics: dict) -> dict:
    row = {key: metrics.get(key) for key, _, _ in COLUMNS}
    row["controller"] = controller
    return row


def format_table(rows: list[dict], converge_px: float) -> str:
    headers = [h.format(px=f"{converge_px:g}") for _, h, _ in COLUMNS]
    cells = [[("-" if r[k] is None else f.format(r[k])) for k, _, f in COLUMNS] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(cell, widths, strict=True)) for cell in cells]
    return "\n".join(lines)


def figure_versus(runs: list[dict], title: str):
    """Feature paths (one panel per controller) and camera paths (top and side views)."""
    n = len(runs)
    fig = plt.figure(figsize=(max(10.0, 4.6 * n), 12.0))
    gs = fig.add_gridspec(3, max(n, 2), height_ratios=(1.0, 1.0, 0.6))
    for i, r in enumerate(runs):
        ax = fig.add_subplot(gs[0, i])
        plot_feature_paths(ax, r["logs"]["uv"], r["task"].uv_desired, r["task"].camera)
        ax.set_title(f"{r['controller']}: feature paths", fontsize=10)
    top = fig.add_subplot(gs[1, : max(n, 2) // 2])
    side = fig.add_subplot(gs[1, max(n, 2) // 2:])
    for i, r in enumerate(runs):
        p = r["camera_path"]
        if len(p) == 0:
            continue
        ls = LINESTYLES[i % len(LINESTYLES)]
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot(p[:, a], p[:, b], ls, color=f"C{i}", lw=1.6,
                    label=f"{r['controller']} ({r['metrics']['camera_path_length_m']:.3f} m)")
            ax.plot(p[0, a], p[0, b], "o", color="k", mfc="none", ms=7)
            ax.plot(p[-1, a], p[-1, b], ".", color=f"C{i}", ms=8)
    if runs:
        kin = runs[0]["kin"]
        goal = kin.X_WC(runs[0]["task"].q_desired)[:3, 3]
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot(goal[a], goal[b], "kx", ms=10, mew=2, label="desired camera position")
    for ax, (xl, yl, name) in ((top, ("x (m)", "y (m)", "top view")),
                               (side, ("x (m)", "z (m)", "side view"))):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"camera path, {name} (o: start)", fontsize=10)
    axial = fig.add_subplot(gs[2, :])
    for i, r in enumerate(runs):
        pe = r["logs"].get("pose_error")
        if pe is None or len(pe) == 0:
            continue
        axial.plot(r["logs"]["pose_error_t"], pe[:, 2], LINESTYLES[i % len(LINESTYLES)],
                   color=f"C{i}", lw=1.6, label=f"{r['controller']} (retreat "
                   f"{r['metrics'].get('max_camera_retreat_m', 0.0):.3f} m)")
    axial.axhline(0.0, color="k", lw=0.8)
    axial.set_xlabel("t (s)")
    axial.set_ylabel("z of p_CdC in C (m)")
    axial.set_title("the camera along its optical axis (< 0: behind the goal, a retreat)",
                    fontsize=10)
    axial.grid(alpha=0.3)
    axial.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def run_versus(
    controllers: list[str],
    scenario: str,
    out_dir: Path,
    overrides: list[str] = (),
    progress: bool = True,
) -> dict:
    """Run each controller, write versus.json and versus.png in out_dir; returns the table."""
    from experiments.runner import run_scenario

    label = resolve_scenario_path(scenario).stem
    scenarios = {c: controller_scenario(scenario, c, list(overrides)) for c in controllers}
    for c, s in scenarios.items():
        check_available(c, s)
    kin = PumaKinematics()
    runs = []
    status = "finished"
    print(f"versus: {', '.join(controllers)} on {label} -> {out_dir}/", flush=True)
    for c, s in scenarios.items():
        try:
            result = run_scenario(s, f"{label} [{c}]", out_dir / c, meshcat=None,
                                  progress=progress)
        except KeyboardInterrupt as e:  # outside the simulator loop: that run has no result
            status = stop_status(e)
            break
        runs.append({"controller": c, "metrics": result.metrics, "logs": result.logs,
                     "task": resolve_task(s, kin), "kin": kin,
                     "camera_path": camera_path(result.logs, kin)})
        if result.status in STOP_STATUSES:  # Ctrl-C / SIGTERM: keep what ran, run no more
            status = result.status
            break
    converge_px = next(iter(scenarios.values())).converge_px
    rows = [table_row(r["controller"], r["metrics"]) for r in runs]
    table = {"scenario": label, "converge_px": converge_px, "rows": rows, "status": status,
             "q0": runs[0]["task"].q0 if runs else None}
    atomic_write_json(out_dir / "versus.json", table)
    fig = figure_versus(runs, f"{label}: {' vs '.join(controllers)} from the same start")
    atomic_savefig(fig, out_dir / "versus.png")
    plt.close(fig)
    table["text"] = format_table(rows, converge_px)
    return table


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)  # None: argparse reads sys.argv[1:]
    overrides = list(args.overrides)
    if args.duration is not None:
        overrides.append(f"duration_s={args.duration}")
    try:
        controllers = parse_controllers(args.controllers)
        label = resolve_scenario_path(args.scenario).stem
        out_dir = Path(args.out) if args.out else Path("out") / f"versus_{label}"
        wall0 = time.perf_counter()
        table = run_versus(controllers, args.scenario, out_dir, overrides,
                           progress=not args.quiet)
        wall = time.perf_counter() - wall0
    except (ScenarioError, VersusError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table["text"])
    print(f"wall time  {wall:.1f} s for {len(table['rows'])} runs")
    print(f"outputs    {out_dir}/versus.json, {out_dir}/versus.png, {out_dir}/<controller>/")
    if table["status"] in STOP_STATUSES:
        print(f"{table['status']}: {len(table['rows'])} of {len(controllers)} runs kept",
              file=sys.stderr)
        return stop_exit_code(table["status"])
    # 0 only if every controller converged (as run.py SCENARIO does for one).
    return 0 if all(r["status"] == "converged" for r in table["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
