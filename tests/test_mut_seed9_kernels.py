"""Tests for the survivors of the compiled kernels' held-out mutation sample, seed 9 (the
laws' and the kinematics' kernels; docs/mutation.md, "The compiled kernels"): the DLS
kernel's pseudo-inverse rule with a dropped singular value that is not the last, and the
revolute chain's kernel for axes with an x component (the PUMA's have none)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.joint_mapping import twist_to_joint_rates
from models.kinematics import chain_pose_and_jacobian


@pytest.mark.parametrize("tiny_at", [0, 2])
def test_dls_with_no_damping_drops_only_the_negligible_singular_value(tiny_at):
    """sigma_threshold below every singular value: d = 0, qdot = pinv(J) V, and a singular
    value at or below 1e-15 s_max is dropped as numpy's pinv drops it; the others are still
    inverted (by hand: J diagonal, qdot_k = V_k / J_kk, 0 for the negligible one).
    (dls_solve 126: `break` for `continue` dropped every singular value after it.)"""
    diag = np.array([2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    diag[tiny_at] = 1e-20
    J = np.diag(diag)
    V = np.array([0.3, -0.6, 0.8, 1.0, -1.5, 2.1])
    qdot, d, cond = twist_to_joint_rates(J, V, sigma_threshold=1e-30, max_damping=0.05)
    want = V / diag
    want[tiny_at] = 0.0
    assert d == 0.0
    assert cond == pytest.approx(7.0 / 1e-20, rel=1e-12)
    np.testing.assert_allclose(qdot, want, rtol=1e-14, atol=0.0)
    np.testing.assert_allclose(qdot, np.linalg.pinv(J) @ V, rtol=1e-12, atol=0.0)


def _random_chain(rng):
    """7 rigid transforms (4, 4) and 6 unit axes, all three components nonzero."""
    T = np.empty((7, 4, 4))
    for i in range(7):
        T[i] = np.eye(4)
        T[i, :3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        T[i, :3, 3] = rng.normal(scale=0.3, size=3)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return T, axes


def _pose_by_rotvec(T, axes, q):
    """X_WE = T0 R1(q1) T1 ... R6(q6) T6 with Ri = exp(q_i [a_i]x) by scipy's rotation
    vectors (not the kernel's Rodrigues form)."""
    X = T[0].copy()
    for i in range(6):
        Ri = np.eye(4)
        Ri[:3, :3] = Rotation.from_rotvec(q[i] * axes[i]).as_matrix()
        X = X @ Ri @ T[i + 1]
    return X


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chain_pose_and_jacobian_for_general_axes(seed):
    """A chain whose axes have x, y and z components: the pose against scipy's rotation
    vectors, the Jacobian (linear rows first, expressed in E) against central differences
    of that pose: v_E = R_WE^T dp_WE/dq_i, [w_E]x = R_WE^T dR_WE/dq_i.
    (chain_pose_and_jacobian 61: the sign of s a_x in R[1, 2]; every PUMA axis has a_x = 0.)"""
    rng = np.random.default_rng(seed)
    T, axes = _random_chain(rng)
    q = rng.uniform(-np.pi, np.pi, size=6)
    X, J = chain_pose_and_jacobian(T, axes, q)
    X_ref = _pose_by_rotvec(T, axes, q)
    np.testing.assert_allclose(X, X_ref, atol=1e-12)
    h = 1e-6
    J_fd = np.empty((6, 6))
    R = X_ref[:3, :3]
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        Xp, Xm = _pose_by_rotvec(T, axes, q + dq), _pose_by_rotvec(T, axes, q - dq)
        J_fd[:3, i] = R.T @ (Xp[:3, 3] - Xm[:3, 3]) / (2 * h)
        W = R.T @ (Xp[:3, :3] - Xm[:3, :3]) / (2 * h)
        J_fd[3:, i] = (W[2, 1], W[0, 2], W[1, 0])
    np.testing.assert_allclose(J, J_fd, atol=1e-8)
