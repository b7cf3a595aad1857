"""Every fault key x every controller: turning the fault on changes that controller's
commands (issue 21, item 1). The faults act once, in the sensing path or on the plant, so no
law can be blind to one (the network was, to the depth error, when it was a per-law
parameter).

The controllers are simulation.scenario.CONTROLLERS (a law registered later joins the
matrix), the network with each shipped checkpoint. The fault keys are FaultParams' fields:
a new key without an entry in FAULT_ON fails test_every_fault_key_is_in_the_matrix.
Sensing faults run the kinematic path (the same sensing functions as the Drake loop,
tests/test_fault_wiring.py), the torque limit the Drake loop, the image faults the Drake
loop with the rendered camera.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import CONTROLLERS, FaultParams, ScenarioError, load_scenario
from simulation.simulate import simulate_task

# fault key -> (its "on" value, where it is exercised)
FAULT_ON = {
    "pixel_noise_px": ("0.5", "kinematic"),
    "latency_frames": ("1", "kinematic"),
    "dropout": ("0.3", "kinematic"),
    "intrinsics_error": ("[0.05, -0.03, 0.02, 0.01]", "kinematic"),
    "depth_error": ("0.3", "kinematic"),
    "torque_limit_scale": ("0.15", "drake"),
    "image_noise_std": ("10", "rendered"),
    "image_blur_px": ("1.5", "rendered"),
    "image_lighting_change": ("-0.4", "rendered"),
}
LAWS = {name: [f"controller.name={name}"] for name in CONTROLLERS if name != "ann"}
LAWS["ann"] = ["controller.name=ann"]
LAWS["ann_ibvs"] = ["controller.name=ann",
                    "controller.ann.checkpoint=controllers/ann/ibvs_taught.pt"]
# (law, fault) pairs that cannot apply: PBVS estimates its pose from the pixels, never
# reading the received depths.
REFUSED = {("pbvs", "depth_error")}
KINEMATIC_FRAMES = 80  # past RIVES's phase switch (~45 frames), where depth enters its law
DRAKE_S = {"drake": 0.3, "rendered": 0.1}


def test_every_fault_key_is_in_the_matrix():
    assert set(FAULT_ON) == {f.name for f in dataclasses.fields(FaultParams)}
    assert set(CONTROLLERS) <= set(LAWS)


def _commands(law_overrides, fault_overrides, where, kin) -> np.ndarray:
    extra = ["camera.model=rendered"] if where == "rendered" else []
    s = load_scenario("case_study", [*law_overrides, *extra, *fault_overrides, "seed=3"])
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    if where == "kinematic":
        return rollout(task, law, kin, steps=KINEMATIC_FRAMES).qdot
    task.duration_s = DRAKE_S[where]
    return simulate_task(task, law, kinematics=kin).logs["command"]


_BASE: dict = {}


def _baseline(law, where, kin):
    if (law, where) not in _BASE:
        _BASE[law, where] = _commands(LAWS[law], [], where, kin)
    return _BASE[law, where]


@pytest.mark.parametrize("fault", list(FAULT_ON))
@pytest.mark.parametrize("law", list(LAWS))
def test_turning_a_fault_on_changes_the_controllers_commands(law, fault, kin):
    value, where = FAULT_ON[fault]
    if (law, fault) in REFUSED:
        # A fault the law cannot feel is refused at load, by name (never silently flat).
        with pytest.raises(ScenarioError, match=f"faults.{fault}"):
            load_scenario("case_study", [*LAWS[law], f"faults.{fault}={value}"])
        return
    off = _baseline(law, where, kin)
    on = _commands(LAWS[law], [f"faults.{fault}={value}"], where, kin)
    n = min(len(on), len(off))
    assert n >= 5
    diff = np.abs(on[:n] - off[:n]).max()
    assert diff > 1e-6, f"{law}: faults.{fault}={value} left the commands unchanged ({diff:.2g})"
