"""One unit test per LeafSystem of the servo diagram, each built alone.

Every test fixes ALL of the system's inputs (non-trivial values), advances a Simulator over
its update events, and checks EVERY output against a value computed without the code under
test: a second Drake path (MultibodyPlant frame poses and CalcJacobianSpatialVelocity, a
SceneGraph query), OpenCV, scipy's rotations, finite differences of a hand-written pinhole
projection, or a numpy re-implementation of the network's forward pass.

The controller LeafSystem is tested with a recording law (how each input reaches the law,
how the law's outputs reach the ports) and with every real law (ibvs, rives in both phases
and variants, ann with the shipped checkpoint).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, FramePoseVector, SceneGraph, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from references import PlantReference, fd_interaction, project_by_hand, twist_exp
from scipy.spatial.transform import Rotation

from controllers.base import DIAG_INDEX, DIAGNOSTICS, Command, Fault
from controllers.rives import RivesLaw, RivesMemory
from diagrams.epipolar_estimator import EpipolarEstimator
from diagrams.feature_projector import CameraFeatureProjector
from diagrams.ports import NonFiniteInputError
from diagrams.pose_error import CameraPoseError
from diagrams.servo_controller import VisualServoController
from diagrams.target_pose import TargetPose, pose_from_vector, target_pose_trajectory
from models.puma560 import VELOCITY_LIMITS
from models.target import MARK_COLORS, TARGET_COLOR, target_marks
from vision.camera import PinholeCamera

CAM = PinholeCamera(800.0, 780.0, 330.0, 245.0, 640, 480)
Q = np.array([0.15, 0.55, -2.85, 0.25, -0.6, 1.3])
PERIOD = 0.02


def scene(q=Q, offset=(0.012, -0.02, 0.42), rpy=(0.25, -0.15, 0.35), size=(0.14, 0.10, 0.08)):
    """The target 0.42 m in front of the camera at q, tilted; its marks in W."""
    ref = PlantReference().set(q)
    X_WT = ref.X_WC() @ RigidTransform(RollPitchYaw(*rpy), list(offset))
    p_TM = target_marks(np.array(size))
    p_WM = X_WT.multiply(p_TM.T).T
    return ref, X_WT, p_TM, p_WM


# ----------------------------------------------------------------------------- CameraPoseError
def test_camera_pose_error_against_plant_frames_and_scipy():
    ref, X_WT, _, _ = scene()
    X_TCd = RigidTransform(RollPitchYaw(0.3, -0.2, 0.5), [0.05, -0.04, -0.40])
    sys = CameraPoseError(ref.camera_chain(), X_TCd.GetAsMatrix4(), PERIOD)
    ctx = sys.CreateDefaultContext()
    sys.robot_state_port.FixValue(ctx, ref.state())
    sys.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
    sim = Simulator(sys, ctx)
    sim.Initialize()

    def expected(ref, X_WT):
        X_CdC = (X_WT @ X_TCd).inverse() @ ref.X_WC()
        R_WC = ref.X_WC().rotation().matrix()
        # p_CdC expressed in C: R_CW (p_WC - p_WCd); theta*u of R_CdC by scipy.
        p = R_WC.T @ (ref.X_WC().translation() - (X_WT @ X_TCd).translation())
        return np.r_[p, Rotation.from_matrix(X_CdC.rotation().matrix()).as_rotvec()]

    e0 = expected(ref, X_WT)
    assert np.linalg.norm(e0[:3]) > 0.05 and np.linalg.norm(e0[3:]) > 0.3  # non-trivial
    np.testing.assert_allclose(sys.error_port.Eval(ctx), e0, atol=1e-12)
    # The translation part is X_CCd's translation, negated (a second Drake path).
    X_CCd = ref.X_WC().inverse() @ X_WT @ X_TCd
    np.testing.assert_allclose(sys.error_port.Eval(ctx)[:3], -X_CCd.translation(), atol=1e-12)

    # A new arm posture and target pose are sampled at the next camera frame, not before
    # (the periodic sample at t = 0 runs at the start of the first step, so step past it).
    sim.AdvanceTo(1e-3)
    np.testing.assert_allclose(sys.error_port.Eval(ctx), e0, atol=1e-12)
    ref2 = PlantReference().set(Q + [0.05, -0.04, 0.03, 0.1, 0.08, -0.2])
    X_WT2 = RigidTransform(RollPitchYaw(0.1, 0.0, -0.2), [0.03, 0.0, 0.01]) @ X_WT
    sys.robot_state_port.FixValue(ctx, ref2.state())
    sys.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT2))
    sim.AdvanceTo(0.5 * PERIOD)
    np.testing.assert_allclose(sys.error_port.Eval(ctx), e0, atol=1e-12)  # held
    sim.AdvanceTo(PERIOD + 1e-6)
    np.testing.assert_allclose(sys.error_port.Eval(ctx), expected(ref2, X_WT2), atol=1e-12)


def test_camera_pose_error_is_zero_at_the_desired_pose():
    ref, X_WT, _, _ = scene()
    X_TCd = X_WT.inverse() @ ref.X_WC()  # the camera is where it should be
    sys = CameraPoseError(ref.camera_chain(), X_TCd.GetAsMatrix4(), PERIOD)
    ctx = sys.CreateDefaultContext()
    sys.robot_state_port.FixValue(ctx, ref.state())
    sys.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
    Simulator(sys, ctx).Initialize()
    np.testing.assert_allclose(sys.error_port.Eval(ctx), np.zeros(6), atol=1e-12)



def test_camera_pose_error_refuses_nonfinite_poses_naming_system_port_and_time():
    """A NaN target pose (at the frame at t = period, after a finite first frame) and a NaN
    joint angle each raise NonFiniteInputError naming the system, the port and the time
    of the frame."""
    ref, X_WT, _, _ = scene()
    X_TCd = RigidTransform([0.0, 0.0, -0.4]).GetAsMatrix4()
    bad_X_WT = RigidTransform(X_WT.rotation(), [0.1, np.nan, 0.2])
    bad_state = ref.state()
    bad_state[4] = np.nan  # q5
    for port, state, X_WT_late in (("X_WT", ref.state(), bad_X_WT),
                                   ("robot_state", bad_state, X_WT)):
        sys = CameraPoseError(ref.camera_chain(), X_TCd, PERIOD)
        ctx = sys.CreateDefaultContext()
        sys.robot_state_port.FixValue(ctx, ref.state())
        sys.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
        sim = Simulator(sys, ctx)
        sim.AdvanceTo(1e-3)
        sys.robot_state_port.FixValue(ctx, state)
        sys.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT_late))
        with pytest.raises(NonFiniteInputError,
                           match=f"camera_pose_error: input port '{port}'.*t = 0.0200 s"):
            sim.AdvanceTo(PERIOD + 1e-6)


# ----------------------------------------------------------------------------- TargetPose
def _target_in_diagram(pose_vector, p_TM, size):
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    target = builder.AddSystem(TargetPose(sg, p_TM, size))
    builder.Connect(target.geometry_pose_port, sg.get_source_pose_port(target.source_id))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    target.pose_vector_port.FixValue(target.GetMyContextFromRoot(ctx), pose_vector)
    return diagram, ctx, sg, target


def test_target_pose_outputs_against_scipy_and_scene_graph():
    p_TM = target_marks(np.array([0.14, 0.10, 0.08]))
    size = np.array([0.14, 0.10, 0.08])
    x = np.array([0.31, -0.12, 0.57, 0.4, -0.3, 1.1])  # [p (m), roll pitch yaw (rad)]
    diagram, ctx, sg, target = _target_in_diagram(x, p_TM, size)
    tctx = target.GetMyContextFromRoot(ctx)
    # Drake's RollPitchYaw is extrinsic x-y-z: R = Rz(yaw) Ry(pitch) Rx(roll) (scipy "xyz").
    R_ref = Rotation.from_euler("xyz", x[3:]).as_matrix()
    X_WT = target.X_WT_port.Eval(tctx)
    np.testing.assert_allclose(X_WT.rotation().matrix(), R_ref, atol=1e-14)
    np.testing.assert_allclose(X_WT.translation(), x[:3], atol=1e-15)
    # geometry_pose: one frame, the same pose; and SceneGraph places the geometry by it.
    poses = target.geometry_pose_port.Eval(tctx)
    assert isinstance(poses, FramePoseVector) and poses.size() == 1
    np.testing.assert_allclose(poses.value(target.frame_id).GetAsMatrix4()[:3, :3], R_ref,
                               atol=1e-14)
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(ctx))
    inspector = query.inspector()
    geoms = inspector.GetGeometries(target.frame_id)
    assert len(geoms) == 1 + len(p_TM)
    marks = [g for g in geoms if isinstance(inspector.GetShape(g), Sphere)]
    boxes = [g for g in geoms if isinstance(inspector.GetShape(g), Box)]
    assert len(marks) == len(p_TM) and len(boxes) == 1
    np.testing.assert_allclose([inspector.GetShape(boxes[0]).width(),
                                inspector.GetShape(boxes[0]).depth(),
                                inspector.GetShape(boxes[0]).height()], size)
    p_WM_query = sorted(tuple(np.round(query.GetPoseInWorld(g).translation(), 12))
                        for g in marks)
    p_WM_ref = sorted(tuple(np.round(R_ref @ p + x[:3], 12)) for p in p_TM)
    np.testing.assert_allclose(p_WM_query, p_WM_ref, atol=1e-11)
    np.testing.assert_allclose(query.GetPoseInWorld(target.frame_id).translation(), x[:3])


def test_target_pose_trajectory_against_hand_formulas():
    X0 = RigidTransform(RollPitchYaw(0.1, 0.2, -0.3), [0.5, 0.1, 0.4]).GetAsMatrix4()
    rpy0 = [0.1, 0.2, -0.3]
    static = target_pose_trajectory(X0, "static", 2.0)
    lin = target_pose_trajectory(X0, "linear", 2.0, velocity_mps=np.array([0.01, -0.02, 0.03]))
    circ = target_pose_trajectory(X0, "circular", 10.0, radius_m=0.04, period_s=10.0)
    for t in (0.0, 0.7, 1.9):
        np.testing.assert_allclose(static.value(t).ravel(), [0.5, 0.1, 0.4, *rpy0], atol=1e-12)
        np.testing.assert_allclose(lin.value(t).ravel(),
                                   [0.5 + 0.01 * t, 0.1 - 0.02 * t, 0.4 + 0.03 * t, *rpy0],
                                   atol=1e-12)
    # The circle is sampled at 200 Hz and linearly interpolated: exact at the samples, within
    # r (w dt)^2 / 8 = 4e-8 m between them.
    for t in (0.0, 2.5, 5.0, 7.3):
        w = 2 * np.pi / 10.0
        expected = [0.5 + 0.04 * (np.cos(w * t) - 1), 0.1 + 0.04 * np.sin(w * t), 0.4, *rpy0]
        np.testing.assert_allclose(circ.value(t).ravel(), expected, atol=5e-8)
    with pytest.raises(ValueError, match="static, linear or circular"):
        target_pose_trajectory(X0, "spiral", 1.0)
    np.testing.assert_allclose(pose_from_vector(static.value(0.3).ravel()).GetAsMatrix4(), X0,
                               atol=1e-12)




def test_target_pose_geometry_is_named_coloured_and_sized_per_part():
    """Mark i is the sphere "target::mark{i}" at p_TM[i] in MARK_COLORS[i] (the colour
    identifies the mark), small beside the body (radius under a quarter of the box's
    smallest side, so it hides neither the body nor the next mark); the body is
    "target::body", in TARGET_COLOR."""
    size = np.array([0.14, 0.10, 0.08])
    p_TM = target_marks(size)
    diagram, ctx, sg, target = _target_in_diagram(np.zeros(6), p_TM, size)
    inspector = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(ctx)).inspector()
    by_name = {inspector.GetName(g): g for g in inspector.GetGeometries(target.frame_id)}
    assert sorted(by_name) == sorted(["target::body"] + [f"target::mark{i}" for i in range(8)])

    def rgba(g):
        c = inspector.GetIllustrationProperties(g).GetProperty("phong", "diffuse")
        return [c.r(), c.g(), c.b(), c.a()]

    np.testing.assert_allclose(rgba(by_name["target::body"]), TARGET_COLOR)
    for i, p in enumerate(p_TM):
        g = by_name[f"target::mark{i}"]
        np.testing.assert_allclose(inspector.GetPoseInFrame(g).translation(), p, atol=1e-15)
        np.testing.assert_allclose(rgba(g), MARK_COLORS[i])
        assert 0.0 < inspector.GetShape(g).radius() < size.min() / 4

def test_target_pose_follows_every_change_of_its_pose_vector():
    """X_WT and geometry_pose are recomputed when the pose vector changes (and back)."""
    p_TM = target_marks(np.array([0.14, 0.10, 0.08]))
    x1 = np.array([0.31, -0.12, 0.57, 0.4, -0.3, 1.1])
    x2 = np.array([-0.2, 0.05, 0.61, -0.1, 0.2, -0.7])
    diagram, ctx, sg, target = _target_in_diagram(x1, p_TM, np.array([0.14, 0.10, 0.08]))
    tctx = target.GetMyContextFromRoot(ctx)
    for x in (x1, x2, x2, x1):
        target.pose_vector_port.FixValue(tctx, x)
        R_ref = Rotation.from_euler("xyz", x[3:]).as_matrix()  # Drake's rpy is extrinsic xyz
        for X in (target.X_WT_port.Eval(tctx),
                  target.geometry_pose_port.Eval(tctx).value(target.frame_id)):
            np.testing.assert_allclose(X.rotation().matrix(), R_ref, atol=1e-14)
            np.testing.assert_allclose(X.translation(), x[:3], atol=1e-15)


def test_a_static_target_pose_needs_no_input_and_is_computed_once():
    """static_pose: X_WT and geometry_pose are that pose (scipy's rotation), with the
    pose_vector input unconnected, and are computed once however far time advances."""
    p_TM = target_marks(np.array([0.14, 0.10, 0.08]))
    x = np.array([0.31, -0.12, 0.57, 0.4, -0.3, 1.1])
    calls = []

    class Counted(TargetPose):
        def _calc_X_WT(self, context, output):
            calls.append(context.get_time())
            super()._calc_X_WT(context, output)

    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    target = builder.AddSystem(Counted(sg, p_TM, np.array([0.14, 0.10, 0.08]), static_pose=x))
    builder.Connect(target.geometry_pose_port, sg.get_source_pose_port(target.source_id))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    tctx = target.GetMyContextFromRoot(ctx)
    R_ref = Rotation.from_euler("xyz", x[3:]).as_matrix()  # Drake's rpy is extrinsic xyz
    for t in (0.0, 0.5, 2.0):
        ctx.SetTime(t)
        for X in (target.X_WT_port.Eval(tctx),
                  target.geometry_pose_port.Eval(tctx).value(target.frame_id)):
            np.testing.assert_allclose(X.rotation().matrix(), R_ref, atol=1e-14)
            np.testing.assert_allclose(X.translation(), x[:3], atol=1e-15)
    assert calls == [0.0]  # once: later times reuse the cached value


def test_target_pose_trajectory_is_sampled_at_sample_hz_over_the_duration():
    """Breaks at k / sample_hz from 0 to the duration (200 Hz by default); the circle is
    exact at the breaks (1e-12: rounding only), of radius 0 and period 1 s by default."""
    X0 = RigidTransform(RollPitchYaw(0.1, 0.2, -0.3), [0.5, 0.1, 0.4]).GetAsMatrix4()
    for duration, hz, kw in ((2.0, 200.0, {}), (0.5, 200.0, {}), (0.3, 50.0, {"sample_hz": 50.0})):
        traj = target_pose_trajectory(X0, "linear", duration, velocity_mps=np.ones(3), **kw)
        n = round(duration * hz)
        np.testing.assert_allclose(traj.get_segment_times(), np.arange(n + 1) / hz,
                                   rtol=0, atol=1e-12)
    circ = target_pose_trajectory(X0, "circular", 1.0, radius_m=0.04)  # period 1 s
    w = 2 * np.pi / 1.0
    for t in (0.25, 0.5, 0.635):  # breaks (200 Hz)
        expected = [0.5 + 0.04 * (np.cos(w * t) - 1), 0.1 + 0.04 * np.sin(w * t), 0.4]
        np.testing.assert_allclose(circ.value(t).ravel()[:3], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(circ.value(0.25).ravel()[:3], [0.46, 0.14, 0.4], atol=1e-12)
    flat = target_pose_trajectory(X0, "circular", 1.0)  # radius 0: the target stays put
    for t in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(flat.value(t).ravel(), [0.5, 0.1, 0.4, 0.1, 0.2, -0.3],
                                   atol=1e-12)


# ------------------------------------------------------------------- CameraFeatureProjector
def test_feature_projector_every_output_with_marks_behind_and_outside():
    ref, X_WT, p_TM, _ = scene()
    # Add a mark behind the camera and one far to the side (in front, outside the image).
    X_TC = X_WT.inverse() @ ref.X_WC()
    extra = np.array([X_TC.multiply([0.0, 0.0, -0.3]), X_TC.multiply([1.2, 0.0, 0.5])])
    p_TM = np.vstack([p_TM, extra])
    proj = CameraFeatureProjector(CAM, p_TM, ref.camera_chain(), rate_hz=50.0)
    ctx = proj.CreateDefaultContext()
    proj.robot_state_port.FixValue(ctx, ref.state())
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
    sim = Simulator(proj, ctx)
    sim.Initialize()
    p_WM = X_WT.multiply(p_TM.T).T
    uv_ref, Z_ref = project_by_hand(CAM, ref.X_WC().GetAsMatrix4(), p_WM)
    uv = proj.uv_port.Eval(ctx).reshape(-1, 2)
    np.testing.assert_allclose(proj.depth_port.Eval(ctx), Z_ref, atol=1e-12)
    np.testing.assert_allclose(uv[:-2], uv_ref[:-2], atol=1e-9)
    np.testing.assert_allclose(uv[-1], uv_ref[-1], atol=1e-9)  # in front: a true projection
    assert Z_ref[-2] < 0 and uv_ref[-1, 0] > CAM.width
    np.testing.assert_array_equal(proj.visible_port.Eval(ctx), [1.0] * 8 + [0.0, 0.0])
    assert np.all(np.isfinite(uv))
    # The next frame samples the new posture at t = 1/rate exactly (step past the periodic
    # sample at t = 0 first).
    sim.AdvanceTo(1e-3)
    ref.set(Q + 0.02)
    proj.robot_state_port.FixValue(ctx, ref.state())
    sim.AdvanceTo(0.02 - 1e-6)
    np.testing.assert_allclose(proj.uv_port.Eval(ctx).reshape(-1, 2)[:-2], uv_ref[:-2],
                               atol=1e-9)
    sim.AdvanceTo(0.02 + 1e-6)  # (Drake handles the event at t at the start of the next step)
    uv_ref2, _ = project_by_hand(CAM, ref.X_WC().GetAsMatrix4(), p_WM)
    np.testing.assert_allclose(proj.uv_port.Eval(ctx).reshape(-1, 2)[:-2], uv_ref2[:-2],
                               atol=1e-9)


def test_feature_projector_noise_is_zero_mean_with_the_set_std():
    ref, X_WT, p_TM, p_WM = scene()
    p_TM = np.random.default_rng(1).uniform(-0.05, 0.05, (400, 3))
    p_WM = X_WT.multiply(p_TM.T).T
    proj = CameraFeatureProjector(CAM, p_TM, ref.camera_chain(), rate_hz=50.0,
                                  noise_px=0.7, seed=4)
    ctx = proj.CreateDefaultContext()
    proj.robot_state_port.FixValue(ctx, ref.state())
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
    Simulator(proj, ctx).Initialize()
    noise = proj.uv_port.Eval(ctx).reshape(-1, 2) - project_by_hand(
        CAM, ref.X_WC().GetAsMatrix4(), p_WM)[0]
    # 800 samples: the std is within 4 standard errors (0.7 / sqrt(2 * 800) each way).
    assert abs(np.std(noise) - 0.7) < 4 * 0.7 / np.sqrt(1600)
    assert abs(np.mean(noise)) < 4 * 0.7 / np.sqrt(800)
    np.testing.assert_allclose(proj.depth_port.Eval(ctx),
                               project_by_hand(CAM, ref.X_WC().GetAsMatrix4(), p_WM)[1],
                               atol=1e-12)  # depth is not noisy


# ----------------------------------------------------------------------------- EpipolarEstimator
def test_epipolar_estimator_every_output_against_opencv():
    """9 marks, one not visible: F from the 8 visible (noisy) ones, as OpenCV's normalized
    8-point (FM_8POINT) gives it; epipoles as OpenCV-F's null vectors; the residual as the
    RMS Sampson distance written out; num_points 8; degeneracy well below 0.5."""
    ref, X_WT, p_TM, _ = scene()
    p_TM = np.vstack([p_TM, [0.01, 0.02, 0.03]])
    X_WCd = X_WT @ RigidTransform(RollPitchYaw(0.3, -0.2, 0.1), [0.05, 0.02, -0.45])
    rng = np.random.default_rng(3)
    uv, _ = project_by_hand(CAM, ref.X_WC().GetAsMatrix4(), X_WT.multiply(p_TM.T).T)
    uv_d, _ = project_by_hand(CAM, X_WCd.GetAsMatrix4(), X_WT.multiply(p_TM.T).T)
    uv = uv + rng.normal(0, 0.3, uv.shape)
    vis = np.ones(9)
    vis[4] = 0.0
    uv[4] += 50.0  # a wild invisible mark would spoil F if it were used
    est = EpipolarEstimator(9)
    ctx = est.CreateDefaultContext()
    est.uv_port.FixValue(ctx, uv.reshape(-1))
    est.uv_desired_port.FixValue(ctx, uv_d.reshape(-1))
    est.visible_port.FixValue(ctx, vis)
    m = vis > 0.5
    F_cv, _ = cv2.findFundamentalMat(uv[m], uv_d[m], cv2.FM_8POINT)  # uv_d^T F uv = 0
    F_cv = F_cv / np.linalg.norm(F_cv)
    F = est.fundamental_port.Eval(ctx).reshape(3, 3)
    assert min(np.linalg.norm(F - F_cv), np.linalg.norm(F + F_cv)) < 1e-6
    _, _, Vt = np.linalg.svd(F_cv)
    e_cur_ref = Vt[2]
    e_des_ref = np.linalg.svd(F_cv.T)[2][2]
    e_cur, e_des = est.epipole_current_port.Eval(ctx), est.epipole_desired_port.Eval(ctx)
    assert abs(abs(e_cur @ e_cur_ref) - 1.0) < 1e-9 and abs(np.linalg.norm(e_cur) - 1) < 1e-12
    assert abs(abs(e_des @ e_des_ref) - 1.0) < 1e-9 and abs(np.linalg.norm(e_des) - 1) < 1e-12
    status = est.status_port.Eval(ctx)
    x1 = np.column_stack([uv[m], np.ones(8)])
    x2 = np.column_stack([uv_d[m], np.ones(8)])
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    d = np.abs(np.sum(x2 * Fx1, axis=1)) / np.sqrt(
        Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    assert status[0] == 1.0  # valid
    assert 0.0 <= status[1] < 0.1  # degeneracy
    assert status[2] == pytest.approx(np.sqrt(np.mean(d**2)), rel=1e-9)
    assert 0.01 < status[2] < 1.0  # 0.3 px noise: the rank-2 F no longer fits 8 points
    assert status[3] == 8.0
    # The estimate of the inputs as they are (computed when read; the camera holds its frame
    # between samples): four visible marks are at once too few, F = 0 and no epipoles.
    est.visible_port.FixValue(ctx, np.r_[np.ones(4), np.zeros(5)])
    np.testing.assert_array_equal(est.status_port.Eval(ctx), [0.0, 1.0, 0.0, 4.0])
    np.testing.assert_array_equal(est.fundamental_port.Eval(ctx), np.zeros(9))
    np.testing.assert_array_equal(est.epipole_current_port.Eval(ctx), np.zeros(3))
    np.testing.assert_array_equal(est.epipole_desired_port.Eval(ctx), np.zeros(3))


# ------------------------------------------------------------------- VisualServoController
class RecordingLaw:
    """A law that records every Observation it is given and answers with values derived from
    it, so each output port can be traced back to an input."""

    name = "recording"
    period_s = PERIOD

    def __init__(self, memory_size=3, qdot=None, memory=None):
        self.seen = []
        self.memories = []
        self._m = memory_size
        self._qdot = qdot
        self._memory = memory

    def memory_size(self):
        return self._m

    def initial_memory(self):
        return np.array([7.0, 8.0, 9.0])[: self._m]

    def command(self, obs, memory):
        self.seen.append(obs)
        self.memories.append(memory.copy())
        k = len(self.seen)
        qdot = obs.q * 0.1 * k if self._qdot is None else self._qdot
        new_memory = memory + 1.0 if self._memory is None else self._memory
        diag = np.arange(len(DIAGNOSTICS), dtype=float) + 100.0 * k
        return Command(qdot=np.asarray(qdot, float), memory=np.asarray(new_memory, float),
                       diagnostics=diag)


N = 8


def _inputs(rng=None, valid=0.9):
    """Distinct, non-trivial values on every controller input port."""
    rng = rng or np.random.default_rng(11)
    return {
        "uv": rng.uniform(100, 500, 2 * N),
        "uv_desired": rng.uniform(100, 500, 2 * N),
        "depth": rng.uniform(0.3, 0.6, N),
        "visible": np.array([1.0, 0.9, 0.6, 0.51, 0.49, 0.1, 0.0, 1.0]),
        "fundamental": np.arange(1.0, 10.0) / np.linalg.norm(np.arange(1.0, 10.0)),
        "epipolar_status": np.array([valid, 0.25, 0.75, 7.0]),
        "robot_state": np.r_[Q, [0.3, -0.2, 0.1, 0.05, -0.4, 0.6]],
        "camera_pose_error": np.array([0.01, -0.02, 0.03, 0.1, -0.2, 0.3]),
    }


def _controller(law, values, offset_s=1e-3):
    ctl = VisualServoController(law, N, offset_s=offset_s)
    ctx = ctl.CreateDefaultContext()
    for name, v in values.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    return ctl, ctx, Simulator(ctl, ctx)


def test_controller_delivers_every_input_to_the_law_and_every_output_to_its_port():
    law = RecordingLaw()
    v = _inputs()
    ctl, ctx, sim = _controller(law, v)
    sim.Initialize()
    np.testing.assert_array_equal(ctl.command_port.Eval(ctx), np.zeros(6))  # before frame 1
    np.testing.assert_array_equal(ctl.memory_port.Eval(ctx), [7.0, 8.0, 9.0])
    np.testing.assert_array_equal(ctl.diagnostics_port.Eval(ctx), np.zeros(len(DIAGNOSTICS)))
    sim.AdvanceTo(1.5e-3)
    assert len(law.seen) == 1
    obs = law.seen[0]
    np.testing.assert_array_equal(obs.uv, v["uv"].reshape(N, 2))  # rows (u_i, v_i)
    assert obs.uv[2, 1] == v["uv"][5]
    np.testing.assert_array_equal(obs.uv_desired, v["uv_desired"].reshape(N, 2))
    np.testing.assert_array_equal(obs.Z, v["depth"])
    np.testing.assert_array_equal(obs.visible, [True, True, True, True, False, False, False,
                                                True])  # > 0.5
    assert obs.visible.dtype == bool
    np.testing.assert_array_equal(obs.q, Q)
    np.testing.assert_array_equal(obs.v, v["robot_state"][6:])
    np.testing.assert_array_equal(obs.F, v["fundamental"].reshape(3, 3))  # row-major
    assert obs.F[0, 1] == v["fundamental"][1] and obs.F[1, 0] == v["fundamental"][3]
    assert obs.epipolar_valid is True  # status[valid] = 0.9
    np.testing.assert_array_equal(obs.camera_pose_error, v["camera_pose_error"])
    assert obs.t == pytest.approx(1e-3)
    np.testing.assert_array_equal(obs.qdot_prev, np.zeros(6))
    np.testing.assert_array_equal(law.memories[0], [7.0, 8.0, 9.0])
    # Outputs: the law's command, memory and diagnostics, held until the next frame.
    np.testing.assert_allclose(ctl.command_port.Eval(ctx), 0.1 * Q, rtol=1e-15)
    np.testing.assert_array_equal(ctl.memory_port.Eval(ctx), [8.0, 9.0, 10.0])
    np.testing.assert_array_equal(ctl.diagnostics_port.Eval(ctx),
                                  np.arange(len(DIAGNOSTICS)) + 100.0)
    sim.AdvanceTo(PERIOD)
    assert len(law.seen) == 1
    # Frame 2: the memory and the previous command come back to the law.
    ctl.GetInputPort("epipolar_status").FixValue(ctx, np.array([0.4, 0.0, 0.0, 8.0]))
    sim.AdvanceTo(PERIOD + 1.5e-3)
    assert len(law.seen) == 2
    obs2 = law.seen[1]
    np.testing.assert_array_equal(law.memories[1], [8.0, 9.0, 10.0])
    np.testing.assert_allclose(obs2.qdot_prev, 0.1 * Q, rtol=1e-15)
    assert obs2.epipolar_valid is False  # status[valid] = 0.4
    assert obs2.t == pytest.approx(PERIOD + 1e-3)
    np.testing.assert_allclose(ctl.command_port.Eval(ctx), 0.2 * Q, rtol=1e-15)
    np.testing.assert_array_equal(ctl.memory_port.Eval(ctx), [9.0, 10.0, 11.0])



def test_controller_runs_the_law_one_plant_step_after_each_frame_by_default():
    """The default offset is the plant's default step (1 ms, simulation.scenario): the law
    runs at t = k period + 1 ms, after the camera's sample at k period."""
    law = RecordingLaw()
    ctl = VisualServoController(law, N)
    ctx = ctl.CreateDefaultContext()
    for name, v in _inputs().items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.9e-3)
    assert law.seen == []
    sim.AdvanceTo(1.1e-3)
    assert [o.t for o in law.seen] == [pytest.approx(1e-3)]
    sim.AdvanceTo(PERIOD + 1.1e-3)
    assert [o.t for o in law.seen] == [pytest.approx(1e-3), pytest.approx(PERIOD + 1e-3)]

