"""Run one scenario end to end: build, simulate, write outputs, print the summary."""

from __future__ import annotations

import time
from pathlib import Path

from experiments.build import make_law, resolve_task
from experiments.io import atomic_savez, atomic_write_json, atomic_write_text
from experiments.metrics import camera_positions
from experiments.report import format_summary, write_run_figures
from experiments.scenario import Scenario, load_scenario, resolve_scenario_path
from experiments.simulate import RunResult, simulate_task
from models.kinematics import PumaKinematics


def scenario_label(name_or_path: str) -> str:
    return resolve_scenario_path(name_or_path).stem


def run_scenario(
    scenario: Scenario,
    label: str,
    out_dir: Path,
    meshcat=None,
    progress: bool = True,
    figures: bool = True,
) -> RunResult:
    """Simulate `scenario` and write metrics.json, log.npz, figures and meshcat.html."""
    out_dir.mkdir(parents=True, exist_ok=True)
    kin = PumaKinematics()
    task = resolve_task(scenario, kin)
    law = make_law(scenario, task, kin)
    atomic_write_json(out_dir / "metrics.json", {
        "status": "running", "controller": scenario.controller.name, "seed": scenario.seed,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
    })
    if meshcat is not None:
        from diagrams.visualization import frame_the_scene

        frame_the_scene(meshcat, task.X_WT0[:3, 3])
    result = simulate_task(task, law, meshcat=meshcat, progress=progress, kinematics=kin)
    atomic_savez(out_dir / "log.npz", uv_desired=task.uv_desired, q_desired=task.q_desired,
                 q0=task.q0, **result.logs)
    if figures:
        write_run_figures(out_dir, task, result.logs, label, kin)
        if scenario.camera.model == "rendered" or scenario.camera.animation:
            from experiments.report_camera import write_camera_figures

            write_camera_figures(out_dir, task, result.logs, label, kin,
                                 animation=scenario.camera.animation)
    if scenario.controller.name == "rives":
        from experiments.report_rives import rives_metrics, write_rives_figures

        result.metrics.update(rives_metrics(result.logs, task.period_s))
        if figures:
            write_rives_figures(out_dir, task, result.logs, label, law.camera)
    if meshcat is not None:
        from diagrams.visualization import draw_trail

        q = result.logs["state"][:, :6]
        draw_trail(meshcat, camera_positions(kin, q, stride=4))
        atomic_write_text(out_dir / "meshcat.html", meshcat.StaticHtml())
    atomic_write_text(out_dir / "diagram.dot", result.servo.diagram.GetGraphvizString(max_depth=1))
    atomic_write_json(out_dir / "metrics.json", result.metrics)
    return result


def run_named(
    name_or_path: str,
    overrides: list[str],
    out_root: Path | None,
    use_meshcat: bool,
    serve: bool,
) -> int:
    scenario = load_scenario(name_or_path, overrides)
    label = scenario_label(name_or_path)
    out_dir = Path(out_root or scenario.output_dir) / label
    meshcat = None
    if use_meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"Meshcat live view: {meshcat.web_url()}")
    print(f"{label}: {scenario.description}".rstrip(": "))
    result = run_scenario(scenario, label, out_dir, meshcat)
    print(format_summary(label, result.metrics))
    print(f"outputs             {out_dir}/")
    if serve and meshcat is not None:
        print(f"Serving {meshcat.web_url()} until Ctrl-C ...")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0 if result.status == "converged" else 1
