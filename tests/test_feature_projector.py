"""CameraFeatureProjector against the plant's camera pose and hand-checked projections."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator

from diagrams.feature_projector import CameraFeatureProjector
from diagrams.ports import NonFiniteInputError
from models.kinematics import RevoluteChain
from models.puma560 import add_puma560
from vision.camera import PinholeCamera
from vision.marks import measure_marks, observe_marks

CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


def test_observe_marks_hand_checked():
    # Camera at the world origin looking along world +z (Drake's camera convention).
    X_WC = np.eye(4)
    X_WT = np.eye(4)
    X_WT[:3, 3] = [0.0, 0.0, 0.5]
    p_TM = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, -0.05, 0.5], [0.0, 0.0, -1.0],
                     [1.0, 0.0, 0.0]])
    uv, Z, vis = observe_marks(CAM, X_WC, X_WT, p_TM)
    np.testing.assert_allclose(uv[0], [320.0, 240.0])
    np.testing.assert_allclose(uv[1], [320.0 + 800.0 * 0.1 / 0.5, 240.0])
    np.testing.assert_allclose(uv[2], [320.0, 240.0 - 780.0 * 0.05 / 1.0])
    np.testing.assert_allclose(Z[:3], [0.5, 0.5, 1.0])
    assert Z[3] < 0 and not vis[3], "a mark behind the camera must be flagged"
    assert not vis[4], "a mark outside the image (u = 1920 px) must be flagged"
    assert vis[:3].all()
    assert np.all(np.isfinite(uv)), "behind-camera marks still give finite pixels"


def test_observe_marks_hand_checked_with_rotated_camera_and_target():
    """Camera at (1, 2, 0.5) looking along world +x (x_C = -y_W, y_C = -z_W, z_C = x_W),
    target turned 90 deg about world z at (1.5, 1.9, 0.45). By hand: p_C = R_WC^T (p_W - p_WC)
    and p_W = R_WT p_T + p_WT. A transposed R_WC or R_WT moves both marks."""
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    X_WC[:3, 3] = [1.0, 2.0, 0.5]
    X_WT = np.eye(4)
    X_WT[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # Rz(90 deg)
    X_WT[:3, 3] = [1.5, 1.9, 0.45]
    p_TM = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.05]])
    uv, Z, vis = observe_marks(CAM, X_WC, X_WT, p_TM)
    # Mark 0: p_W - p_WC = (0.5, -0.1, -0.05) -> p_C = (0.1, 0.05, 0.5).
    np.testing.assert_allclose(uv[0], [320.0 + 800.0 * 0.1 / 0.5, 240.0 + 780.0 * 0.05 / 0.5])
    # Mark 1: R_WT (0.1, 0, 0) = (0, 0.1, 0) -> p_W - p_WC = (0.5, 0, -0.05) -> p_C = (0, .05, .5).
    np.testing.assert_allclose(uv[1], [320.0, 240.0 + 780.0 * 0.05 / 0.5])
    # Mark 2: (0, 0, 0.05) stays vertical -> p_W - p_WC = (0.5, -0.1, 0) -> p_C = (0.1, 0, 0.5).
    np.testing.assert_allclose(uv[2], [320.0 + 800.0 * 0.1 / 0.5, 240.0])
    np.testing.assert_allclose(Z, [0.5, 0.5, 0.5])
    assert vis.all()


def test_noise_is_seeded_per_frame():
    X_WT = np.eye(4)
    X_WT[:3, 3] = [0.0, 0.0, 0.5]
    p = np.random.default_rng(0).uniform(-0.05, 0.05, (200, 3))
    a = measure_marks(CAM, np.eye(4), X_WT, p, 0.5, seed=3, frame_index=7)[0]
    b = measure_marks(CAM, np.eye(4), X_WT, p, 0.5, seed=3, frame_index=7)[0]
    c = measure_marks(CAM, np.eye(4), X_WT, p, 0.5, seed=3, frame_index=8)[0]
    clean = observe_marks(CAM, np.eye(4), X_WT, p)[0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert 0.4 < np.std(a - clean) < 0.6


def plant_camera_pose(q) -> RigidTransform:
    """X_WC of the URDF's camera frame from a plant of its own (independent of the projector)."""
    plant = MultibodyPlant(0.0)
    add_puma560(plant)
    plant.Finalize()
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, q)
    return plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("camera"))


