"""Throughput and per-job overhead of the executor (experiments.parallel), local vs Ray.

    python benchmarks/parallel.py [--trials N] [--kinematic-trials M] [--repeats R]

For Drake-loop and kinematic-loop Monte Carlo trials (the real `run_trial` jobs), on the
local pool and on a local Ray, with 1 and 2 workers: trials per second, and the overhead
per job as a ratio to the job's own time,

    overhead per job = (wall x workers - sum of the jobs' own times) / jobs,

the jobs' own times measured inside the worker. Ray is measured warm (its workers already
started and imported by a first run, as on a long-lived cluster), and so is the local pool,
which `experiments.parallel` keeps between runs of the same size. Also: pool start-up with
forkserver vs spawn, the driver's own cost per result (tiny jobs), and the scaling projected
to 100 cores from those measured numbers. Repeats give medians; the machine is shared, so the ratios
(measured in the same run) are the figures to trust.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import parallel  # noqa: E402


def trial_jobs(n: int, kinematic: bool, offset: int = 0) -> list:
    from experiments.montecarlo.cli import make_configs, parse_args
    from experiments.montecarlo.trials import Job
    from experiments.sampling import MONTECARLO_RANGES

    cfg = make_configs(parse_args(["--kinematic"] if kinematic else []))[0]
    return [Job(0, "ibvs", offset + i, cfg, MONTECARLO_RANGES, 0, 0.2, kinematic) for i in range(n)]


def measure(fn, jobs, backend: str, workers: int) -> dict:
    t0 = time.perf_counter()
    outs = list(parallel.run(fn, jobs, backend=backend, workers=workers, progress=False))
    wall = time.perf_counter() - t0
    assert all(o.ok for o in outs), [o.error for o in outs if not o.ok][:1]
    own = [o.wall_time_s for o in outs]
    over = (wall * min(workers, len(jobs)) - sum(own)) / len(jobs)
    return {"wall": wall, "rate": len(jobs) / wall, "job": statistics.median(own),
            "overhead": over, "ratio": over / statistics.median(own)}


def start_up(method: str, workers: int) -> float:
    """Seconds from nothing to `workers` results of a job that imports Drake."""
    from experiments.montecarlo.judge import _kinematics  # noqa: F401 - warm the driver

    saved = parallel.START_METHOD
    parallel.START_METHOD = method
    parallel.close_pool()  # measure a pool started from nothing
    try:
        t0 = time.perf_counter()
        list(parallel.run(_import_drake, list(range(workers)), workers=workers,
                          progress=False))
        return time.perf_counter() - t0
    finally:
        parallel.close_pool()
        parallel.START_METHOD = saved


def _import_drake(_: int) -> int:
    from experiments.montecarlo.judge import _kinematics

    _kinematics()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=24, help="Drake-loop trials per measurement")
    p.add_argument("--kinematic-trials", type=int, default=60)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    from experiments.montecarlo.judge import run_trial

    print("pool start-up (2 workers, each imports Drake and builds PumaKinematics), median of "
          f"{args.repeats}:")
    for m in ("forkserver", "spawn"):
        print(f"  {m:10s} {statistics.median(start_up(m, 2) for _ in range(args.repeats)):.2f} s")
    ray = parallel.ensure_ray("local", num_cpus=2)
    t = time.perf_counter()
    list(parallel.run(run_trial, trial_jobs(4, False), backend="ray", workers=2,
                      progress=False))  # Ray warm-up: workers started, Drake imported
    print(f"ray warm-up (workers start, import Drake): {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    list(parallel.run(run_trial, trial_jobs(4, False), backend="local", workers=2,
                      progress=False))  # the local pool is kept between runs, like Ray's
    print(f"local pool warm-up (workers start, import Drake): {time.perf_counter() - t:.1f} s")
    rows = []
    for loop, n, kin in (("drake", args.trials, False), ("kinematic", args.kinematic_trials,
                                                         True)):
        for backend in ("local", "ray"):
            for w in (1, 2):
                res = [measure(run_trial, trial_jobs(n, kin, 1000 * r), backend, w)
                       for r in range(args.repeats)]
                med = {k: statistics.median(x[k] for x in res) for k in res[0]}
                rows.append((loop, backend, w, med))
                print(f"  {loop:9s} {backend:5s} w={w}: {med['rate']:.2f} trials/s, job "
                      f"{med['job'] * 1e3:.0f} ms, overhead {med['overhead'] * 1e3:.1f} ms "
                      f"= {med['ratio']:.1%}", flush=True)
    from experiments.parallel import ProbeJob, probe

    tiny = [ProbeJob(i, n=10) for i in range(400)]
    d_ray = measure(probe, tiny, "ray", 2)["wall"] / len(tiny)
    d_loc = measure(probe, tiny, "local", 2)["wall"] / len(tiny)
    ray.shutdown()

    print("\n| loop | backend | workers | trials/s | job (median) | overhead/job | overhead "
          "ratio |")
    print("|---|---|---|---|---|---|---|")
    for loop, backend, w, m in rows:
        print(f"| {loop} | {backend} | {w} | {m['rate']:.2f} | {m['job'] * 1e3:.0f} ms | "
              f"{m['overhead'] * 1e3:.1f} ms | {m['ratio']:.1%} |")
    print(f"\ndriver cost per result (400 tiny jobs, 2 workers): ray {d_ray * 1e3:.2f} ms, "
          f"local pool {d_loc * 1e3:.2f} ms")
    print("\nprojected to 100 cores (Ray), from the measured numbers:")
    print("  rate(n) = min(n / (job + overhead), 1 / driver cost)")
    for loop, backend, w, m in rows:
        if backend != "ray" or w != 2:
            continue
        per = m["job"] + max(m["overhead"], 0.0)
        cap = 1.0 / d_ray
        r100 = min(100 / per, cap)
        print(f"  {loop:9s}: job {m['job'] * 1e3:.0f} ms + overhead "
              f"{max(m['overhead'], 0) * 1e3:.1f} ms -> {100 / per:.0f} trials/s on 100 "
              f"cores; driver cap {cap:.0f}/s -> {r100:.0f} trials/s = "
              f"{r100 * m['job']:.0f}x one core; 10^5 trials in {1e5 / r100 / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
