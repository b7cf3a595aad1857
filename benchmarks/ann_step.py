#!/usr/bin/env python3
"""Per-step compute time: the network vs the analytic law (one sample and a batch of 1000).

    python benchmarks/ann_step.py [--checkpoint controllers/ann/default.pt] [--repeats 30]

Medians of repeated timings (us). The analytic core is J_C from the plant + pinv of the
16 x 6 interaction matrix + a 6 x 6 solve; the network core is one forward pass. The full law
steps include input assembly, limit shaping and diagnostics. `step_time_by_phase` times the
network's and the teacher's full step in alternation on the same frames of a teacher rollout,
per teacher phase, in process CPU time, and gives the median ratio network / teacher (the
figure to read on a shared machine). Uses experiments.compare.time_laws.
"""

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MPLBACKEND", "Agg")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    root = Path(__file__).resolve().parent.parent
    p.add_argument("--checkpoint", default=str(root / "controllers/ann/default.pt"))
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--batch", type=int, default=1000)
    args = p.parse_args()
    from controllers.ann.checkpoint import load_checkpoint
    from experiments.compare import time_laws
    from simulation.scenario import load_scenario

    _, meta = load_checkpoint(args.checkpoint)
    base = load_scenario(meta["provenance"]["config"]["scenario"])
    t = time_laws(args.checkpoint, base, meta["teacher"], args.batch, args.repeats)
    t["load_average"] = os.getloadavg()
    print(json.dumps(t, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
