"""Every scenario key reaches the ServoTask and the law it configures (simulation.build).

A scenario with a non-default value in each key is resolved; the task and the law must carry
exactly those values (the README: "a scenario swaps controllers by name", each key of
simulation/scenario.py configures what its comment says). Written against surviving mutants
of simulation/ (docs/mutation.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from models.target import target_marks
from simulation.build import make_law, resolve_task, start_configuration
from simulation.scenario import load_scenario
from vision.transforms import invert_pose

SETS = [
    "camera.rate_hz=25", "camera.renderer=vtk", "duration_s=3.5", "converge_px=0.7",
    "divergence_frames=13", "seed=11", "faults.pixel_noise_px=0.3", "faults.latency_frames=2",
    "faults.dropout=0.1", "faults.depth_error=0.2", "faults.torque_limit_scale=0.5",
    "faults.intrinsics_error=[0.1, -0.1, 0.05, -0.02]",
    "torque_control.kp=300", "torque_control.kd=30", "torque_control.ki=1",
    "torque_control.plant_time_step_s=0.0005", "torque_control.command_filter_s=0.03",
    "sensing.depth=desired", "sensing.pose_max_rms_px=3",
    "target.size_m=[0.12, 0.1, 0.09]", "target.motion=linear",
    "target.velocity_mps=[0.01, 0, 0]", "task.target_rpy_deg_in_camera=[5, -4, 10]",
    "task.target_xyz_in_camera=[0.01, -0.02, 0.5]",
    "controller.sigma_threshold=0.03", "controller.max_damping=0.07",
]


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("case_study", SETS)


@pytest.fixture(scope="module")
def task(scenario, kin_module):
    return resolve_task(scenario, kin_module)


@pytest.fixture(scope="module")
def kin_module():
    from models.kinematics import PumaKinematics

    return PumaKinematics()


def test_the_task_carries_every_key(scenario, task):
    assert task.rate_hz == 25.0 and task.period_s == pytest.approx(0.04)
    assert task.duration_s == 3.5 and task.converge_px == 0.7
    assert task.divergence_frames == 13 and task.seed == 11
    assert task.camera_model == "projected" and task.camera_renderer == "vtk"
    assert task.faults == scenario.faults and task.faults.latency_frames == 2
    assert task.torque_control == scenario.torque_control and task.torque_control.kd == 30.0
    assert task.sensing == scenario.sensing and task.sensing.depth == "desired"
    assert task.target == scenario.target and task.target.motion == "linear"
    # the task holds copies: a later change to the scenario does not reach it
    scenario_faults = scenario.faults
    assert task.faults is not scenario_faults and task.target is not scenario.target
    assert task.torque_control is not scenario.torque_control
    assert task.sensing is not scenario.sensing
    # the true camera is the scenario's; the controller's has the intrinsics error
    assert (task.camera.fx, task.camera.fy, task.camera.cx, task.camera.cy) == (
        800.0, 800.0, 320.0, 240.0)
    c = task.controller_camera
    np.testing.assert_allclose([c.fx, c.fy, c.cx, c.cy],
                               [880.0, 720.0, 336.0, 235.2], rtol=1e-12)
    # the target's marks are those of a box of the scenario's size (models.target)
    np.testing.assert_allclose(task.p_TM, target_marks(np.array([0.12, 0.1, 0.09])))
    assert not np.allclose(task.p_TM, target_marks(np.array([0.14, 0.10, 0.08])))


def test_the_target_sits_where_the_scenario_puts_it_in_the_desired_camera(task, kin_module):
    X_CdT = invert_pose(task.X_TCd)
    # R = Rz(yaw) Ry(pitch) Rx(roll) of (5, -4, 10) deg: scipy's extrinsic xyz
    R_ref = Rotation.from_euler("xyz", [5.0, -4.0, 10.0], degrees=True).as_matrix()
    np.testing.assert_allclose(X_CdT[:3, :3], R_ref, atol=1e-12)
    np.testing.assert_allclose(X_CdT[:3, 3], [0.01, -0.02, 0.5], atol=1e-12)
    X_WCd = kin_module.X_WC(task.q_desired)
    np.testing.assert_allclose(task.X_WT0, X_WCd @ X_CdT, atol=1e-12)
    # the desired depths are those of the marks in the desired camera
    p_CdM = (X_CdT[:3, :3] @ task.p_TM.T).T + X_CdT[:3, 3]
    np.testing.assert_allclose(task.Z_desired, p_CdM[:, 2], atol=1e-12)
    # a linear target moves at its velocity: the desired camera moves with it
    np.testing.assert_allclose(task.X_WT(2.0)[:3, 3] - task.X_WT0[:3, 3], [0.02, 0.0, 0.0],
                               atol=1e-12)
    np.testing.assert_allclose(task.X_WCd(2.0)[:3, 3] - (task.X_WT0 @ task.X_TCd)[:3, 3],
                               [0.02, 0.0, 0.0], atol=1e-12)


def test_the_start_is_the_goal_plus_the_offset_or_the_given_posture():
    s = load_scenario("case_study", ["task.initial_joint_offset=[0.1, 0, 0, 0, 0, -0.2]"])
    np.testing.assert_allclose(start_configuration(s),
                               np.asarray(s.task.desired_q) + [0.1, 0, 0, 0, 0, -0.2])
    q = [0.05, 0.6, -2.8, 0.1, -0.4, 1.5]
    s = load_scenario("case_study", [f"task.initial_q={q}"])
    np.testing.assert_allclose(start_configuration(s), q)
    assert start_configuration(s).dtype == float


@pytest.mark.parametrize("name,sets,attrs", [
    ("ibvs", ["controller.ibvs.gain=2.5", "controller.ibvs.depth_policy=mean",
              "controller.ibvs.secondary_gain=0.3", "controller.ibvs.feedforward=0.4"],
     {"gain": 2.5, "secondary_gain": 0.3, "feedforward": 0.4}),
    ("rives", ["controller.rives.gain=2.5", "controller.rives.variant=egt",
               "controller.rives.switch_threshold=0.02", "controller.rives.translation_gain=0.9",
               "controller.rives.final_px=4"],
     {"gain": 2.5, "variant": "egt", "switch_threshold": 0.02, "translation_gain": 0.9,
      "final_px": 4.0}),
    ("partitioned", ["controller.partitioned.gain=2.5",
                     "controller.partitioned.rotation_gain=3.5",
                     "controller.partitioned.translation_gain=1.5"],
     {"rotation_gain": 3.5, "translation_gain": 1.5}),
    ("pbvs", ["controller.pbvs.pose=ground_truth", "controller.pbvs.max_rms_px=7"],
     {"pose": "ground_truth", "max_rms_px": 7.0}),
])
def test_each_laws_keys_reach_the_law(name, sets, attrs, kin_module):
    s = load_scenario("case_study", [f"controller.name={name}", "camera.rate_hz=25",
                                     "faults.intrinsics_error=[0.1, 0, 0, 0]",
                                     "controller.sigma_threshold=0.03",
                                     "controller.max_damping=0.07", *sets])
    task = resolve_task(s, kin_module)
    law = make_law(s, task, kin_module)
    for key, value in attrs.items():
        assert getattr(law, key) == value, key
    assert law.period_s == pytest.approx(0.04)
    assert law.camera.fx == pytest.approx(880.0)  # the controller's intrinsics
    joints = getattr(law, "joints", law)
    if name == "rives":
        joints = law.ibvs
    if name == "ibvs":
        assert law.policy.value == "mean"
    assert joints.sigma_threshold == 0.03 and joints.max_damping == 0.07
    np.testing.assert_allclose(joints.Z_desired, task.Z_desired)
    if name in ("partitioned", "pbvs", "ibvs2half"):
        assert law.schedule.gain == (2.5 if name == "partitioned" else 4.0)


def test_pbvs_is_taught_its_goal_by_showing_or_given_the_truth(kin_module):
    for pose in ("estimated", "ground_truth"):
        s = load_scenario("case_study", ["controller.name=pbvs", f"controller.pbvs.pose={pose}"])
        task = resolve_task(s, kin_module)
        law = make_law(s, task, kin_module)
        # from the exact desired image with the true intrinsics, PnP gives the true pose
        np.testing.assert_allclose(law.X_CdT, invert_pose(task.X_TCd), atol=1e-6)
        np.testing.assert_allclose(law.p_TM, task.p_TM)


def test_pbvs_with_wrong_intrinsics_learns_a_wrong_goal_unless_given_the_truth(kin_module):
    sets = ["controller.name=pbvs", "faults.intrinsics_error=[0.1, 0.1, 0, 0]"]
    truths = {}
    for pose in ("estimated", "ground_truth"):
        s = load_scenario("case_study", [*sets, f"controller.pbvs.pose={pose}"])
        task = resolve_task(s, kin_module)
        truths[pose] = (make_law(s, task, kin_module).X_CdT, invert_pose(task.X_TCd))
    X, X_true = truths["ground_truth"]
    np.testing.assert_allclose(X, X_true, atol=1e-12)
    X, X_true = truths["estimated"]
    # shown the desired image through a 10 % longer focal length, PnP puts the target
    # farther away: about 10 % of its 0.45 m depth
    assert X[2, 3] - X_true[2, 3] == pytest.approx(0.045, abs=0.01)
