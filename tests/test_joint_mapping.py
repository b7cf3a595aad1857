"""Eq. 35-37 helpers: DLS mapping, the task function's null space, joint-limit shaping."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.joint_mapping import limit_joint_rates, task_function, twist_to_joint_rates
from models.puma560 import JOINT_LIMITS_RAD, VELOCITY_LIMITS


def test_twist_to_joint_rates_inverts_a_regular_jacobian(kin, case_task):
    J = kin.J_C(case_task.q_desired)
    V = np.array([0.01, -0.02, 0.03, 0.1, -0.05, 0.2])
    qdot, d, cond = twist_to_joint_rates(J, V)
    assert d == 0.0
    np.testing.assert_allclose(J @ qdot, V, atol=1e-12)
    s = np.linalg.svd(J, compute_uv=False)
    assert cond == pytest.approx(s[0] / s[-1], rel=1e-12)


def test_dls_matches_the_normal_equations_near_a_singularity(kin, case_task):
    q = case_task.q_desired.copy()
    q[4] = 1e-5
    J = kin.J_C(q)
    V = np.array([0.0, 0.0, 0.0, 0.2, 0.1, 0.0])
    qdot, d, _ = twist_to_joint_rates(J, V, sigma_threshold=0.02, max_damping=0.05)
    assert 0.0 < d <= 0.05
    # Independent: minimise |J qdot - V|^2 + d^2 |qdot|^2 by the normal equations.
    ref = np.linalg.solve(J.T @ J + d * d * np.eye(6), J.T @ V)
    np.testing.assert_allclose(qdot, ref, rtol=1e-8, atol=1e-10)
    assert np.linalg.norm(qdot) < 10.0  # bounded although J is singular


def test_task_function_secondary_term_stays_in_the_null_space():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(3, 6))
    e1 = rng.normal(size=3)
    g = rng.normal(size=6)
    phi = task_function(W, e1, g, beta=0.7)
    # The primary task sees only W^+ e1; the secondary part is invisible to W.
    np.testing.assert_allclose(W @ phi, W @ np.linalg.pinv(W) @ e1, atol=1e-12)
    extra = phi - np.linalg.pinv(W) @ e1
    assert np.linalg.norm(extra) > 0.1
    np.testing.assert_allclose(W @ extra, 0.0, atol=1e-12)
    # With a full-column-rank W (IBVS with >= 3 marks: L is 2N x 6) there is no room left,
    # so the secondary task cannot act.
    W = rng.normal(size=(16, 6))
    e = rng.normal(size=16)
    np.testing.assert_allclose(task_function(W, e, g, 5.0), task_function(W, e, g, 0.0),
                               atol=1e-12)


def test_limit_joint_rates_stops_at_the_margin_and_scales_speed():
    lim = JOINT_LIMITS_RAD
    q = lim.mean(axis=1)
    q[1] = lim[1, 1] - 0.06  # 1 cm of rad from the 0.05 margin
    qdot = np.zeros(6)
    qdot[1] = 2.0  # would cross the margin within 20 ms
    out, clamped = limit_joint_rates(q, qdot, lim, 0.02, margin_rad=0.05)
    assert clamped
    np.testing.assert_allclose(q[1] + out[1] * 0.02, lim[1, 1] - 0.05)
    out, clamped = limit_joint_rates(q, -qdot, lim, 0.02, margin_rad=0.05)
    assert not clamped and out[1] == -2.0  # moving away from the limit is free
    fast = VELOCITY_LIMITS * np.array([0.5, 0.5, 0.5, 3.0, 0.5, 0.5])
    out, _ = limit_joint_rates(lim.mean(axis=1), fast, lim, 0.02, velocity_limits=VELOCITY_LIMITS)
    np.testing.assert_allclose(out, fast / 3.0)  # uniform scaling keeps the direction


def test_twist_to_joint_rates_for_a_non_square_jacobian_against_the_written_out_dls():
    """The general path (J_C not 6 x 6, e.g. a redundant 7-joint arm): qdot = J^T (J J^T +
    d^2 I)^-1 V with d from the smallest singular value (numpy's SVD), written out here."""
    from controllers.joint_mapping import twist_to_joint_rates

    rng = np.random.default_rng(3)
    V = rng.normal(size=6)
    for scale_last in (1.0, 1e-3):  # well conditioned (d = 0), then near-singular (d > 0)
        U, _, Wt = np.linalg.svd(rng.normal(size=(6, 7)), full_matrices=False)
        s = np.array([2.0, 1.5, 1.0, 0.8, 0.5, 0.3 * scale_last])
        J = U @ np.diag(s) @ Wt
        qdot, d, cond = twist_to_joint_rates(J, V, sigma_threshold=0.02, max_damping=0.05)
        s_min = s[-1]
        d_ref = 0.0 if s_min >= 0.02 else 0.05 * np.sqrt(1.0 - (s_min / 0.02) ** 2)
        assert d == pytest.approx(d_ref, rel=1e-12, abs=1e-15)
        assert cond == pytest.approx(s[0] / s_min, rel=1e-9)
        ref = J.T @ np.linalg.solve(J @ J.T + d_ref**2 * np.eye(6), V)
        np.testing.assert_allclose(qdot, ref, rtol=1e-9, atol=1e-12)
        assert qdot.shape == (7,)


@pytest.mark.parametrize("sigma_threshold, max_damping", [(0.0, 0.05), (-1.0, 0.05),
                                                          (0.02, -0.1)])
def test_twist_to_joint_rates_refuses_each_bad_damping_parameter_alone(sigma_threshold,
                                                                      max_damping):
    from controllers.joint_mapping import twist_to_joint_rates

    with pytest.raises(ValueError, match="threshold|max_damping"):
        twist_to_joint_rates(np.eye(6), np.ones(6), sigma_threshold, max_damping)
