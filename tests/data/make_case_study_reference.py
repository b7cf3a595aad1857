"""Write tests/data/case_study_reference.npz: the case study's joint trajectories.

Run once, from the code before a refactor, to freeze what the refactor must reproduce
(tests/test_case_study_reference.py compares against it to 1e-9 rad):

    python tests/data/make_case_study_reference.py

Stored per controller (ibvs, rives): the Drake loop's q (K, 6) rad as logged and its
camera-rate commands (F, 6) rad/s; the kinematic fast path's q (F, 6) rad, noiseless and
with 0.5 px pixel noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from models.kinematics import PumaKinematics
from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario
from simulation.simulate import simulate_task

OUT = Path(__file__).resolve().parent / "case_study_reference.npz"
SCENARIOS = {"ibvs": "case_study", "rives": "rives"}
STATE_STRIDE = 1  # every logged state sample
NOISY = ["faults.pixel_noise_px=0.5"]


def reference() -> dict[str, np.ndarray]:
    """The arrays the .npz holds, computed by the current code."""
    kin = PumaKinematics()
    out: dict[str, np.ndarray] = {}
    for name, scenario in SCENARIOS.items():
        s = load_scenario(scenario)
        task = resolve_task(s, kin)
        run = simulate_task(task, make_law(s, task, kin), kinematics=kin)
        out[f"{name}_drake_q"] = run.logs["state"][::STATE_STRIDE, :6]
        out[f"{name}_drake_command"] = run.logs["command"]
        out[f"{name}_kinematic_q"] = rollout(task, make_law(s, task, kin), kin).q
        s = load_scenario(scenario, NOISY)
        task = resolve_task(s, kin)
        out[f"{name}_kinematic_noisy_q"] = rollout(task, make_law(s, task, kin), kin).q
    return out


if __name__ == "__main__":
    data = reference()
    np.savez_compressed(OUT, **data)
    for k, v in data.items():
        print(k, v.shape)
    print(OUT, OUT.stat().st_size, "bytes")