def test_controller_replaces_a_nonfinite_command_or_memory_and_flags_it():
    for qdot, memory, expect_qdot, expect_mem in (
        ([1.0, np.nan, 0, 0, 0, 0], [1.0, 2.0, 3.0], np.zeros(6), [1.0, 2.0, 3.0]),
        ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [1.0, np.inf, 3.0], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
         [7.0, 8.0, 9.0]),
    ):
        law = RecordingLaw(qdot=qdot, memory=memory)
        ctl, ctx, sim = _controller(law, _inputs())
        sim.AdvanceTo(1.5e-3)
        np.testing.assert_array_equal(ctl.command_port.Eval(ctx), expect_qdot)
        np.testing.assert_array_equal(ctl.memory_port.Eval(ctx), expect_mem)
        faults = Fault(int(ctl.diagnostics_port.Eval(ctx)[DIAG_INDEX["faults"]]))
        assert Fault.NONFINITE in faults
        # The law's own flags are kept (diagnostic 'faults' was 107 = 0b1101011).
        assert int(faults) == 107 | Fault.NONFINITE


@pytest.mark.parametrize("port", ["uv", "depth", "fundamental", "epipolar_status",
                                  "robot_state", "camera_pose_error"])
def test_controller_refuses_a_nonfinite_input_naming_the_port(port):
    v = _inputs()
    v[port] = v[port].copy()
    v[port][1] = np.nan
    ctl, ctx, sim = _controller(RecordingLaw(), v)
    with pytest.raises(NonFiniteInputError, match=f"input port '{port}'"):
        sim.AdvanceTo(1.5e-3)


