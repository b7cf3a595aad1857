"""Benchmark: the per-frame depth estimate (sensing.depth: estimated) along a servo run.

    python benchmarks/depth_estimate.py [--repeats 5] [--noise 0.5] [--controller ibvs] [--seed 0]

The frames are those of the case study's kinematic run (the controller's delivered uv and
visibility, with `--noise` px of pixel noise drawn from the scenario seed `--seed`),
replayed in order so each estimate is warm-started from the previous one, as in the loop.
Per frame, three things are timed as CPU time of this process (time.process_time,
alternating, median over repeats):

  ours      vision.depth_source.sense_depth (PnP on the 8 marks warm-started + the depths)
  opencv    cv2.solvePnP(SOLVEPNP_ITERATIVE, useExtrinsicGuess) from the same warm start
            plus the depths (a peer; OpenCV is a benchmark dependency only)
  epipolar  vision.epipolar_estimate.estimate_epipolar_unchecked, the F estimate every
            frame already pays (the baseline the ratio is quoted against)

Target (issue 21): <= 60 us per frame on an idle core. On a shared machine read the ratios:
ours / epipolar and ours / opencv are measured in the same run under the same load. The
accuracy line compares our depths with OpenCV's and with the truth.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.kinematics import PumaKinematics  # noqa: E402
from simulation.build import make_law, resolve_task  # noqa: E402
from simulation.kinematic_loop import rollout  # noqa: E402
from simulation.scenario import load_scenario  # noqa: E402
from vision.depth_source import DepthSourceConfig, initial_pose_memory, sense_depth  # noqa: E402
from vision.epipolar_estimate import estimate_epipolar_unchecked  # noqa: E402


def frames(noise: float, controller: str, seed: int = 0):
    kin = PumaKinematics()
    s = load_scenario("case_study", [f"controller.name={controller}",
                                     f"faults.pixel_noise_px={noise}", f"seed={seed}"])
    task = resolve_task(s, kin)
    r = rollout(task, make_law(s, task, kin), kin)
    return task, r.uv, r.Z, r.visible


def time_ours(cfg, uv, vis) -> tuple[float, np.ndarray]:
    mem = initial_pose_memory()
    sense_depth(cfg, uv[0], uv[0][:, 0], vis[0], mem)  # frame 0 from the DLT (not timed)
    _, mem, _ = sense_depth(cfg, uv[0], uv[0][:, 0], vis[0], mem)
    Z = np.empty((len(uv), uv.shape[1]))
    t0 = time.process_time()
    for k in range(len(uv)):
        Z[k], mem, _ = sense_depth(cfg, uv[k], Z[k], vis[k], mem)
    return (time.process_time() - t0) / len(uv), Z


def time_opencv(task, cam, uv, vis) -> tuple[float, np.ndarray]:
    p = task.p_TM
    K = cam.K
    ok, rvec, tvec = cv2.solvePnP(p, uv[0], K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    Z = np.empty((len(uv), uv.shape[1]))
    t0 = time.process_time()
    for k in range(len(uv)):
        m = vis[k]
        ok, rvec, tvec = cv2.solvePnP(p[m], uv[k][m], K, None, rvec, tvec, True,
                                      cv2.SOLVEPNP_ITERATIVE)
        R = cv2.Rodrigues(rvec)[0]
        Z[k] = p @ R[2] + tvec[2, 0]
    return (time.process_time() - t0) / len(uv), Z


def time_epipolar(task, uv, vis) -> float:
    t0 = time.process_time()
    for k in range(len(uv)):
        estimate_epipolar_unchecked(uv[k], task.uv_desired, vis[k])
    return (time.process_time() - t0) / len(uv)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, choices=range(1, 101), metavar="1..100")
    ap.add_argument("--noise", type=float, default=0.5)
    ap.add_argument("--controller", default="ibvs", choices=("ibvs", "rives"))
    ap.add_argument("--seed", type=int, default=0, choices=range(0, 1000), metavar="0..999",
                    help="the scenario seed (the pixel noise's stream)")
    args = ap.parse_args(argv)
    if not 0.0 <= args.noise <= 10.0:
        ap.error(f"--noise must be in [0, 10] px, got {args.noise}")
    task, uv, Z_true, vis = frames(args.noise, args.controller, args.seed)
    cam = task.believed_camera()
    cfg = DepthSourceConfig("estimated", 0.0, task.Z_desired, task.p_TM, cam)
    ours, cv, epi = [], [], []
    for _ in range(args.repeats):
        t, Z_ours = time_ours(cfg, uv, vis)
        ours.append(t)
        t, Z_cv = time_opencv(task, cam, uv, vis)
        cv.append(t)
        epi.append(time_epipolar(task, uv, vis))
    o, c, e = (1e6 * float(np.median(x)) for x in (ours, cv, epi))
    rel = np.abs(Z_ours - Z_true) / Z_true
    print(f"{len(uv)} frames of the case study ({args.controller}, {args.noise} px noise, "
          f"seed {args.seed}), "
          f"{args.repeats} repeats, CPU time per frame (median):")
    print(f"  ours (sense_depth, estimated)  {o:8.1f} us")
    print(f"  OpenCV solvePnP (guess)        {c:8.1f} us   ours / OpenCV   {o / c:.2f}")
    print(f"  F estimate (every frame)       {e:8.1f} us   ours / F        {o / e:.2f}")
    print(f"  target <= 60 us: {'met' if o <= 60 else 'NOT met'} on this run's load")
    print(f"depth: ours vs OpenCV max |dZ| {np.abs(Z_ours - Z_cv).max():.2e} m; vs truth "
          f"median {100 * np.median(rel):.3f} %, p95 {100 * np.percentile(rel, 95):.3f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
