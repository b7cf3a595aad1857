"""Tests of models/kinematics.py (PumaKinematics and the DLS helpers).

Forward kinematics references come from an independent standard-DH chain written here.
"""

from __future__ import annotations

import numpy as np
import pytest
from puma_reference import LIMITS_RAD, dh_chain, random_configurations
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.spatial.transform import Rotation

from models import (
    QN,
    QR,
    QS,
    QZ,
    PumaKinematics,
    add_puma560,
    condition_number,
    damped_pinv,
    dls_damping,
    manipulability,
)

X_6C = np.array([[1, 0, 0, 0], [0, 1, 0, 0.03], [0, 0, 1, 0.06], [0, 0, 0, 1]], dtype=float)


def dh_fk(q) -> np.ndarray:
    """Independent standard-DH forward kinematics, T_06."""
    return dh_chain(q)[-1]


def fd_jacobian_in_frame(fk, q, h=1e-6) -> np.ndarray:
    """Central finite differences of X_WE(q): rows [v_WE_E; w_WE_E] (expressed in E).

    Angular part via the log map: w_W ~ log(R(q+h) R(q-h)^T) / (2h).
    """
    R0 = fk(q)[:3, :3]
    J = np.zeros((6, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        Xp, Xm = fk(q + dq), fk(q - dq)
        v_W = (Xp[:3, 3] - Xm[:3, 3]) / (2 * h)
        w_W = Rotation.from_matrix(Xp[:3, :3] @ Xm[:3, :3].T).as_rotvec() / (2 * h)
        J[:3, j] = R0.T @ v_W
        J[3:, j] = R0.T @ w_W
    return J


def random_q(n, seed=7):
    return random_configurations(n, seed)


CONFIGS = [QZ, QR, QS, QN] + list(random_q(20))


@pytest.fixture(scope="module")
def kin():
    return PumaKinematics()


def test_poses_match_dh(kin):
    for q in CONFIGS:
        np.testing.assert_allclose(kin.X_WF(q), dh_fk(q), atol=1e-9)
        np.testing.assert_allclose(kin.X_WC(q), dh_fk(q) @ X_6C, atol=1e-9)
        np.testing.assert_allclose(kin.pose(q, "flange"), dh_fk(q), atol=1e-9)
        np.testing.assert_allclose(kin.pose(q), kin.X_WC(q), atol=0)


def test_camera_jacobian_against_finite_differences(kin):
    for q in CONFIGS:
        J_fd = fd_jacobian_in_frame(lambda x: dh_fk(x) @ X_6C, q)
        np.testing.assert_allclose(kin.J_C(q), J_fd, atol=1e-7)


def test_flange_jacobian_against_finite_differences(kin):
    for q in CONFIGS[:10]:
        J_fd = fd_jacobian_in_frame(dh_fk, q)
        np.testing.assert_allclose(kin.J_F(q), J_fd, atol=1e-7)
        np.testing.assert_allclose(kin.jacobian(q, "flange"), J_fd, atol=1e-7)


def test_drake_spatial_jacobian_world_frame_against_finite_differences():
    """Drake's CalcJacobianSpatialVelocity (rows w; v, expressed in W) vs FD of the DH chain."""
    plant = MultibodyPlant(time_step=0.0)
    add_puma560(plant)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    W = plant.world_frame()
    for q in CONFIGS[:10]:
        plant.SetPositions(context, q)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV,
                                              plant.GetFrameByName("link6"), np.zeros(3), W, W)
        J_in_6 = fd_jacobian_in_frame(dh_fk, q)
        R = dh_fk(q)[:3, :3]
        np.testing.assert_allclose(J[3:], R @ J_in_6[:3], atol=1e-7)
        np.testing.assert_allclose(J[:3], R @ J_in_6[3:], atol=1e-7)


def test_jacobian_row_order_is_linear_then_angular(kin):
    # Joint 6 spins the camera about its own z axis (z_C = z_6) with the camera offset
    # (0, 0.03) from the axis: w_C = (0, 0, 1) and v_C = w x r = (-0.03, 0, 0).
    J = kin.J_C(QN)
    np.testing.assert_allclose(J[:, 5], [-0.03, 0, 0, 0, 0, 1], atol=1e-12)


def test_camera_pose_and_jacobian_consistent(kin):
    for q in CONFIGS[:6]:
        X, J = kin.camera_pose_and_jacobian(q)
        np.testing.assert_array_equal(X, kin.X_WC(q))
        np.testing.assert_array_equal(J, kin.J_C(q))
        X2, J2 = kin.pose_and_jacobian(q, "camera")  # the plant's (J_C: the compiled chain)
        np.testing.assert_array_equal(X2, X)
        np.testing.assert_allclose(J2, J, rtol=0, atol=1e-14)


def test_cache_follows_in_place_mutation(kin):
    q = QN.copy()
    X1 = kin.X_WC(q)
    q[0] += 0.3
    X2 = kin.X_WC(q)
    np.testing.assert_allclose(X2, dh_fk(q) @ X_6C, atol=1e-9)
    assert not np.allclose(X1, X2)


def test_frame_name_option_and_errors():
    flange = PumaKinematics(frame_name="flange")
    assert flange.frame_name == "flange"
    np.testing.assert_allclose(flange.pose(QR), dh_fk(QR), atol=1e-9)
    np.testing.assert_allclose(flange.jacobian(QR), flange.J_F(QR), atol=0)
    with pytest.raises(ValueError, match="unknown frame 'tool'"):
        PumaKinematics(frame_name="tool")
    with pytest.raises(ValueError, match="shape"):
        flange.pose(np.zeros(5))


def test_joint_limits_property(kin):
    np.testing.assert_allclose(kin.joint_limits, LIMITS_RAD, atol=1e-12)
    assert kin.joint_limits.shape == (6, 2)
    assert kin.within_limits(QN)
    assert not kin.within_limits([3.0, 0, 0, 0, 0, 0])


def test_wrist_singularity_detected(kin):
    q = QN.copy()
    q[4] = 0.0  # q5 = 0: z3 and z5 aligned
    J = kin.J_C(q)
    assert np.linalg.svd(J, compute_uv=False)[-1] < 1e-12
    assert condition_number(J) > 1e10
    assert manipulability(J) < 1e-12
    assert manipulability(kin.J_C(QN)) > 1e-4


# ----------------------------------------------------------------------------- helpers
def test_damped_pinv_formula():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(6, 6))
    d = 0.1
    expected = J.T @ np.linalg.inv(J @ J.T + d**2 * np.eye(6))
    np.testing.assert_allclose(damped_pinv(J, d), expected, atol=1e-12)
    np.testing.assert_allclose(damped_pinv(J, 0.0), np.linalg.inv(J), atol=1e-10)
    # Non-square (e.g. 4 image-feature rows) and singular inputs.
    J4 = rng.normal(size=(4, 6))
    np.testing.assert_allclose(damped_pinv(J4, d),
                               J4.T @ np.linalg.inv(J4 @ J4.T + d**2 * np.eye(4)), atol=1e-12)
    Js = J.copy()
    Js[:, 0] = 0.0
    assert np.all(np.isfinite(damped_pinv(Js, 0.0)))
    with pytest.raises(ValueError):
        damped_pinv(J, -1.0)