def _projector_with_plant(q, X_WT, **kwargs):
    plant = MultibodyPlant(0.0)
    model = add_puma560(plant)
    plant.Finalize()
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, model, q)
    p_TM = np.array([[0.02, -0.03, 0.0], [-0.04, 0.01, 0.03], [0.0, 0.0, -0.02]])
    chain = RevoluteChain.of_plant(plant, plant.GetFrameByName("camera"))
    proj = CameraFeatureProjector(CAM, p_TM, chain, rate_hz=50.0, **kwargs)
    ctx = proj.CreateDefaultContext()
    proj.robot_state_port.FixValue(ctx, plant.GetPositionsAndVelocities(pc, model))
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(RigidTransform(X_WT)))
    X_WCam = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("camera"))
    return proj, ctx, p_TM, X_WCam


def test_projector_agrees_with_plant_camera_frame():
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    # Put the target 0.4 m in front of the plant's camera frame, tilted.
    X_WCam = plant_camera_pose(q)
    X_WT = X_WCam @ RigidTransform(RollPitchYaw(0.2, -0.1, 0.3), [0.01, 0.02, 0.4])
    proj, ctx, p_TM, X_WCam2 = _projector_with_plant(q, X_WT.GetAsMatrix4())
    simulator = Simulator(proj, ctx)
    simulator.Initialize()
    uv = proj.uv_port.Eval(ctx).reshape(-1, 2)
    Z = proj.depth_port.Eval(ctx)
    # Independent: transform by Drake's RigidTransform and apply K by hand.
    p_CM = (X_WCam.inverse() @ X_WT).multiply(p_TM.T).T
    np.testing.assert_allclose(Z, p_CM[:, 2], atol=1e-12)
    np.testing.assert_allclose(uv[:, 0], 800.0 * p_CM[:, 0] / p_CM[:, 2] + 320.0, atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], 780.0 * p_CM[:, 1] / p_CM[:, 2] + 240.0, atol=1e-9)
    np.testing.assert_array_equal(proj.visible_port.Eval(ctx), [1.0, 1.0, 1.0])


def test_frame_is_held_between_samples_and_latency_delays():
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WCam = plant_camera_pose(q)
    X_WT = (X_WCam @ RigidTransform([0.0, 0.0, 0.4])).GetAsMatrix4()
    for latency in (0, 2):
        proj, ctx, _, _ = _projector_with_plant(q, X_WT, noise_px=1.0, latency_frames=latency,
                                                seed=5)
        sim = Simulator(proj, ctx)
        sim.Initialize()
        frames = []
        for k in range(1, 6):
            sim.AdvanceTo(k * 0.02 - 0.005)
            held = proj.uv_port.Eval(ctx).copy()
            sim.AdvanceTo(k * 0.02 - 0.001)
            np.testing.assert_array_equal(proj.uv_port.Eval(ctx), held)  # held within a frame
            frames.append(held)
        if latency == 0:
            no_latency = frames
        else:
            # With 2 frames of latency the output at frame k is the frame taken at k - 2.
            np.testing.assert_array_equal(frames[3], no_latency[1])
            np.testing.assert_array_equal(frames[4], no_latency[2])



