"""PBVS (controllers/pbvs.py): the pose error from hand-built poses, the law's twist by hand,
its defining properties with the true pose on a free-flying camera (the centre moves on a
straight line, theta u decays as exp(-lambda t)), the PnP pose reproducing the true one,
bounded behaviour under pixel noise with the estimate, and the pose-unavailable status."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.base import DIAG_INDEX, Fault, Observation, faults_of
from controllers.pbvs import PbvsLaw, pbvs_twist, pose_error_from_target
from vision.marks import observe_marks
from vision.transforms import camera_pose_error, invert_pose, make_pose


def _rz(a):
    return Rotation.from_rotvec([0.0, 0.0, a]).as_matrix()


def test_pose_error_from_hand_built_target_poses():
    X_CdT = make_pose(np.eye(3), np.array([0.0, 0.0, 0.5]))
    # The target seen 0.1 m further right: the camera sits 0.1 m to the left of Cd.
    X_CT = make_pose(np.eye(3), np.array([0.1, 0.0, 0.5]))
    np.testing.assert_allclose(pose_error_from_target(X_CT, X_CdT), [-0.1, 0, 0, 0, 0, 0],
                               atol=1e-15)
    # The camera turned +0.3 rad about its axis, same centre: X_CT = [Rz(-0.3), (0, 0, 0.5)].
    X_CT = make_pose(_rz(-0.3), np.array([0.0, 0.0, 0.5]))
    np.testing.assert_allclose(pose_error_from_target(X_CT, X_CdT), [0, 0, 0, 0, 0, 0.3],
                               atol=1e-15)
    # Both: C = Cd moved by p = (0, 0, -0.2) (backwards) then turned 0.3 about z; p_CdC in C
    # is Rz(0.3)^T p = p (p along the axis).
    X_CdC = make_pose(_rz(0.3), np.array([0.0, 0.0, -0.2]))
    X_CT = invert_pose(X_CdC) @ X_CdT
    np.testing.assert_allclose(pose_error_from_target(X_CT, X_CdT), [0, 0, -0.2, 0, 0, 0.3],
                               atol=1e-14)


def test_pbvs_twist_by_hand():
    e = np.array([0.1, -0.2, 0.05, 0.0, 0.0, 0.3])
    np.testing.assert_allclose(pbvs_twist(e, 2.0), [-0.2, 0.4, -0.1, 0.0, 0.0, -0.6])


def _free_camera(law, X_TC0, X_TCd, steps, dt, p_TM, camera, noise=0.0, seed=0):
    """Integrate a free-flying camera under the law's twist (body frame, first order in dt).
    Returns the camera poses X_TC (steps + 1, 4, 4) and the twists."""
    rng = np.random.default_rng(seed)
    X = X_TC0.copy()
    mem = law.initial_memory()
    uv_d, _, _ = observe_marks(camera, X_TCd, np.eye(4), p_TM)
    poses, twists = [X.copy()], []
    for _ in range(steps):
        uv, Z, vis = observe_marks(camera, X, np.eye(4), p_TM)
        uv = uv + noise * rng.standard_normal(uv.shape)
        obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis, q=np.zeros(6),
                          camera_pose_error=camera_pose_error(X, X_TCd))
        V, mem = law.twist(obs, mem, np.zeros(len(DIAG_INDEX)))
        assert V is not None
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(V[3:] * dt).as_matrix()
        D[:3, 3] = V[:3] * dt
        X = X @ D
        poses.append(X.copy())
        twists.append(V)
    return np.array(poses), np.array(twists)


@pytest.fixture
def free_setup(case_task, kin):
    X_TCd = case_task.X_TCd
    # A start 12 cm back and aside, turned 60 deg about an axis near the optical axis (all
    # marks stay in view along the straight path).
    axis = np.array([0.15, -0.1, 0.98]) / np.linalg.norm([0.15, -0.1, 0.98])
    R = Rotation.from_rotvec(np.deg2rad(60.0) * axis).as_matrix()
    X_CdC = make_pose(R, np.array([-0.02, 0.02, -0.12]))
    return X_TCd, X_TCd @ X_CdC


def test_true_pose_pbvs_moves_the_centre_on_a_straight_line_and_theta_u_decays_exponentially(
        case_task, kin, free_setup):
    X_TCd, X_TC0 = free_setup
    lam, dt, steps = 2.0, 1e-3, 1500
    law = PbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s,
                  case_task.p_TM, invert_pose(X_TCd), gain=lam, pose="ground_truth")
    poses, _ = _free_camera(law, X_TC0, X_TCd, steps, dt, case_task.p_TM, case_task.camera)
    # Camera centre in Cd: straight towards the origin, |c*t_c| = |c*t_c(0)| exp(-lam t).
    p = np.array([(invert_pose(X_TCd) @ X)[:3, 3] for X in poses])
    u = p[0] / np.linalg.norm(p[0])
    off_line = np.linalg.norm(p - np.outer(p @ u, u), axis=1)
    assert off_line.max() < 1e-3 * np.linalg.norm(p[0])
    t = dt * np.arange(steps + 1)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), np.linalg.norm(p[0]) * np.exp(-lam * t),
                               rtol=5e-3, atol=1e-6)
    th = np.array([np.linalg.norm(camera_pose_error(X, X_TCd)[3:]) for X in poses])
    np.testing.assert_allclose(th, th[0] * np.exp(-lam * t), rtol=5e-3, atol=1e-6)


def test_the_pnp_pose_gives_the_true_pose_twist_on_a_clean_frame(case_task, kin, free_setup):
    X_TCd, X_TC = free_setup
    args = (case_task.camera, kin, case_task.Z_desired, case_task.period_s, case_task.p_TM,
            invert_pose(X_TCd))
    est, true = PbvsLaw(*args, gain=2.0), PbvsLaw(*args, gain=2.0, pose="ground_truth")
    uv, Z, vis = observe_marks(case_task.camera, X_TC, np.eye(4), case_task.p_TM)
    uv_d, _, _ = observe_marks(case_task.camera, X_TCd, np.eye(4), case_task.p_TM)
    obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis, q=np.zeros(6),
                      camera_pose_error=camera_pose_error(X_TC, X_TCd))
    d = np.zeros(len(DIAG_INDEX))
    V_est, mem = est.twist(obs, est.initial_memory(), d)
    V_true, _ = true.twist(obs, true.initial_memory(), d)
    np.testing.assert_allclose(V_est, V_true, atol=1e-8)
    np.testing.assert_allclose(V_true, -2.0 * camera_pose_error(X_TC, X_TCd), atol=1e-15)
    # The memory holds the estimate X_CT (warm start of the next frame) and its valid flag.
    assert est.memory_size() == 13 and mem[12] == 1.0
    np.testing.assert_allclose(mem[:12].reshape(3, 4), invert_pose(X_TC)[:3], atol=1e-9)
    assert faults_of(d) == Fault.NONE


def test_estimated_pose_pbvs_stays_bounded_and_converges_under_pixel_noise(
        case_task, kin, free_setup):
    """0.5 px noise, PnP every step: the pose error shrinks from 12 cm / 60 deg to the noise
    floor and the twist stays bounded (no jump from a bad estimate)."""
    X_TCd, X_TC0 = free_setup
    law = PbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s,
                  case_task.p_TM, invert_pose(X_TCd), gain=2.0)
    poses, twists = _free_camera(law, X_TC0, X_TCd, 150, 0.02, case_task.p_TM,
                                 case_task.camera, noise=0.5, seed=3)
    e0 = camera_pose_error(poses[0], X_TCd)
    e_end = np.array([camera_pose_error(X, X_TCd) for X in poses[-20:]])
    assert np.abs(e_end[:, :3]).max() < 3e-3 and np.abs(e_end[:, 3:]).max() < 5e-3
    assert np.abs(twists).max() <= 2.0 * np.abs(e0).max() * 1.05


def test_a_pose_it_cannot_estimate_is_a_status_not_an_exception(case_task, kin):
    """5 marks and no previous pose (PnP's DLT needs 6): POSE_UNAVAILABLE, zero rates, the
    warm start cleared; 3 marks: TARGET_LOST."""
    law = PbvsLaw(case_task.camera, kin, case_task.Z_desired, case_task.period_s,
                  case_task.p_TM, invert_pose(case_task.X_TCd))
    q = case_task.q0
    uv, Z, vis = observe_marks(case_task.camera, kin.X_WC(q), case_task.X_WT0, case_task.p_TM)
    five = vis.copy()
    five[:3] = False
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=five, q=q)
    cmd = law.command(obs, law.initial_memory())
    assert faults_of(cmd.diagnostics) & Fault.POSE_UNAVAILABLE
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    np.testing.assert_array_equal(cmd.memory, np.zeros(13))
    # With last frame's pose as a warm start, 5 marks suffice.
    full = law.command(Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                                   q=q), law.initial_memory())
    warm = law.command(obs, full.memory)
    assert not faults_of(warm.diagnostics) & Fault.POSE_UNAVAILABLE
    np.testing.assert_allclose(warm.qdot, full.qdot, atol=1e-7)
    three = vis.copy()
    three[:5] = False
    lost = law.command(Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=three,
                                   q=q), full.memory)
    assert faults_of(lost.diagnostics) & Fault.TARGET_LOST
    assert lost.diagnostics[DIAG_INDEX["n_visible"]] == 3
    np.testing.assert_array_equal(lost.qdot, np.zeros(6))


def test_bad_parameters_are_refused_by_name(case_task, kin):
    args = (case_task.camera, kin, case_task.Z_desired, case_task.period_s, case_task.p_TM,
            invert_pose(case_task.X_TCd))
    with pytest.raises(ValueError, match="pose 'guess'"):
        PbvsLaw(*args, pose="guess")
    with pytest.raises(ValueError, match="gain"):
        PbvsLaw(*args, gain=0.0)


def test_the_desired_pose_is_taught_by_showing_so_a_calibration_error_keeps_the_goal(
        case_task, kin):
    """With the true intrinsics the PnP desired pose is the true one. With 5 % intrinsics
    error, at the desired camera pose (image = desired image) the law with the taught pose
    commands zero, while the same law given the true X_CdT drives the camera away."""
    from controllers.pbvs import desired_pose_from_image

    p, cam = case_task.p_TM, case_task.camera
    X_CdT = invert_pose(case_task.X_TCd)
    np.testing.assert_allclose(desired_pose_from_image(p, case_task.uv_desired, cam), X_CdT,
                               atol=1e-9)
    wrong = cam.with_intrinsics_error(np.array([0.05, -0.05, 0.05, -0.05]))
    taught = desired_pose_from_image(p, case_task.uv_desired, wrong)
    q = case_task.q_desired
    uv, Z, vis = observe_marks(cam, kin.X_WC(q), case_task.X_WT0, p)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=q)
    args = (wrong, kin, case_task.Z_desired, case_task.period_s, p)
    at_goal = PbvsLaw(*args, taught).twist(obs, np.zeros(13), np.zeros(len(DIAG_INDEX)))[0]
    biased = PbvsLaw(*args, X_CdT).twist(obs, np.zeros(13), np.zeros(len(DIAG_INDEX)))[0]
    np.testing.assert_allclose(at_goal, 0.0, atol=1e-8)
    assert np.abs(biased).max() > 1e-2
    with pytest.raises(ValueError, match="desired image"):
        desired_pose_from_image(p, case_task.uv_desired, wrong, max_rms_px=1.0)