def test_manipulability_and_condition_number():
    J = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert manipulability(J) == pytest.approx(720.0)
    assert condition_number(J) == pytest.approx(6.0)
    J[5, 5] = 0.0
    assert condition_number(J) == float("inf")
    assert manipulability(J) == 0.0


def test_dls_damping():
    eps, dmax = 0.05, 0.2
    assert dls_damping(0.1, eps, dmax) == 0.0
    assert dls_damping(eps, eps, dmax) == 0.0
    assert dls_damping(0.0, eps, dmax) == pytest.approx(dmax)
    s = 0.03
    assert dls_damping(s, eps, dmax) ** 2 == pytest.approx((1 - (s / eps) ** 2) * dmax**2)
    # Monotone non-increasing in sigma and continuous at the threshold.
    sig = np.linspace(0, 0.08, 200)
    d = np.array([dls_damping(x, eps, dmax) for x in sig])
    assert np.all(np.diff(d) <= 1e-15)
    assert dls_damping(eps * (1 - 1e-9), eps, dmax) < 1e-3
    with pytest.raises(ValueError):
        dls_damping(0.1, 0.0, dmax)


def test_compiled_camera_jacobian_equals_the_plants_to_rounding(kin):
    """J_C (the compiled chain) against the plant's CalcJacobianSpatialVelocity, and the
    chain's pose against the plant's X_WC, on 500 postures over the joint ranges and beyond."""
    q_all = np.vstack([random_q(250, seed=11),
                       np.random.default_rng(12).uniform(-7.0, 7.0, (250, 6))])
    for q in q_all:
        np.testing.assert_allclose(kin.J_C(q), kin.jacobian(q, "camera"), rtol=0, atol=2e-15)
        X, J = kin._chain.pose_and_jacobian(q)
        np.testing.assert_allclose(X, kin.X_WC(q), rtol=0, atol=2e-15)
        np.testing.assert_array_equal(J, kin.J_C(q))
        np.testing.assert_array_equal(kin._chain.pose(q), X)


def test_compiled_camera_jacobian_of_a_list_and_a_bad_shape(kin):
    np.testing.assert_array_equal(kin.J_C(list(QN)), kin.J_C(np.array(QN)))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        kin.J_C(np.zeros(5))


def test_compiled_chain_refuses_a_plant_without_six_revolute_joints():
    from pydrake.multibody.tree import PrismaticJoint, SpatialInertia

    from models.kinematics import RevoluteChain

    plant = MultibodyPlant(time_step=0.0)
    body = plant.AddRigidBody("slider", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.AddJoint(PrismaticJoint("x", plant.world_frame(), body.body_frame(), [1, 0, 0]))
    plant.Finalize()
    with pytest.raises(ValueError, match="six revolute joints"):
        RevoluteChain.of_plant(plant, body.body_frame())
