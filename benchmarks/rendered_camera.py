#!/usr/bin/env python3
"""The rendered camera's cost and accuracy on the case study, against the projected camera.

Cost: the case study (IBVS, 5 sim s) with camera.model projected and rendered, interleaved
`--repeats` times in the same process, for each render engine (gl, vtk: one process each,
since Drake's GL and VTK engines cannot share a process); median wall time, real-time factor
and the ratio to the projected loop of the same process; CPU time too (this process plus,
for gl, the Xvfb server it renders through), since the machine is shared. Then, on the
frames of the rendered run re-rendered from the logged postures: render times per frame
(colour, as the loop renders it without measured depth, and the depth pass), and detection
times (colour only, as the loop: with regions of interest and full-frame; with the depth
image, full-frame).
Accuracy: along the rendered run, detected vs analytic projection of the mark centres (RMS,
max, px); and gl vs vtk detections on the same frames.

    python benchmarks/rendered_camera.py [--repeats 3] [--duration 5] [--renderers gl,vtk]
                                         [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MAX_REPEATS = 20


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _cpu_of(pid: int | None) -> float:
    """utime + stime (s) of process pid (0 if None or gone)."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (FileNotFoundError, IndexError):
        return 0.0


def _rel_error(Z: np.ndarray, Z_true: np.ndarray, visible: np.ndarray) -> dict:
    """Mean and max |Z / Z_true - 1| over the visible marks."""
    e = np.abs(Z[visible] / Z_true[visible] - 1.0)
    return {"mean": float(e.mean()), "max": float(e.max())}


def _timed(thread_s: list, process_s: list, f, *args):
    """f(*args), appending its CPU time on this thread (the detector's own: it runs here) and
    the process's (which also counts the render engine's threads, e.g. VTK's llvmpipe)."""
    t0, c0 = time.thread_time(), time.process_time()
    out = f(*args)
    thread_s.append(time.thread_time() - t0)
    process_s.append(time.process_time() - c0)
    return out


