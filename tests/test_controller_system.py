"""The IBVS law and its LeafSystem against finite differences and hand computation."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from references import PlantReference, fd_interaction

from controllers.base import DIAG_INDEX, Fault, Observation
from controllers.ibvs import IbvsLaw
from diagrams.servo_controller import VisualServoController
from vision.marks import observe_marks

PORTS_IN = ["uv", "uv_desired", "depth", "visible", "fundamental", "epipolar_status",
            "robot_state", "camera_pose_error"]
PORTS_OUT = ["joint_velocity_command", "memory", "diagnostics"]


def _obs(task, kin, q):
    uv, Z, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)
    return Observation(uv=uv, uv_desired=task.uv_desired, Z=Z, visible=vis, q=q)


def _marks_in_world(task):
    return task.X_WT0[:3, :3] @ task.p_TM.T + task.X_WT0[:3, 3:4]


def _fd_interaction(task, q):
    """d(uv)/d(twist in C) by finite differences of a hand-written projection, the camera
    pose from a MultibodyPlant of its own (neither vision.interaction nor models.kinematics)."""
    X_WC = PlantReference().set(q).X_WC().GetAsMatrix4()
    return fd_interaction(task.camera, X_WC, _marks_in_world(task).T)


def _J_C(q):
    """The camera Jacobian from Drake's CalcJacobianSpatialVelocity, [v; w] in C."""
    return PlantReference().set(q).J_C()


def test_ibvs_command_is_minus_gain_pinv_L_e(case_task, kin):
    q = case_task.q0
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=3.0)
    obs = _obs(case_task, kin, q)
    cmd = law.command(obs, law.initial_memory())
    L = _fd_interaction(case_task, q)
    e = (obs.uv - obs.uv_desired).reshape(-1)
    V_expected = -3.0 * np.linalg.pinv(L) @ e
    # The command reproduces that camera twist through the camera Jacobian (FD of the
    # projection with h = 1e-6: ~1e-9 relative; 1e-6 leaves room for pinv's conditioning).
    np.testing.assert_allclose(_J_C(q) @ cmd.qdot, V_expected, rtol=1e-6, atol=1e-8)
    assert cmd.diagnostics[DIAG_INDEX["n_visible"]] == 8
    assert cmd.diagnostics[DIAG_INDEX["damping"]] == 0.0
    assert cmd.diagnostics[DIAG_INDEX["feature_error_px"]] == pytest.approx(
        np.sqrt(np.mean(np.sum((obs.uv - obs.uv_desired) ** 2, axis=1))))


def test_zero_error_gives_zero_command(case_task, kin):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    cmd = law.command(_obs(case_task, kin, case_task.q_desired), law.initial_memory())
    assert np.max(np.abs(cmd.qdot)) < 1e-9


@pytest.mark.parametrize("policy", ["current", "desired", "mean"])
def test_depth_policies(case_task, kin, policy):
    """L at the current features and depths (FD at the current camera), at the desired ones
    (FD at the desired camera: its features are uv_desired, its depths Z_desired), or their
    mean (ViSP's CURRENT / DESIRED / MEAN)."""
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, depth_policy=policy)
    obs = _obs(case_task, kin, case_task.q0)
    Lc = _fd_interaction(case_task, case_task.q0)
    Ld = _fd_interaction(case_task, case_task.q_desired)
    L = {"current": Lc, "desired": Ld, "mean": 0.5 * (Ld + Lc)}[policy]
    V = -law.gain * np.linalg.pinv(L) @ (obs.uv - obs.uv_desired).reshape(-1)
    cmd = law.command(obs, law.initial_memory())
    np.testing.assert_allclose(_J_C(obs.q) @ cmd.qdot, V, rtol=1e-6, atol=1e-8)
    # The three policies give different commands (so the check above tells them apart).
    other = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02,
                    depth_policy="desired" if policy != "desired" else "current")
    assert np.linalg.norm(other.command(obs, other.initial_memory()).qdot - cmd.qdot) > 1e-3


def test_too_few_visible_marks_stop_and_flag(case_task, kin):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    obs = _obs(case_task, kin, case_task.q0)
    obs.visible[:] = False
    obs.visible[:2] = True
    cmd = law.command(obs, law.initial_memory())
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    faults = Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))
    assert Fault.TARGET_LOST in faults and Fault.FEW_VISIBLE in faults
    obs.visible[:3] = True  # three marks suffice for IBVS
    cmd = law.command(obs, law.initial_memory())
    assert np.linalg.norm(cmd.qdot) > 0
    assert Fault.TARGET_LOST not in Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))


def test_damping_near_wrist_singularity(case_task, kin):
    q = case_task.q_desired.copy()
    q[4] = 1e-4  # wrist singular at q5 = 0
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    obs = _obs(case_task, kin, case_task.q0)
    obs.q = q
    cmd = law.command(obs, law.initial_memory())
    assert cmd.diagnostics[DIAG_INDEX["damping"]] > 0.0
    assert cmd.diagnostics[DIAG_INDEX["jacobian_condition"]] > 1e3
    assert Fault.SINGULAR in Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))
    assert np.all(np.isfinite(cmd.qdot))