# The real laws, each against an expectation built without the law's code.
def _real_inputs(F_valid=True):
    """The target seen from the camera at Q (current) and from a desired pose: pixels, depths,
    visibility, the F between them, a status, the arm state and the true pose error."""
    ref, X_WT, p_TM, p_WM = scene()
    X_WCd = ref.X_WC() @ RigidTransform(RollPitchYaw(0.04, -0.05, 0.08), [0.02, -0.015, 0.03])
    uv, Z = project_by_hand(CAM, ref.X_WC().GetAsMatrix4(), p_WM)
    uv_d, Z_d = project_by_hand(CAM, X_WCd.GetAsMatrix4(), p_WM)
    # The exact F of the two poses, K^-T [t]x R K^-1 (so that references built from the true
    # geometry and from the F input agree to rounding).
    Ki = np.linalg.inv(CAM.K)
    F = Ki.T @ _essential_by_hand(ref.X_WC(), X_WCd) @ Ki
    X_CdC = X_WCd.inverse() @ ref.X_WC()
    pose_err = np.r_[ref.X_WC().rotation().matrix().T
                     @ (ref.X_WC().translation() - X_WCd.translation()),
                     Rotation.from_matrix(X_CdC.rotation().matrix()).as_rotvec()]
    values = {
        "uv": uv.reshape(-1), "uv_desired": uv_d.reshape(-1), "depth": Z,
        "visible": np.ones(N), "fundamental": (F / np.linalg.norm(F)).reshape(-1),
        "epipolar_status": np.array([1.0 if F_valid else 0.0, 0.01, 0.0, 8.0]),
        "robot_state": np.r_[Q, [0.3, -0.2, 0.1, 0.05, -0.4, 0.6]],
        "camera_pose_error": pose_err,
    }
    return values, ref, X_WCd, p_WM, Z_d