def worker(renderer: str, repeats: int, duration: float) -> dict:
    """One process, one engine: projected and rendered runs interleaved, then per frame."""
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task
    from simulation.render_camera import MARK_RADIUS_M, StaticRenderer
    from simulation.scenario import load_scenario
    from simulation.simulate import simulate_task
    from simulation.x_display import ensure_x_display
    from vision.mark_detection import detect_marks, predict_regions
    from vision.transforms import invert_pose

    kin = PumaKinematics()
    xvfb_pid = ensure_x_display().pid if renderer == "gl" else None
    runs = {"projected": [], "rendered": []}
    cpu = {"projected": [], "rendered": []}
    results = {}
    for _ in range(repeats):  # interleaved, so drifts in machine load hit both alike
        for model in runs:
            s = load_scenario("case_study", [f"camera.model={model}", f"duration_s={duration}",
                                             f"camera.renderer={renderer}"])
            task = resolve_task(s, kin)
            law = make_law(s, task, kin)
            c0, x0, t0 = time.process_time(), _cpu_of(xvfb_pid), time.perf_counter()
            result = simulate_task(task, law, kinematics=kin)
            runs[model].append(time.perf_counter() - t0)
            cpu[model].append(time.process_time() - c0 + _cpu_of(xvfb_pid) - x0)
            results[model] = (result, task)
    result, task = results["rendered"]
    logs, n = result.logs, task.num_points
    vis = logs["visible"].astype(bool)
    frames = len(vis)
    e = np.linalg.norm((logs["uv"] - logs["uv_projected"]).reshape(frames, n, 2), axis=2)[vis]
    # Per frame, on the logged postures: render, detect (regions as in the loop; full frame).
    static = StaticRenderer(task.camera, task.p_TM, task.target_size_m, renderer=renderer)
    params = static.params  # the loop's (unfaulted camera)
    step = max(1, int(round(task.period_s / np.min(np.diff(logs["state_t"])))))
    t_render, c_render, c_depth, t_roi, t_full, t_depth = [], [], [], [], [], []
    p_roi, p_full, p_depth = [], [], []  # the same detections' CPU time of the process
    full_searches = 0
    last = prev = None
    uv_frames = []
    for k in range(frames):
        q = logs["state"][min(k * step, len(logs["state"]) - 1), :6]
        X_CT = invert_pose(kin.X_WC(q)) @ task.X_WT(k * task.period_s)
        c0, x0, t0 = time.process_time(), _cpu_of(xvfb_pid), time.perf_counter()
        rgba = static.render_color(X_CT)
        t_render.append(time.perf_counter() - t0)
        c_render.append(time.process_time() - c0 + _cpu_of(xvfb_pid) - x0)
        c0, x0 = time.process_time(), _cpu_of(xvfb_pid)
        depth = np.array(static.sensor.depth_image_32F_output_port().Eval(
            static._sensor_context).data)[..., 0]  # the depth pass alone (same pose)
        c_depth.append(time.process_time() - c0 + _cpu_of(xvfb_pid) - x0)
        regions = None if last is None else predict_regions(
            last.uv, last.visible, last.depth, prev.uv, prev.visible, task.camera,
            MARK_RADIUS_M)
        det = _timed(t_roi, p_roi, detect_marks, rgba, None, task.camera, params, n,
                     regions)  # as the loop
        full = _timed(t_full, p_full, detect_marks, rgba, None, task.camera, params, n)
        with_depth = _timed(t_depth, p_depth, detect_marks, rgba, depth, task.camera, params, n)
        if not np.array_equal(with_depth.visible, full.visible):
            raise RuntimeError(f"frame {k}: colour-only and depth visibility differ")
        full_searches += int(det.searched_full.sum()) if k else 0
        if not (np.array_equal(det.visible, full.visible)
                and np.allclose(det.uv, full.uv, rtol=0, atol=1e-9)):
            raise RuntimeError(f"frame {k}: the regions' detections differ from the full frame")
        prev, last = (last if last is not None else det), det
        uv_frames.append(np.where(det.visible[:, None], det.uv, np.nan))
    med = {m: float(np.median(w)) for m, w in runs.items()}
    mcpu = {m: float(np.median(c)) for m, c in cpu.items()}
    return {
        "renderer": str(result.servo.renderer), "repeats": repeats, "duration_s": duration,
        "wall_s": runs, "cpu_s": cpu, "wall_s_median": med, "cpu_s_median": mcpu,
        "real_time_factor": {m: duration / w for m, w in med.items()},
        "real_time_factor_cpu": {m: duration / c for m, c in mcpu.items()},
        "ratio_rendered_over_projected": med["rendered"] / med["projected"],
        "time_to_converge_s": {m: results[m][0].metrics["time_to_converge_s"] for m in runs},
        "frames": frames, "render_ms_median": 1e3 * float(np.median(t_render)),
        "render_cpu_ms_median": 1e3 * float(np.median(c_render)),
        "render_cpu_ms_mean": 1e3 * float(np.mean(c_render)),
        "depth_pass_cpu_ms_mean": 1e3 * float(np.mean(c_depth)),
        "detect_with_depth_cpu_ms_median": 1e3 * float(np.median(t_depth)),
        "detect_roi_cpu_ms_median": 1e3 * float(np.median(t_roi)),
        "detect_roi_cpu_ms_p95": 1e3 * float(np.percentile(t_roi, 95)),
        "detect_full_cpu_ms_median": 1e3 * float(np.median(t_full)),
        "detect_roi_process_cpu_ms_median": 1e3 * float(np.median(p_roi)),
        "detect_full_process_cpu_ms_median": 1e3 * float(np.median(p_full)),
        "full_frame_searches_after_the_first": full_searches,
        "detection_rms_px": rms(e), "detection_max_px": float(e.max()),
        "depth_from_size_rel_error": _rel_error(logs["depth_detected"], logs["depth_projected"],
                                                vis),
        "hidden_mark_frames": int((~vis).sum()),
        "uv_rerendered": np.array(uv_frames).tolist(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--renderers", default="gl,vtk")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not 1 <= args.repeats <= MAX_REPEATS:
        ap.error(f"--repeats must be in [1, {MAX_REPEATS}], got {args.repeats}")
    if not 0.2 <= args.duration <= 60:
        ap.error(f"--duration must be in [0.2, 60] s, got {args.duration}")
    renderers = [r for r in args.renderers.split(",") if r]
    if not renderers or any(r not in ("gl", "vtk") for r in renderers):
        ap.error(f"--renderers: a comma-separated list of gl and vtk, got {args.renderers!r}")
    if args.worker:
        out = worker(args.worker, args.repeats, args.duration)
        args.json.write_text(json.dumps(out))
        return
    load = os.getloadavg()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in renderers:  # one process per engine (GL and VTK cannot share one)
            path = Path(tmp) / f"{r}.json"
            subprocess.run([sys.executable, __file__, "--worker", r, "--repeats",
                            str(args.repeats), "--duration", str(args.duration), "--json",
                            str(path)], check=True, cwd=ROOT)
            out[r] = json.loads(path.read_text())
    print(f"case study (IBVS), {args.duration:.1f} sim s, camera 50 Hz 640x480, plant 1 kHz, "
          f"median of {args.repeats}; load average {load[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'camera':22s}{'wall (s)':>9s}{'RTF':>7s}{'ratio':>7s}{'CPU (s)':>9s}"
          f"{'RTF(CPU)':>9s}{'to 1 px':>9s}")
    for r, o in out.items():
        for m in ("projected", "rendered"):
            w, c = o["wall_s_median"][m], o["cpu_s_median"][m]
            name = f"{m} ({r} process)" if m == "projected" else f"rendered, {r}"
            t = o["time_to_converge_s"][m]
            print(f"{name:22s}{w:9.2f}{args.duration / w:7.2f}"
                  f"{w / o['wall_s_median']['projected']:7.2f}{c:9.2f}"
                  f"{args.duration / c:9.2f}{'-' if t is None else f'{t:.2f} s':>9s}")
    for r, o in out.items():
        print(f"{r}: {o['renderer']}")
        print(f"  per frame (median of {o['frames']}): render colour (the loop) "
              f"{o['render_ms_median']:.1f} ms wall / {o['render_cpu_ms_median']:.1f} ms CPU "
              f"(mean {o['render_cpu_ms_mean']:.1f}), the depth pass it skips "
              f"{o['depth_pass_cpu_ms_mean']:.1f} ms CPU (mean); "
              f"detect colour only {o['detect_roi_cpu_ms_median']:.2f} ms CPU with regions "
              f"(p95 {o['detect_roi_cpu_ms_p95']:.2f}; goal <= 2), "
              f"{o['detect_full_cpu_ms_median']:.2f} ms full frame (ratio "
              f"{o['detect_roi_cpu_ms_median'] / o['detect_full_cpu_ms_median']:.2f}), "
              f"{o['detect_with_depth_cpu_ms_median']:.2f} ms full frame with the depth "
              f"image (CPU of this thread; of the process: "
              f"{o['detect_roi_process_cpu_ms_median']:.2f} / "
              f"{o['detect_full_process_cpu_ms_median']:.2f} ms); "
              f"{o['full_frame_searches_after_the_first']} full-frame mark "
              f"searches after the first frame")
        z = o["depth_from_size_rel_error"]
        print(f"  depths from the marks' size (colour only): mean {100 * z['mean']:.2f} %, "
              f"max {100 * z['max']:.2f} % off")
        print(f"  detection along the trajectory: RMS {o['detection_rms_px']:.3f} px, max "
              f"{o['detection_max_px']:.3f} px (goals 0.1 / 0.3), "
              f"{o['hidden_mark_frames']} hidden mark-frames")
    if "gl" in out and "vtk" in out:
        a, b = (np.array(out[r]["uv_rerendered"], float) for r in ("gl", "vtk"))
        k = min(len(a), len(b))
        d = np.linalg.norm(a[:k] - b[:k], axis=2)
        d = d[np.isfinite(d)]
        print(f"gl vs vtk detections on the same {k} frames: RMS {rms(d):.3f} px, max "
              f"{d.max():.3f} px")
        for o in out.values():
            o.pop("uv_rerendered")
        out["gl_vs_vtk_px"] = {"rms": rms(d), "max": float(d.max()), "frames": k}
    else:
        for o in out.values():
            o.pop("uv_rerendered")
    if args.json:
        out["load_average"] = load
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
