"""diagrams/: the real gaps among the survivors of the fresh seed-6 mutation sample
(docs/mutation.md, "vision/, laws and diagrams/: fresh seed 6"): a static target's pose
given at construction (the pose error and the projector with their X_WT input left
unconnected, the projector still refusing a non-finite camera pose by its port), and the
controller's documented default of reading F on every frame, against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from references import STATE_AT_ZERO, chain_at

from diagrams.feature_projector import CameraFeatureProjector
from diagrams.ports import NonFiniteInputError
from diagrams.pose_error import CameraPoseError
from vision.camera import PinholeCamera

CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


def test_a_static_targets_pose_error_by_hand_with_its_input_unconnected():
    """Camera body at (0.1, 0.2, 0.3) turned 90 deg about z (X_BC = I); target at
    (0.3, 0.2, 0.9), X_TCd 0.5 m behind it: X_WCd = ((0.3, 0.2, 0.4), I).
    p_CdC in W = (-0.2, 0, -0.1); in C (R_WC^T p = (p_y, -p_x, p_z)): (0, 0.2, -0.1);
    R_CdC = Rz(90 deg): theta u = (0, 0, pi/2)."""
    X_WT = np.eye(4)
    X_WT[:3, 3] = [0.3, 0.2, 0.9]
    X_TCd = np.eye(4)
    X_TCd[2, 3] = -0.5
    X_WB = RigidTransform(RotationMatrix.MakeZRotation(math.pi / 2), [0.1, 0.2, 0.3])
    err = CameraPoseError(chain_at(X_WB), X_TCd, 0.02, X_WT=X_WT)
    ctx = err.CreateDefaultContext()
    err.robot_state_port.FixValue(ctx, STATE_AT_ZERO)
    assert not err.target_pose_port.HasValue(ctx)
    Simulator(err, ctx).Initialize()
    np.testing.assert_allclose(err.error_port.Eval(ctx), [0.0, 0.2, -0.1, 0.0, 0.0, math.pi / 2],
                               rtol=0, atol=1e-12)


def test_a_static_targets_projector_refuses_a_nonfinite_camera_pose_by_its_port():
    """Camera at W's origin looking along +z, a static target 0.5 m ahead: mark (0.1, 0, 0)
    at u = 320 + 800 * 0.1 / 0.5 = 480 px. A NaN camera pose is refused naming the port and
    the time, not projected to NaN pixels."""
    X_WT = np.eye(4)
    X_WT[2, 3] = 0.5
    proj = CameraFeatureProjector(CAM, np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
                                  chain_at(np.eye(4)), 50.0, X_WT=X_WT)
    ctx = proj.CreateDefaultContext()
    proj.robot_state_port.FixValue(ctx, STATE_AT_ZERO)
    sim = Simulator(proj, ctx)
    sim.AdvanceTo(1e-3)  # the frames at t = 0 (finite until the frame at t = 0.02)
    np.testing.assert_allclose(proj.uv_port.Eval(ctx), [320.0, 240.0, 480.0, 240.0],
                               rtol=0, atol=1e-9)
    bad = STATE_AT_ZERO.copy()
    bad[0] = np.nan
    proj.robot_state_port.FixValue(ctx, bad)
    with pytest.raises(NonFiniteInputError,
                       match="camera_feature_projector: input port 'robot_state'.*t = 0.0200 s"):
        sim.AdvanceTo(0.02 + 1e-6)


def test_a_controller_built_with_its_defaults_reads_f_on_every_frame(kin):
    """defer_fundamental is False by default (documented: only simulation.servo defers):
    in RIVES's phase 3, whose frames do not need F, a default controller still reads its
    F input, so a NaN there is refused naming the port."""
    from diagrams.servo_controller import VisualServoController
    from simulation.build import make_law, resolve_task
    from simulation.scenario import load_scenario

    s = load_scenario("rives")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    ctl = VisualServoController(law, task.num_points)
    ctx = ctl.CreateDefaultContext()
    uv_d = task.uv_desired.reshape(-1)
    for name, v in {"uv": uv_d + 2.0, "uv_desired": uv_d, "depth": task.Z_desired,
                    "visible": np.ones(8), "robot_state": np.r_[task.q0, np.zeros(6)],
                    "fundamental": np.full(9, np.nan), "epipolar_status": np.zeros(4)}.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    memory = law.initial_memory()
    memory[0] = 3.0  # phase 3
    assert not law.reads_fundamental(memory)
    ctx.SetTime(0.021)  # a later frame (the first always reads F)
    with pytest.raises(NonFiniteInputError, match="input port 'fundamental'"):
        ctl.observation(ctx, memory)
