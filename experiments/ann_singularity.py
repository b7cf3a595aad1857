"""The `wrist_singularity` scenario with the neural servos against DLS IBVS (issue 9).

    python -m experiments.ann_singularity [--out docs/results/wrist_singularity_ann.json]

The chapter says the network avoids the inverse Jacobian "even at singular Jacobian
postures". The scenario starts next to the PUMA's wrist singularity (q5 ~ 0). Each law runs
in the Drake loop (simulation.simulate.simulate_task); reported: status, final error, time
to converge, the smallest |q5| and smallest singular value of J_C(q) along the run (from the
state log), the largest joint rate, and the fault flags.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from common.io import atomic_write_text

PROJECT_ROOT = Path(__file__).resolve().parent.parent
LAWS = {
    "ibvs (DLS)": {"controller.name": "ibvs"},
    "rives": {"controller.name": "rives"},
    "ann (default.pt, RIVES-taught)": {"controller.name": "ann",
                                       "controller.ann.checkpoint":
                                           "controllers/ann/default.pt"},
    "ann (ibvs_taught.pt)": {"controller.name": "ann",
                             "controller.ann.checkpoint": "controllers/ann/ibvs_taught.pt"},
}


def run_one(overrides: dict) -> dict:
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task
    from simulation.scenario import load_scenario
    from simulation.simulate import simulate_task

    kin = PumaKinematics()
    s = load_scenario("wrist_singularity")
    ctl = s.controller
    if "controller.ann.checkpoint" in overrides:
        ctl = dataclasses.replace(ctl, ann=dataclasses.replace(
            ctl.ann, checkpoint=overrides["controller.ann.checkpoint"]))
    s = dataclasses.replace(s, controller=dataclasses.replace(
        ctl, name=overrides["controller.name"]))
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    r = simulate_task(task, law, kinematics=kin)
    q = r.logs["state"][:, :6]
    sig = np.array([np.linalg.svd(kin.J_C(qi), compute_uv=False)[-1] for qi in q[::4]])
    qd = r.logs["state"][:, 6:12]
    m = r.metrics
    return {"status": m["status"], "converged": bool(m["converged"]),
            "final_feature_error_px": float(m["final_feature_error_px"]),
            "time_to_converge_s": m["time_to_converge_s"],
            "min_abs_q5_rad": float(np.min(np.abs(q[:, 4]))),
            "min_sigma_J_C": float(sig.min()),
            "max_joint_rate_rad_s": float(np.max(np.abs(qd))),
            "faults": sorted(m["faults"])}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.ann_singularity")
    p.add_argument("--out", default=str(PROJECT_ROOT / "docs/results/wrist_singularity_ann.json"))
    args = p.parse_args(argv)
    out = {name: run_one(o) for name, o in LAWS.items()}
    for name, v in out.items():
        print(f"{name:32s} {v['status']:14s} final {v['final_feature_error_px']:.3g} px, "
              f"t_conv {v['time_to_converge_s']}, min |q5| {v['min_abs_q5_rad']:.3f} rad, "
              f"min sigma(J_C) {v['min_sigma_J_C']:.4f}, max |qdot| "
              f"{v['max_joint_rate_rad_s']:.2f} rad/s, faults {', '.join(v['faults']) or '-'}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(out, indent=2) + "\n")  # (no half-written file)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
