#!/usr/bin/env python3
"""The rendered camera's cost and accuracy on the case study, against the projected camera.

Cost: the case study (IBVS, 5 sim s) with camera.model projected and rendered, interleaved
`--repeats` times in the same run; median wall time, real-time factor and their ratio, and
the rendered loop's per-frame render (colour + depth) and detection times.
Accuracy: along the rendered run's trajectory, detected vs analytic projection of the mark
centres (RMS, max, px) and depths; and, on the same frames re-rendered, what plain area
centroids would give, next to the analytic perspective bias of a sphere's image.

    python benchmarks/rendered_camera.py [--repeats 3] [--duration 5] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from models.kinematics import PumaKinematics
from simulation.build import make_law, resolve_task
from simulation.render_camera import MARK_RADIUS_M, StaticRenderer
from simulation.scenario import load_scenario
from simulation.simulate import simulate_task
from vision.mark_detection import DetectorParams, detect_marks, sphere_image_center
from vision.marks import observe_marks
from vision.transforms import invert_pose


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def run(model: str, duration: float, kin: PumaKinematics):
    s = load_scenario("case_study", [f"camera.model={model}", f"duration_s={duration}"])
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    t0 = time.perf_counter()
    result = simulate_task(task, law, kinematics=kin)
    return time.perf_counter() - t0, result, task


def accuracy(task, logs, kin: PumaKinematics) -> dict:
    """Detection errors along the logged trajectory; plain centroids and bias on re-renders."""
    n = task.num_points
    vis = logs["visible"].astype(bool)
    frames = len(vis)
    e = np.linalg.norm((logs["uv"] - logs["uv_projected"]).reshape(frames, n, 2), axis=2)[vis]
    dz = (logs["depth_detected"] - logs["depth_projected"])[vis]
    # Re-render every 5th frame from the logged posture; plain centroids vs the cone fit.
    step = max(1, int(round(task.period_s / np.min(np.diff(logs["state_t"])))))
    renderer = StaticRenderer(task.camera, task.p_TM, task.target_size_m)
    plain = DetectorParams(mark_radius_m=MARK_RADIUS_M, levels=(0.0,), cone_correction=False)
    e_plain, e_cone, bias = [], [], []
    for k in range(0, frames, 5):
        q = logs["state"][min(k * step, len(logs["state"]) - 1), :6]
        X_WC, X_WT = kin.X_WC(q), task.X_WT(k * task.period_s)
        rgba, depth = renderer.render(invert_pose(X_WC) @ X_WT)
        uv, _, _ = observe_marks(task.camera, X_WC, X_WT, task.p_TM)
        p_CM = (task.p_TM @ X_WT[:3, :3].T + X_WT[:3, 3] - X_WC[:3, 3]) @ X_WC[:3, :3]
        for det, out in ((detect_marks(rgba, depth, task.camera, plain), e_plain),
                         (detect_marks(rgba, depth, task.camera), e_cone)):
            out.extend(np.linalg.norm(det.uv - uv, axis=1)[det.visible])
        bias.extend(np.linalg.norm(sphere_image_center(task.camera, p, MARK_RADIUS_M) - u)
                    for p, u in zip(p_CM, uv, strict=True))
    return {
        "frames": frames, "hidden_mark_frames": int((~vis).sum()),
        "rms_px": rms(e), "max_px": float(e.max()), "depth_error_max_m": float(np.abs(dz).max()),
        "rerendered_frames": len(range(0, frames, 5)),
        "cone_fit_rms_px": rms(e_cone), "cone_fit_max_px": float(np.max(e_cone)),
        "plain_centroid_rms_px": rms(e_plain), "plain_centroid_max_px": float(np.max(e_plain)),
        "sphere_bias_rms_px": rms(bias), "sphere_bias_max_px": float(np.max(bias)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()
    kin = PumaKinematics()
    walls = {"projected": [], "rendered": []}
    render_ms, detect_ms = [], []
    results = {}
    for _ in range(args.repeats):  # interleaved, so drifts in machine load hit both alike
        for model in walls:
            wall, result, task = run(model, args.duration, kin)
            walls[model].append(wall)
            results[model] = (result, task)
            if model == "rendered":
                render_ms.extend(1e3 * np.asarray(result.servo.detector.render_times_s))
                detect_ms.extend(1e3 * np.asarray(result.servo.detector.detect_times_s))
    med = {m: float(np.median(w)) for m, w in walls.items()}
    print(f"case study (IBVS), {args.duration:.1f} sim s, camera 50 Hz 640x480, plant 1 kHz, "
          f"median of {args.repeats}")
    print(f"{'camera':12s}{'wall (s)':>10s}{'RTF':>8s}{'ratio':>8s}{'converged in':>14s}"
          f"{'final px':>10s}")
    for m in walls:
        met = results[m][0].metrics
        print(f"{m:12s}{med[m]:10.2f}{args.duration / med[m]:8.2f}"
              f"{med[m] / med['projected']:8.2f}{met['time_to_converge_s']:12.2f} s"
              f"{met['final_feature_error_px']:10.3f}")
    print(f"rendered loop per frame (median of {len(render_ms)}): render colour + depth "
          f"{np.median(render_ms):.1f} ms, detect {np.median(detect_ms):.1f} ms")
    result, task = results["rendered"]
    acc = accuracy(task, result.logs, kin)
    print(f"detection along the trajectory ({acc['frames']} frames x 8 marks, "
          f"{acc['hidden_mark_frames']} hidden): RMS {acc['rms_px']:.3f} px, "
          f"max {acc['max_px']:.3f} px (goals 0.1 / 0.3); depth error max "
          f"{1e3 * acc['depth_error_max_m']:.3f} mm")
    print(f"on {acc['rerendered_frames']} re-rendered frames: cone fit RMS "
          f"{acc['cone_fit_rms_px']:.3f} / max {acc['cone_fit_max_px']:.3f} px; plain area "
          f"centroid RMS {acc['plain_centroid_rms_px']:.3f} / max "
          f"{acc['plain_centroid_max_px']:.3f} px; perspective bias of the sphere's image "
          f"(r = {1e3 * MARK_RADIUS_M:.1f} mm) RMS {acc['sphere_bias_rms_px']:.4f} / max "
          f"{acc['sphere_bias_max_px']:.4f} px")
    if args.json:
        out = {"repeats": args.repeats, "duration_s": args.duration,
               "wall_s_median": med, "real_time_factor": {m: args.duration / w
                                                          for m, w in med.items()},
               "wall_ratio_rendered_over_projected": med["rendered"] / med["projected"],
               "render_ms_median": float(np.median(render_ms)),
               "detect_ms_median": float(np.median(detect_ms)),
               "time_to_converge_s": {m: results[m][0].metrics["time_to_converge_s"]
                                      for m in walls},
               "accuracy": acc}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