def test_dropout_repeats_last_frame_without_stalling_the_latency_pipeline():
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WCam = plant_camera_pose(q)
    X_WT = (X_WCam @ RigidTransform([0.0, 0.0, 0.4])).GetAsMatrix4()

    def frames(**kw):
        proj, ctx, _, _ = _projector_with_plant(q, X_WT, noise_px=1.0, seed=9, **kw)
        sim = Simulator(proj, ctx)
        sim.Initialize()
        out = []
        for k in range(1, 12):
            sim.AdvanceTo(k * 0.02 + 0.001)  # just after frame k
            out.append(proj.uv_port.Eval(ctx).copy())
        return proj, out

    _, clean = frames()  # clean[k - 1] is frame k (noise makes every frame distinct)
    proj, lagged = frames(latency_frames=1, dropout=0.4)
    dropped = [k for k in range(1, 12)
               if np.random.default_rng([proj.seed, k, 1]).random() < 0.4]
    assert dropped, "the seed must drop some frames for this test"
    delivered = {0: None}
    last = None
    for k in range(1, 12):
        last = k if k not in dropped else last
        delivered[k] = last
    for k in range(2, 12):  # with 1 frame of latency, frame k shows what was delivered at k-1
        src = delivered[k - 1]
        if src is None:
            continue
        np.testing.assert_array_equal(lagged[k - 1], clean[src - 1], err_msg=f"frame {k}")


def _clean_uv(X_WCam, X_WT, p_TM):
    """The marks' pixels by hand: Drake's RigidTransform to the camera frame, then K."""
    p_CM = (X_WCam.inverse() @ RigidTransform(X_WT)).multiply(p_TM.T).T
    return np.column_stack([800.0 * p_CM[:, 0] / p_CM[:, 2] + 320.0,
                            780.0 * p_CM[:, 1] / p_CM[:, 2] + 240.0])


def test_projector_noise_is_each_frames_seeded_draw_with_the_default_seed():
    """Pixel noise of frame k is default_rng([seed, k]).normal(0, noise_px) (seed 0 by
    default), from the first (initialization) frame on; the next frames draw k = 1, 2."""
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WT = (plant_camera_pose(q) @ RigidTransform([0.0, 0.0, 0.4])).GetAsMatrix4()
    proj, ctx, p_TM, X_WCam = _projector_with_plant(q, X_WT, noise_px=0.5)
    clean = _clean_uv(X_WCam, X_WT, p_TM)
    sim = Simulator(proj, ctx)
    sim.Initialize()
    for k in (0, 1, 2):
        if k:
            sim.AdvanceTo(k * 0.02 + 1e-4)
        noise = np.random.default_rng([0, k]).normal(0.0, 0.5, (3, 2))
        # 1e-9 px: the rounding of a projection at 0.4 m (as the other tests here).
        np.testing.assert_allclose(proj.uv_port.Eval(ctx).reshape(-1, 2), clean + noise,
                                   atol=1e-9)


def test_projector_refuses_a_nonfinite_target_pose_naming_the_port_and_the_frame_time():
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WT = (plant_camera_pose(q) @ RigidTransform([0.0, 0.0, 0.4])).GetAsMatrix4()
    proj, ctx, _, _ = _projector_with_plant(q, X_WT)
    sim = Simulator(proj, ctx)
    sim.AdvanceTo(1e-3)  # finite until the frame at t = 0.02
    bad = X_WT.copy()
    bad[1, 3] = np.nan
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(RigidTransform(bad)))
    with pytest.raises(NonFiniteInputError,
                       match="camera_feature_projector: input port 'X_WT'.*t = 0.0200 s"):
        sim.AdvanceTo(0.02 + 1e-6)