def _kinematics():
    from models.kinematics import PumaKinematics

    return PumaKinematics()


def _run_once(law, values):
    ctl, ctx, sim = _controller(law, values)
    sim.AdvanceTo(1.5e-3)
    return (ctl.command_port.Eval(ctx).copy(), ctl.memory_port.Eval(ctx).copy(),
            ctl.diagnostics_port.Eval(ctx).copy(), (ctl, ctx, sim))


def _ibvs_twist_reference(values, ref, X_WCd, p_WM, gain, policy="current"):
    """-gain pinv(L) e with L by finite differences of the hand projection: at the current
    camera (current depths), at the desired camera (desired depths), or their mean."""
    L_cur = fd_interaction(CAM, ref.X_WC().GetAsMatrix4(), p_WM)
    L_des = fd_interaction(CAM, X_WCd.GetAsMatrix4(), p_WM)
    L = {"current": L_cur, "desired": L_des, "mean": 0.5 * (L_cur + L_des)}[policy]
    e = values["uv"] - values["uv_desired"]
    return -gain * np.linalg.pinv(L) @ e


@pytest.mark.parametrize("policy", ["current", "desired", "mean"])
def test_controller_with_ibvs_commands_the_twist_of_eq34_through_drakes_jacobian(policy):
    from controllers.ibvs import IbvsLaw

    values, ref, X_WCd, p_WM, Z_d = _real_inputs()
    law = IbvsLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5, depth_policy=policy)
    qdot, memory, diag, _ = _run_once(law, values)
    V_ref = _ibvs_twist_reference(values, ref, X_WCd, p_WM, 0.5, policy)
    # FD of the projection with h = 1e-6 is good to ~1e-9 relative; J is well conditioned.
    np.testing.assert_allclose(ref.J_C() @ qdot, V_ref, rtol=1e-6, atol=1e-9)
    assert memory.shape == (0,)
    assert diag[DIAG_INDEX["n_visible"]] == 8 and diag[DIAG_INDEX["faults"]] == 0
    e = (values["uv"] - values["uv_desired"]).reshape(-1, 2)
    assert diag[DIAG_INDEX["feature_error_px"]] == pytest.approx(
        np.sqrt(np.mean(np.sum(e**2, axis=1))), rel=1e-12)
    assert diag[DIAG_INDEX["jacobian_condition"]] == pytest.approx(np.linalg.cond(ref.J_C()),
                                                                   rel=1e-9)


