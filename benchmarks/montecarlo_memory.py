"""Peak memory of a long Monte Carlo run: the driver and its workers, sampled from /proc.

    python benchmarks/montecarlo_memory.py [--trials 10000] [--workers 2] [-- extra args]

Runs `run.py montecarlo --kinematic --trials N --workers K --quiet` in a subprocess and
samples the RSS of the driver and of every descendant (pool workers) every 0.5 s. The
driver keeps one small row per finished trial (no per-frame logs), so its RSS grows by a
few kB per trial; the workers' RSS is flat.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def descendants(root: int) -> set[int]:
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
    out, frontier = set(), {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - out
        out |= frontier
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=10_000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("extra", nargs="*", help="more montecarlo arguments (after --)")
    args = p.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="mc_memory_"))
    cmd = [sys.executable, str(ROOT / "run.py"), "montecarlo", "--kinematic", "--trials",
           str(args.trials), "--workers", str(args.workers), "--quiet", "--out", str(out),
           *args.extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    peak_driver = peak_worker = peak_total = 0
    samples = []  # (seconds, trials done, driver RSS kB)
    while proc.poll() is None:
        kids = descendants(proc.pid)
        d = rss_kb(proc.pid)
        w = [rss_kb(k) for k in kids]
        peak_driver = max(peak_driver, d)
        peak_worker = max([peak_worker, *w])
        peak_total = max(peak_total, d + sum(w))
        stream = out / "trials.jsonl"
        done = stream.read_bytes().count(b"\n") if stream.is_file() else 0
        samples.append((time.perf_counter() - t0, done, d))
        time.sleep(0.5)
    text = proc.stdout.read() if proc.stdout else ""
    wall = time.perf_counter() - t0
    print(text.strip().splitlines()[-4:] and "\n".join(text.strip().splitlines()[-4:]))
    print(f"\n{args.trials} kinematic-loop trials, {args.workers} workers, {wall:.0f} s "
          f"({args.trials / wall:.1f} trials/s), exit code {proc.returncode}")
    print(f"peak RSS: driver {peak_driver / 1024:.0f} MB, largest worker "
          f"{peak_worker / 1024:.0f} MB, whole tree {peak_total / 1024:.0f} MB")
    for frac in (0.1, 0.5, 0.9):
        s = [x for x in samples if x[1] >= frac * args.trials]
        if s:
            print(f"  driver RSS after {s[0][1]} trials: {s[0][2] / 1024:.0f} MB")
    print(f"outputs in {out}/")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