def test_projector_with_latency_delivers_the_first_frame_until_its_pipeline_fills():
    """latency 2: from initialization until frame 2 the output is the first frame (frame 0,
    never zeros); after frame k >= 2 it is frame k - 2 (each with its own seeded noise)."""
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WT = (plant_camera_pose(q) @ RigidTransform([0.0, 0.0, 0.4])).GetAsMatrix4()
    proj, ctx, p_TM, X_WCam = _projector_with_plant(q, X_WT, noise_px=0.5, latency_frames=2,
                                                    seed=3)
    clean = _clean_uv(X_WCam, X_WT, p_TM)
    Z = (X_WCam.inverse() @ RigidTransform(X_WT)).multiply(p_TM.T).T[:, 2]
    sim = Simulator(proj, ctx)
    sim.Initialize()
    for k in (None, 0, 1, 2, 3, 4):
        if k is not None:
            sim.AdvanceTo(k * 0.02 + 1e-4)
        j = 0 if k is None else max(k - 2, 0)
        noise = np.random.default_rng([3, j]).normal(0.0, 0.5, (3, 2))
        np.testing.assert_allclose(proj.uv_port.Eval(ctx).reshape(-1, 2), clean + noise,
                                   atol=1e-9, err_msg=f"after frame {k}")
        np.testing.assert_allclose(proj.depth_port.Eval(ctx), Z, atol=1e-12)
        np.testing.assert_array_equal(proj.visible_port.Eval(ctx), np.ones(3))


def test_projector_follows_a_target_that_moves_between_frames():
    """The marks' world positions are kept while X_WT is unchanged: a new X_WT must give the
    new target's projection (against Drake's transforms and K by hand), and the old one's
    back again."""
    q = np.array([0.1, 0.6, -2.9, 0.2, -0.5, 1.4])
    X_WCam = plant_camera_pose(q)
    poses = [(X_WCam @ RigidTransform(RollPitchYaw(0.1 * k, -0.2, 0.05), [0.01 * k, 0.0, 0.4]))
             .GetAsMatrix4() for k in range(3)]
    proj, ctx, p_TM, X_WCam2 = _projector_with_plant(q, poses[0])
    for X_WT in poses + poses[:1]:
        proj.target_pose_port.FixValue(ctx, AbstractValue.Make(RigidTransform(X_WT)))
        uv, Z, vis = proj.capture(ctx)
        np.testing.assert_allclose(uv, _clean_uv(X_WCam2, X_WT, p_TM), atol=1e-9)
        np.testing.assert_array_equal(vis, [True, True, True])


def test_the_servo_diagrams_projector_sees_the_plants_camera_frame(case_task, kin):
    """In the built servo diagram the projector's camera pose is the simulated plant's camera
    frame (link6's pose times the URDF's camera mount, from Drake) at the arm's posture: its
    state port is wired to the arm and its chain read from that plant."""
    from controllers.ibvs import IbvsLaw
    from models.puma560 import camera_mount
    from simulation.servo import build_servo_diagram

    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s)
    servo = build_servo_diagram(case_task, law)
    root = servo.diagram.CreateDefaultContext()
    projector = next(s for s in servo.diagram.GetSystems()
                     if isinstance(s, CameraFeatureProjector))
    plant_context = servo.plant.GetMyMutableContextFromRoot(root)
    link6 = servo.plant.GetBodyByName("link6", servo.model)
    for q in (case_task.q0, np.array([0.4, -0.3, 0.2, -1.0, 0.7, 2.0])):
        servo.plant.SetPositions(plant_context, servo.model, q)
        X_WC = servo.plant.EvalBodyPoseInWorld(plant_context, link6).GetAsMatrix4() \
            @ camera_mount()
        np.testing.assert_allclose(projector.X_WC(projector.GetMyContextFromRoot(root)), X_WC,
                                   rtol=0, atol=1e-14)
    # The pose error's post-run path (ServoDiagram.camera_pose_errors) uses the same pose:
    # its translation part is p_CdC in C, R_WC^T (p_WC - p_WCd), by hand.
    X_WT = RigidTransform(case_task.X_WT0)
    X_WCd = (X_WT @ RigidTransform(case_task.X_TCd)).GetAsMatrix4()
    pose_vector = np.r_[X_WT.translation(), RollPitchYaw(X_WT.rotation()).vector()]
    got = servo.camera_pose_errors(q[None, :], pose_vector[None, :])[0]
    np.testing.assert_allclose(got[:3], X_WC[:3, :3].T @ (X_WC[:3, 3] - X_WCd[:3, 3]),
                               rtol=0, atol=1e-12)