def _essential_by_hand(X_WC: np.ndarray, X_WCd: np.ndarray) -> np.ndarray:
    """E = [t]x R for X_CdC = (R, t) (p_Cd = R p_C + t), unit Frobenius norm."""
    as4 = lambda X: X.GetAsMatrix4() if isinstance(X, RigidTransform) else X  # noqa: E731
    X = np.linalg.inv(as4(X_WCd)) @ as4(X_WC)
    t = X[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ X[:3, :3]
    return E / np.linalg.norm(E)


def _epipolar_rotation_reference(Fn0, ref, X_WCd, p_WM, h=1e-6):
    """RIVES phase 1 from scratch: e_i = x_i^T Fn x_i (current points on both sides) at the
    law's Fn0, and de/dw by central differences under small rotations of the camera, with
    Fn the essential matrix of the rotated camera (as the loop re-estimates it every frame;
    a rotation about C's centre keeps t, so ||[t]x R|| does not change)."""
    X0 = ref.X_WC().GetAsMatrix4()
    sign = np.sign(np.sum(_essential_by_hand(X0, X_WCd) * Fn0))

    def e_of(X_WC, Fn):
        uv, _ = project_by_hand(CAM, X_WC, p_WM)
        x = np.column_stack([(uv[:, 0] - CAM.cx) / CAM.fx, (uv[:, 1] - CAM.cy) / CAM.fy,
                             np.ones(len(uv))])
        return np.einsum("ni,ij,nj->n", x, Fn, x)

    def moved(i, sgn):
        X = twist_exp(X0, np.r_[0, 0, 0, sgn * h * np.eye(3)[i]])
        return e_of(X, sign * _essential_by_hand(X, X_WCd))

    J = np.column_stack([(moved(i, 1) - moved(i, -1)) / (2 * h) for i in range(3)])
    return e_of(X0, Fn0), J


def _Fn_of_input(values):
    """The F input in normalized coordinates, Fn = K^T F K / ||.|| (chapter Eq. 26)."""
    Fn = CAM.K.T @ values["fundamental"].reshape(3, 3) @ CAM.K
    return Fn / np.linalg.norm(Fn)


def test_controller_with_rives_phase1_rotates_by_the_epipolar_error_of_the_F_input():
    values, ref, X_WCd, p_WM, Z_d = _real_inputs()
    law = RivesLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5, switch_threshold=1e-6)
    qdot, memory, diag, _ = _run_once(law, values)
    e, J = _epipolar_rotation_reference(_Fn_of_input(values), ref, X_WCd, p_WM)
    w_ref = -0.5 * np.linalg.pinv(J) @ e
    V = ref.J_C() @ qdot
    np.testing.assert_allclose(V[:3], 0.0, atol=1e-12)  # phase 1: rotation only
    np.testing.assert_allclose(V[3:], w_ref, rtol=1e-6, atol=1e-10)
    assert np.linalg.norm(w_ref) > 1e-3  # non-trivial
    assert diag[DIAG_INDEX["phase"]] == 1 and diag[DIAG_INDEX["epipolar_valid"]] == 1
    assert RivesMemory(memory).phase == 1 and RivesMemory(memory).frame == 1
    assert RivesMemory(memory).e_norm == pytest.approx(np.linalg.norm(e), rel=1e-9)
    assert RivesMemory(memory).phi1_norm == pytest.approx(np.linalg.norm(w_ref) / 0.5, rel=1e-6)
    # The same law given another F turns the other way: the F input is what it uses.
    values2 = dict(values, fundamental=-values["fundamental"][[0, 3, 6, 1, 4, 7, 2, 5, 8]])
    qdot2, *_ = _run_once(RivesLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5), values2)
    assert np.linalg.norm(qdot2 - qdot) > 1e-3 * np.linalg.norm(qdot)