def test_leaf_system_ports_and_update(case_task, kin):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    ctl = VisualServoController(law, 8)
    assert [ctl.get_input_port(i).get_name() for i in range(ctl.num_input_ports())] == PORTS_IN
    assert [ctl.get_output_port(i).get_name() for i in range(ctl.num_output_ports())] == PORTS_OUT
    obs = _obs(case_task, kin, case_task.q0)
    ctx = ctl.CreateDefaultContext()
    values = [obs.uv.reshape(-1), obs.uv_desired.reshape(-1), obs.Z, obs.visible.astype(float),
              np.zeros(9), np.zeros(4), np.r_[obs.q, np.zeros(6)], np.zeros(6)]
    for i, v in enumerate(values):
        ctl.get_input_port(i).FixValue(ctx, v)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.0)
    np.testing.assert_array_equal(ctl.command_port.Eval(ctx), np.zeros(6))  # before 1st frame
    sim.AdvanceTo(0.0015)  # the update fires at offset 1 ms
    # Independent of the law's code: -gain pinv(L_fd) e through Drake's camera Jacobian.
    V = -law.gain * np.linalg.pinv(_fd_interaction(case_task, obs.q)) @ (
        obs.uv - obs.uv_desired).reshape(-1)
    qdot = ctl.command_port.Eval(ctx).copy()
    np.testing.assert_allclose(_J_C(obs.q) @ qdot, V, rtol=1e-6, atol=1e-8)
    sim.AdvanceTo(0.015)
    np.testing.assert_array_equal(ctl.command_port.Eval(ctx), qdot)  # held


class _Recorder:
    """A law that records the observations it is given and commands zero."""

    name, period_s, needs_fundamental, needs_pose_error = "recorder", 0.02, False, False

    def __init__(self) -> None:
        self.seen: list[Observation] = []

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def command(self, obs: Observation, memory: np.ndarray):
        from controllers.base import Command, empty_diagnostics

        self.seen.append(obs)
        return Command(qdot=np.zeros(6), memory=memory, diagnostics=empty_diagnostics())


@pytest.mark.parametrize("connected", [(), ("fundamental",), ("camera_pose_error",),
                                       ("fundamental", "epipolar_status", "camera_pose_error")])
def test_unconnected_optional_inputs_reach_the_law_as_no_f_and_zero_pose_error(case_task,
                                                                              connected):
    """fundamental, epipolar_status and camera_pose_error may be left unconnected (a law that
    does not read them): the law then sees F = 0, not valid, and a zero pose error; a
    connected one is passed as given."""
    law = _Recorder()
    ctl = VisualServoController(law, 8)
    ctx = ctl.CreateDefaultContext()
    uv_d = case_task.uv_desired.reshape(-1)
    required = {"uv": uv_d + 3.0, "uv_desired": uv_d, "depth": case_task.Z_desired,
                "visible": np.ones(8), "robot_state": np.r_[case_task.q0, np.zeros(6)]}
    given = {"fundamental": np.arange(1.0, 10.0), "epipolar_status": np.array([1.0, 0, 0, 8]),
             "camera_pose_error": np.array([0.1, -0.2, 0.3, 0.01, 0.02, -0.03])}
    for name, v in required.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    for name in connected:
        ctl.GetInputPort(name).FixValue(ctx, given[name])
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.0015)  # the update at offset 1 ms
    assert len(law.seen) == 1
    obs = law.seen[0]
    np.testing.assert_array_equal(obs.uv.reshape(-1), uv_d + 3.0)
    np.testing.assert_array_equal(obs.q, case_task.q0)
    F = given["fundamental"] if "fundamental" in connected else np.zeros(9)
    np.testing.assert_array_equal(obs.F.reshape(-1), F)
    assert obs.epipolar_valid is ("epipolar_status" in connected)
    pose = given["camera_pose_error"] if "camera_pose_error" in connected else np.zeros(6)
    np.testing.assert_array_equal(obs.camera_pose_error, pose)


def test_a_boundary_event_makes_the_simulator_stop_at_its_offset(case_task):
    """boundary_offset_s adds a step boundary each period (no state changes): the
    simulator takes one step more per period than without it."""
    steps = {}
    for offset in (None, 0.0005):
        ctl = VisualServoController(_Recorder(), 8, boundary_offset_s=offset)
        ctx = ctl.CreateDefaultContext()
        uv_d = case_task.uv_desired.reshape(-1)
        for name, v in {"uv": uv_d, "uv_desired": uv_d, "depth": case_task.Z_desired,
                        "visible": np.ones(8),
                        "robot_state": np.r_[case_task.q0, np.zeros(6)]}.items():
            ctl.GetInputPort(name).FixValue(ctx, v)
        sim = Simulator(ctl, ctx)
        sim.AdvanceTo(0.1)  # 5 periods: updates at 1, 21, 41, 61, 81 ms
        steps[offset] = sim.get_num_steps_taken()
    assert steps[0.0005] == steps[None] + 5
