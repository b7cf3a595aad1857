"""Known answers for what simulation/'s held-out mutation sample (seed 4) found untested.

- an override's error keeps the reason and names the --set item, for a key that expands
  (`torque_control.kp/kd`), a top-level key and a list-typed key given a scalar;
- a mapping given to --set merges into a nested section (the file's other sub-keys stay);
- the kinematic rollout skips the F estimate when told to (`epipolar=False`);
- an error below the threshold from the first sample has converged at the first time;
- the kinematic path's frame k sees a moving target at time k T;
- the Drake loop logs the state at T / 4.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.metrics import time_to_converge
from simulation.scenario import ScenarioError, load_scenario
from simulation.servo import build_servo_diagram
from simulation.simulate import collect_logs
from simulation.task import sense, start_sensing
from vision.marks import observe_marks


@pytest.mark.parametrize("item, key, reason", [
    ("faults.image_noise_std=101", "faults.image_noise_std", "must be in [0, 100]"),
    ("faults.pixel_noise_px=101", "faults.pixel_noise_px", "must be <= 100 px"),
    ("task.initial_joint_offset=[0.0, 0.0]", "task.initial_joint_offset",
     "must have 6 entries (rad)"),
    ("controller.rives.gain=0", "controller.rives.gain", "must be in (0, "),
    ("controller.pbvs.pose=magic", "controller.pbvs.pose", "must be one of"),
    ("torque_control.kd=-1", "torque_control.kp/kd", "must be positive"),
    ("torque_control.kp=-1", "torque_control.kp/kd", "must be positive"),
    ("seed=-1", "seed", "must be in [0, 2^32)"),
])
def test_an_override_error_names_the_set_item_the_key_and_the_reason(item, key, reason):
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", [item])
    msg = str(e.value)
    assert msg.startswith(f"--set {item!r}: '{key}' "), msg
    assert reason in msg and e.value.key == key
    assert reason in e.value.detail  # the reason travels with the error, not only its text


def test_a_scalar_for_a_list_key_names_the_key():
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", ["task.desired_q=3"])
    assert e.value.key == "task.desired_q" and e.value.detail == "must be a list"
    assert "--set 'task.desired_q=3'" in str(e.value) and "must be a list of float" in str(e.value)


def test_a_mapping_override_merges_into_a_nested_section(tmp_path):
    path = tmp_path / "nested.yaml"
    path.write_text("controller:\n  name: rives\n  rives:\n    gain: 2.0\n    variant: egt\n")
    s = load_scenario(str(path), ["controller={rives: {gain: 3.0}}"])
    assert s.controller.rives.gain == 3.0
    assert s.controller.rives.variant == "egt"  # the file's other sub-key stays
    assert s.controller.name == "rives"


def test_a_rollout_told_to_skip_the_epipolar_estimate_has_no_f(kin):
    s = load_scenario("case_study")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    seen: dict[bool, list] = {True: [], False: []}
    for epipolar in (True, False):
        rollout(task, law, kin, steps=3, epipolar=epipolar,
                on_frame=lambda k, obs, cmd, e=epipolar: seen[e].append(obs))
    assert all(o.F is None and not o.epipolar_valid for o in seen[False])
    assert all(o.F is not None and o.epipolar_valid for o in seen[True])


def test_an_error_below_the_threshold_throughout_converged_at_the_first_time():
    t = np.array([0.5, 0.6, 0.7])
    assert time_to_converge(t, np.array([0.1, 0.2, 0.1]), 1.0) == 0.5
    assert time_to_converge(t, np.array([2.0, 0.2, 0.1]), 1.0) == 0.6
    assert time_to_converge(t, np.array([0.1, 0.2, 3.0]), 1.0) is None


def test_the_kinematic_frame_k_sees_a_moving_target_at_time_k_t(kin):
    s = load_scenario("case_study", ["target.motion=circular", "target.radius_m=0.05"])
    task = resolve_task(s, kin)
    state = start_sensing(task, kin, task.q0)
    for k in (1, 2, 7):
        uv, Z, vis = sense(task, kin, task.q0, k, state)
        ref_uv, ref_Z, ref_vis = observe_marks(task.camera, kin.X_WC(task.q0),
                                               task.X_WT(k * task.period_s), task.p_TM)
        np.testing.assert_allclose(uv, ref_uv, rtol=0, atol=1e-9)
        np.testing.assert_allclose(Z, ref_Z, rtol=0, atol=1e-12)
    # and the target did move between the frames checked
    assert np.abs(task.X_WT(7 * task.period_s)[:3, 3] - task.X_WT(task.period_s)[:3, 3]).max() \
        > 1e-3


def test_the_drake_loop_logs_the_state_at_a_quarter_frame(kin):
    s = load_scenario("case_study", ["duration_s=0.2"])
    task = resolve_task(s, kin)
    servo = build_servo_diagram(task, make_law(s, task, kin))
    sim = Simulator(servo.diagram)
    servo.set_initial_conditions(sim.get_mutable_context(), task.q0)
    sim.AdvanceTo(0.2)
    logs = collect_logs(servo, sim.get_context())
    dt = np.diff(logs["state_t"])
    np.testing.assert_allclose(dt, task.period_s / 4, rtol=0, atol=1e-9)
    assert len(logs["state_t"]) >= 0.2 / (task.period_s / 4)