def test_controller_with_rives_uses_its_own_essential_when_the_status_says_F_is_invalid():
    """status valid = 0: the law ignores the F input and estimates E itself from the
    (noiseless) points: the command is phase 1's with E of the true poses."""
    values, ref, X_WCd, p_WM, Z_d = _real_inputs(F_valid=False)
    values["fundamental"] = np.arange(9.0) / np.linalg.norm(np.arange(9.0))  # garbage
    law = RivesLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5)
    qdot, memory, diag, _ = _run_once(law, values)
    E = _essential_by_hand(ref.X_WC().GetAsMatrix4(), X_WCd.GetAsMatrix4())
    e, J = _epipolar_rotation_reference(E, ref, X_WCd, p_WM)
    V = ref.J_C() @ qdot
    np.testing.assert_allclose(V[:3], 0.0, atol=1e-12)
    np.testing.assert_allclose(V[3:], -0.5 * np.linalg.pinv(J) @ e, rtol=1e-5, atol=1e-9)
    assert RivesMemory(memory).pencil_frames == 1 and diag[DIAG_INDEX["phase"]] == 1


def test_controller_with_rives_falls_back_to_ibvs_without_any_usable_F():
    """7 visible marks and status valid = 0: no F at all, so phase 3 (IBVS on the visible
    marks) latches at once, with the reason 'F invalid' and the time of the frame."""
    values, ref, X_WCd, p_WM, Z_d = _real_inputs(F_valid=False)
    values["visible"] = np.r_[np.ones(5), 0.0, np.ones(2)]
    law = RivesLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5)
    qdot, memory, diag, _ = _run_once(law, values)
    m = np.repeat(values["visible"] > 0.5, 2)
    L = fd_interaction(CAM, ref.X_WC().GetAsMatrix4(), p_WM)[m]
    V_ref = -0.5 * np.linalg.pinv(L) @ (values["uv"] - values["uv_desired"])[m]
    np.testing.assert_allclose(ref.J_C() @ qdot, V_ref, rtol=1e-6, atol=1e-9)
    assert diag[DIAG_INDEX["phase"]] == 3 and diag[DIAG_INDEX["epipolar_valid"]] == 0
    assert diag[DIAG_INDEX["n_visible"]] == 7
    faults = Fault(int(diag[DIAG_INDEX["faults"]]))
    assert Fault.EPIPOLAR_DEGENERATE in faults and Fault.FEW_VISIBLE in faults
    assert RivesMemory(memory).phase == 3 and RivesMemory(memory).final_reason == 2.0
    assert RivesMemory(memory).final_time_s == pytest.approx(1e-3)


