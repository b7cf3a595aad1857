"""Benchmark: vision.estimate_fundamental vs OpenCV's findFundamentalMat(FM_8POINT).

    python benchmarks/epipolar.py [--pairs 1000] [--seed 0] [--repeats 5]

Random view pairs of a 640x480 camera (f = 800 px) looking at points in a 1 m box 2-5 m away,
with a real baseline; 8 and 30 correspondences with 0.5 px Gaussian noise. Accuracy is the
median symmetric epipolar distance (px) of 30 held-out noiseless correspondences per pair.
Timing is the median over repeats of the per-estimate time of a Python loop of single calls
(ours and OpenCV's) and of one estimate_fundamental_batch call over all pairs.
Targets: accuracy within 1% of OpenCV; batch per-estimate time below OpenCV's per call;
one estimate_fundamental call with its diagnostics (singular values, degeneracy, Sampson
residual, degenerate flag) within 2x OpenCV's per-call time, for 8 and for 30 points
(issue 12). Times are CPU seconds of this process (time.process_time): on a shared machine
they track the unloaded time better than the wall clock; ours and OpenCV's loops alternate.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vision import (  # noqa: E402
    PinholeCamera,
    estimate_fundamental,
    estimate_fundamental_batch,
    invert_pose,
    make_pose,
    symmetric_epipolar_distance,
    transform_points,
)

NOISE_PX = 0.5
N_TEST = 30


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _look_at(p_WC: np.ndarray, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    z = (target - p_WC) / np.linalg.norm(target - p_WC)
    x = np.cross(_unit(rng), z)
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, np.cross(z, x), z]), p_WC)


def make_pairs(rng: np.random.Generator, cam: PinholeCamera, pairs: int, n: int):
    """Noisy fitting points (B, n, 2) x 2 and noiseless held-out points (B, N_TEST, 2) x 2."""
    fit1, fit2, test1, test2 = [], [], [], []
    while len(fit1) < pairs:
        target = 0.1 * rng.normal(size=3)
        c1, c2 = rng.uniform(2, 5) * _unit(rng), rng.uniform(2, 5) * _unit(rng)
        if np.linalg.norm(c1 - c2) < 0.3 or np.dot(c1, c2) < 0.2 * np.linalg.norm(c1) ** 2:
            continue
        X1, X2 = _look_at(c1, target, rng), _look_at(c2, target, rng)
        p = target + rng.uniform(-0.5, 0.5, size=(n + N_TEST, 3))
        uv1, Z1 = cam.project(transform_points(invert_pose(X1), p))
        uv2, Z2 = cam.project(transform_points(invert_pose(X2), p))
        if not (np.all(cam.visible(uv1, Z1)) and np.all(cam.visible(uv2, Z2))):
            continue
        fit1.append(uv1[:n] + rng.normal(0, NOISE_PX, (n, 2)))
        fit2.append(uv2[:n] + rng.normal(0, NOISE_PX, (n, 2)))
        test1.append(uv1[n:])
        test2.append(uv2[n:])
    return tuple(np.ascontiguousarray(np.array(a)) for a in (fit1, fit2, test1, test2))


def _per_estimate(fn, count: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append((time.process_time() - t0) / count)
    return float(np.median(times))


def _alternating(fns, count: int, repeats: int) -> list[float]:
    """Per-estimate medians of several loops, run in turn `repeats` times (same load)."""
    times = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.process_time()
            fn()
            times[i].append((time.process_time() - t0) / count)
    return [float(np.median(t)) for t in times]


def run(pairs: int, seed: int, repeats: int) -> list[dict]:
    cam = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    rows = []
    for n in (8, 30):
        rng = np.random.default_rng([seed, n])
        f1, f2, t1, t2 = make_pairs(rng, cam, pairs, n)
        ours = [
            estimate_fundamental(a, b, raise_on_degenerate=False)
            for a, b in zip(f1, f2, strict=True)
        ]
        cvs = [cv2.findFundamentalMat(a, b, cv2.FM_8POINT)[0] for a, b in zip(f1, f2, strict=True)]
        ok = [i for i, F in enumerate(cvs) if F is not None and F.shape == (3, 3)]
        d_ours = np.concatenate([symmetric_epipolar_distance(ours[i].F, t1[i], t2[i]) for i in ok])
        d_cv = np.concatenate([symmetric_epipolar_distance(cvs[i], t1[i], t2[i]) for i in ok])
        F_b, _, _ = estimate_fundamental_batch(f1, f2)
        d_batch = np.concatenate([symmetric_epipolar_distance(F_b[i], t1[i], t2[i]) for i in ok])

        def loop_ours(f1=f1, f2=f2):
            for a, b in zip(f1, f2, strict=True):
                estimate_fundamental(a, b, raise_on_degenerate=False)

        def loop_cv(f1=f1, f2=f2):
            for a, b in zip(f1, f2, strict=True):
                cv2.findFundamentalMat(a, b, cv2.FM_8POINT)

        def batch(f1=f1, f2=f2):
            estimate_fundamental_batch(f1, f2)

        batch()  # warm-up
        t_ours, t_cv = _alternating([loop_ours, loop_cv], pairs, repeats)
        t_batch = _per_estimate(batch, pairs, max(repeats, 7))
        rows.append(
            dict(
                n=n,
                sed_ours=float(np.median(d_ours)),
                sed_cv=float(np.median(d_cv)),
                sed_batch=float(np.median(d_batch)),
                t_ours=t_ours,
                t_cv=t_cv,
                t_batch=t_batch,
                cv_failures=pairs - len(ok),
                flagged=sum(e.degenerate for e in ours),
            )
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    rows = run(args.pairs, args.seed, args.repeats)
    print(
        f"normalized 8-point, {args.pairs} view pairs, {NOISE_PX} px noise, seed {args.seed}; "
        f"SED = median symmetric epipolar distance of {N_TEST} held-out points (px); "
        "times per estimate (us), medians of repeats"
    )
    head = (
        f"{'N':>3} | {'SED ours':>9} {'SED cv':>9} {'ratio':>7} | {'ours 1x':>8} {'cv 1x':>7} "
        f"{'ratio':>6} | {'ours batch':>10} {'batch/cv':>8} | {'cv fail':>7} {'flagged':>7}"
    )
    print(head)
    print("-" * len(head))
    ok = True
    for r in rows:
        acc = r["sed_ours"] / r["sed_cv"]
        speed = r["t_batch"] / r["t_cv"]
        ok &= abs(acc - 1.0) <= 0.01 and speed < 1.0
        print(
            f"{r['n']:>3} | {r['sed_ours']:>9.4f} {r['sed_cv']:>9.4f} {acc:>7.4f} | "
            f"{r['t_ours'] * 1e6:>8.1f} {r['t_cv'] * 1e6:>7.1f} {r['t_ours'] / r['t_cv']:>6.2f} | "
            f"{r['t_batch'] * 1e6:>10.2f} {speed:>8.2f} | {r['cv_failures']:>7d} {r['flagged']:>7d}"
        )
    for r in rows:
        print(f"N={r['n']}: batch SED {r['sed_batch']:.4f} px (single {r['sed_ours']:.4f})")
    verdict = "met" if ok else "NOT met"
    print(f"targets (accuracy within 1%, batch faster than OpenCV per call): {verdict}")
    for r in rows:
        ratio = r["t_ours"] / r["t_cv"]
        print(f"N={r['n']}: one call with diagnostics / OpenCV = {ratio:.2f} (target <= 2): "
              f"{'met' if ratio <= 2.0 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
