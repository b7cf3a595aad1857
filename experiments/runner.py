"""Run one scenario end to end: build, simulate, write outputs, print the summary."""

from __future__ import annotations

import hashlib
import re
import sys
import time
from pathlib import Path

from common.io import atomic_savez, atomic_write_json, atomic_write_text
from common.signals import STOP_STATUSES, stop_exit_code, stop_status
from experiments.law_reports import law_report
from experiments.report import format_summary, write_run_figures
from models.kinematics import PumaKinematics
from simulation.build import make_law, resolve_task
from simulation.metrics import camera_positions
from simulation.preflight import check_task_runs
from simulation.scenario import Scenario, load_scenario, resolve_scenario_path, scenario_yaml
from simulation.simulate import CONVERGED, TRACKING, RunResult, simulate_task

SUCCESS_STATUSES = (CONVERGED, TRACKING)  # exit code 0
# Files a run writes only sometimes: removed first, so none is left from an earlier run.
SOMETIMES_WRITTEN = ("meshcat.html", "epipolar_error.png", "epipolar_lines.png", "camera_view.png",
                     "camera_view.gif")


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
    kin = PumaKinematics()
    task = resolve_task(scenario, kin)
    check_task_runs(task, kin, label)  # nothing in view / a degenerate camera: refused
    law = make_law(scenario, task, kin)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in SOMETIMES_WRITTEN:
        (out_dir / name).unlink(missing_ok=True)
    atomic_write_text(out_dir / "scenario.yaml", scenario_yaml(scenario))
    started = {"status": "running", "controller": scenario.controller.name,
               "seed": scenario.seed, "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    atomic_write_json(out_dir / "metrics.json", started)
    try:
        if meshcat is not None:
            from simulation.visualization import frame_the_scene

            frame_the_scene(meshcat, task.X_WT0[:3, 3])
        result = simulate_task(task, law, meshcat=meshcat, progress=progress, kinematics=kin,
                               desc=label)
    except KeyboardInterrupt as e:  # before the simulator loop caught it: nothing ran
        atomic_write_json(out_dir / "metrics.json", {
            **started, "status": stop_status(e),
            "message": f"{stop_status(e)} before the simulation started"})
        raise
    try:
        _write_outputs(scenario, label, out_dir, meshcat, figures, kin, task, law, result)
    except KeyboardInterrupt as e:  # the run is kept; the figures may be incomplete
        result.metrics.update(status=stop_status(e), message=f"{stop_status(e)} while "
                              f"writing the outputs ({result.metrics['message']})")
        atomic_write_json(out_dir / "metrics.json", result.metrics)
        raise
    return result


def _write_outputs(scenario: Scenario, label: str, out_dir: Path, meshcat, figures: bool,
                   kin: PumaKinematics, task, law, result: RunResult) -> None:
    """log.npz, the figures, meshcat.html, diagram.dot, then metrics.json (last)."""
    atomic_savez(out_dir / "log.npz", uv_desired=task.uv_desired, q_desired=task.q_desired,
                 q0=task.q0, **result.logs)
    if figures:
        write_run_figures(out_dir, task, result.logs, label, kin)
        if scenario.camera.model == "rendered" or scenario.camera.animation:
            from experiments.report_camera import write_camera_figures

            write_camera_figures(out_dir, task, result.logs, label, kin,
                                 animation=scenario.camera.animation)
    # The scenario's controller parameters the law runs with where they differ from what a
    # learned law's teacher ran with (controllers.ann.teacher_params).
    result.metrics["controller_parameters"] = list(getattr(law, "parameter_notes", []))
    # A law that runs another law's phase logic (the RIVES-taught network) reports as that law.
    report = law_report(getattr(law, "phase_logic", None) or scenario.controller.name)
    if report is not None:
        result.metrics.update(report.metrics(result.logs, task.period_s))
        if figures:
            report.figures(out_dir, task, result.logs, label, law.camera)
    if meshcat is not None:
        from simulation.visualization import draw_trail

        q = result.logs["state"][:, :6]
        draw_trail(meshcat, camera_positions(kin, q, stride=4))
        atomic_write_text(out_dir / "meshcat.html", meshcat.StaticHtml())
    atomic_write_text(out_dir / "diagram.dot", result.servo.diagram.GetGraphvizString(max_depth=1))
    atomic_write_json(out_dir / "metrics.json", result.metrics)


def output_label(label: str, overrides: list[str]) -> str:
    """The output folder name: the scenario's, plus the overrides when there are any, so a
    run with --set never overwrites the plain scenario's results."""
    if not overrides:
        return label
    text = "__".join(o.replace(" ", "") for o in overrides)
    safe = re.sub(r"[^A-Za-z0-9_.=,+-]", "-", text)
    if len(safe) > 80:
        safe = safe[:71] + "-" + hashlib.sha1(text.encode()).hexdigest()[:8]
    return f"{label}__{safe}"


def run_title(label: str, overrides: list[str]) -> str:
    """Figure titles name the overrides too."""
    return f"{label} ({', '.join(overrides)})" if overrides else label


def run_named(
    name_or_path: str,
    overrides: list[str],
    out_root: Path | None,
    use_meshcat: bool,
    serve: bool,
    meshcat_host: str = "localhost",
) -> int:
    scenario = load_scenario(name_or_path, overrides)
    label = scenario_label(name_or_path)
    out_dir = Path(out_root or scenario.output_dir) / output_label(label, overrides)
    meshcat = None
    if use_meshcat:
        from simulation.visualization import start_meshcat

        meshcat, note = start_meshcat(meshcat_host)
        if note:
            print(note, file=sys.stderr)
        print(f"Meshcat live view: {meshcat.web_url()}", flush=True)
    described = f"{label}: {scenario.description}".rstrip(": ")
    # The description is the scenario file's; say what the overrides changed in it.
    print(described + (f" [with {', '.join(overrides)}]" if overrides else ""), flush=True)
    result = run_scenario(scenario, run_title(label, overrides), out_dir, meshcat)
    print(format_summary(label, result.metrics))
    print(f"outputs             {out_dir}/")
    if serve and meshcat is not None:
        print(f"Serving {meshcat.web_url()} until Ctrl-C ...", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    if result.status in STOP_STATUSES:
        print(f"{result.status}: the run up to t = {result.end_time_s:.2f} s is kept in "
              f"{out_dir}/", file=sys.stderr)
        return stop_exit_code(result.status)
    return 0 if result.status in SUCCESS_STATUSES else 1