@pytest.mark.parametrize("variant", ["egt", "vision"])
def test_controller_with_rives_phase2_translates_by_the_pose_error_or_the_image(variant):
    """Phase 2 (entered through the memory in the controller's state): the rotation stays
    phase 1's, the translation is -gain beta [2 p_CdC] from the camera_pose_error input
    (egt) or -gain beta L_v^+ (s - s*) with L_v the FD translational block (vision)."""
    values, ref, X_WCd, p_WM, Z_d = _real_inputs()
    law = RivesLaw(CAM, _kinematics(), Z_d, PERIOD, gain=0.5, variant=variant,
                   translation_gain=0.8, final_px=0.1)
    ctl, ctx, sim = _controller(law, values)
    mem = law.initial_memory()
    RivesMemory(mem).phase = 2.0
    ctl.set_memory(ctx, mem)
    sim.AdvanceTo(1.5e-3)
    qdot = ctl.command_port.Eval(ctx)
    diag = ctl.diagnostics_port.Eval(ctx)
    assert diag[DIAG_INDEX["phase"]] == 2
    e, J = _epipolar_rotation_reference(_Fn_of_input(values), ref, X_WCd, p_WM)
    w_ref = -0.5 * np.linalg.pinv(J) @ e
    if variant == "egt":
        v_ref = -0.5 * 0.8 * 2.0 * values["camera_pose_error"][:3]
    else:
        L = fd_interaction(CAM, ref.X_WC().GetAsMatrix4(), p_WM)
        v_ref = -0.5 * 0.8 * np.linalg.pinv(L[:, :3]) @ (values["uv"] - values["uv_desired"])
    V = ref.J_C() @ qdot
    np.testing.assert_allclose(V[3:], w_ref, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(V[:3], v_ref, rtol=1e-6, atol=1e-10)
    assert np.linalg.norm(v_ref) > 1e-3


def _numpy_gain(sd: dict, name: str, x: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """One gain network of the shipped factored checkpoint, written out in numpy from its
    state_dict: z = (x - in_mean) / in_std; two tanh layers; M = out_mean + out_scale * out."""
    p = {k[len(f"nets.{name}."):]: v.detach().numpy().astype(float) for k, v in sd.items()
         if k.startswith(f"nets.{name}.")}
    z = (x - p["in_mean"]) / p["in_std"]
    h = np.tanh(p["mlp.0.weight"] @ z + p["mlp.0.bias"])
    h = np.tanh(p["mlp.2.weight"] @ h + p["mlp.2.bias"])
    out = p["mlp.4.weight"] @ h + p["mlp.4.bias"]
    return (p["out_mean"] + p["out_scale"] * out).reshape(rows, cols)


@pytest.mark.parametrize("hidden", [(), (3,)])
def test_controller_with_the_shipped_ibvs_taught_network_matches_a_numpy_forward_pass(hidden):
    """qdot = M_J(sin, cos of q2..q5) G(q6)^-1 (-gain M_img([s, 1/Z, mask]) e), e zero at
    hidden marks, G(q6)^-1 the exact wrist roll (controllers.ann.inputs.wrist_roll_map): the
    gain networks (controllers.ann.law) recomputed by hand from their weights."""
    from common.paths import project_path
    from controllers.ann.law import AnnLaw

    path = project_path("controllers/ann/ibvs_taught.pt")
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["form"] == "factored" and ckpt["teacher"] == "ibvs"
    gain = ckpt["teacher_params"]["gain"]
    values, *_ = _real_inputs()
    mask = np.ones(N, bool)
    mask[list(hidden)] = False
    values["visible"] = mask.astype(float)
    law = AnnLaw.from_checkpoint(path, CAM, _kinematics(), PERIOD, N)
    ctl, ctx, sim = _controller(law, values)
    uv = values["uv"].reshape(-1, 2)
    uv_d = values["uv_desired"].reshape(-1, 2)
    s = np.column_stack([(uv[:, 0] - CAM.cx) / CAM.fx, (uv[:, 1] - CAM.cy) / CAM.fy])
    s_d = np.column_stack([(uv_d[:, 0] - CAM.cx) / CAM.fx, (uv_d[:, 1] - CAM.cy) / CAM.fy])
    e = np.where(mask[:, None], s - s_d, 0.0).reshape(-1)
    x_img = np.r_[np.where(mask[:, None], s, 0.0).reshape(-1),
                  np.where(mask, 1.0 / values["depth"], 0.0), mask.astype(float)]
    V = -gain * _numpy_gain(ckpt["state_dict"], "image", x_img, 6, 2 * N) @ e
    from controllers.ann.inputs import wrist_roll_map

    assert ckpt["network"]["nets"]["joint"]["n_in"] == 8  # q2..q5, the roll exact
    x_q = np.r_[np.sin(Q[1:5]), np.cos(Q[1:5])]
    kin = _kinematics()
    X_FC = np.linalg.inv(kin.X_WF(np.zeros(6))) @ kin.X_WC(np.zeros(6))
    expected = _numpy_gain(ckpt["state_dict"], "joint", x_q, 6, 6) @ wrist_roll_map(
        X_FC, Q[5]) @ V
    assert np.all(np.abs(expected) < VELOCITY_LIMITS)  # no shaping applies here
    sim.AdvanceTo(1.5e-3)
    qdot = ctl.command_port.Eval(ctx)
    np.testing.assert_allclose(qdot, expected, rtol=2e-5, atol=1e-7)  # float32: ~1e-6 rel.
    assert np.linalg.norm(qdot) > 1e-3
    diag = ctl.diagnostics_port.Eval(ctx)
    assert diag[DIAG_INDEX["n_visible"]] == N - len(hidden)
    assert not Fault(int(diag[DIAG_INDEX["faults"]])) & Fault.TARGET_LOST
    assert ctl.memory_port.Eval(ctx).shape == (0,)


def test_estimator_and_projector_refuse_nonfinite_inputs_naming_system_port_and_time():
    uv = np.linspace(100.0, 400.0, 16)
    for port in ("uv", "uv_desired"):
        est = EpipolarEstimator(8)
        ctx = est.CreateDefaultContext()
        values = {"uv": uv.copy(), "uv_desired": uv[::-1].copy(), "visible": np.ones(8)}
        values[port][3] = np.inf
        for name, v in values.items():
            est.GetInputPort(name).FixValue(ctx, v)
        with pytest.raises(NonFiniteInputError,
                           match=f"epipolar_estimator: input port '{port}'.*t = 0.0000 s"):
            est.fundamental_port.Eval(ctx)
    ref, X_WT, p_TM, _ = scene()
    state = ref.state()
    state[2] = np.nan  # q3
    proj = CameraFeatureProjector(CAM, p_TM, ref.camera_chain(), rate_hz=50.0)
    ctx = proj.CreateDefaultContext()
    proj.robot_state_port.FixValue(ctx, state)
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(X_WT))
    with pytest.raises(NonFiniteInputError, match=r"camera_feature_projector: input port "
                                                  r"'robot_state'.*indices \[2\].*t = 0.0000 s"):
        Simulator(proj, ctx).Initialize()
