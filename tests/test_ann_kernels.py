"""The network law's compiled kernels (controllers.ann: ood, inputs, law) against the numpy
expressions they replace, written out here, and hand cases."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.ann.inputs import _adjoint, joint_input, roll_adjoint, wrist_roll_map
from controllers.ann.law import gain_joint_rates
from controllers.ann.ood import box_excess


def numpy_box_excess(x, lo, hi) -> float:
    if not ((x < lo) | (x > hi)).any():
        return 0.0
    return float(np.max(np.maximum(lo - x, x - hi) / np.maximum(hi - lo, 1e-6)))


def test_box_excess_is_the_numpy_rule_on_random_boxes_with_zero_spans_and_nan():
    rng = np.random.default_rng(3)
    n_out = n_nan = 0
    for _ in range(3000):
        n = int(rng.integers(1, 12))
        lo = rng.normal(size=n)
        hi = lo + np.abs(rng.normal(size=n)) * (rng.random(n) > 0.2)  # some zero spans
        x = rng.normal(scale=1.5, size=n)
        if rng.random() < 0.1:
            x[rng.integers(n)] = np.nan
        got, want = box_excess(x, lo, hi), numpy_box_excess(x, lo, hi)
        if np.isnan(want):
            n_nan += 1
            assert np.isnan(got)
        else:
            n_out += want > 0.0
            assert got == want
    assert n_out > 1000 and n_nan > 50  # both paths exercised


def test_box_excess_by_hand():
    lo, hi = np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 2.0])
    assert box_excess(np.array([0.5, 0.0, 2.0]), lo, hi) == 0.0  # inside, and on a zero span
    assert box_excess(np.array([1.5, 0.0, 2.0]), lo, hi) == 0.5  # 0.5 past a span of 1
    assert box_excess(np.array([0.5, -2.0, 2.0]), lo, hi) == 0.5  # 1 below a span of 2
    assert box_excess(np.array([0.5, 0.0, 2.0 + 3e-6]), lo, hi) == pytest.approx(3.0)
    assert box_excess(np.array([-0.25, 0.0, 2.0]), lo, hi) == 0.25  # the largest of one
    assert box_excess(np.array([1.2, 1.6, 2.0]), lo, hi) == pytest.approx(0.3)  # of two


def test_roll_adjoint_is_the_product_of_the_three_adjoints():
    """A_CF Ad(Rz(q6)) A_FC against the numpy product with Ad(Rz) written out, for random
    mounts and angles (and the wrist_roll_map of a pure offset at q6 = pi/2 by hand)."""
    rng = np.random.default_rng(8)
    for _ in range(50):
        a = rng.normal(size=3)
        c, s = np.cos(np.linalg.norm(a)), np.sin(np.linalg.norm(a))
        k = a / np.linalg.norm(a)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + s * K + (1 - c) * K @ K
        p = rng.normal(scale=0.1, size=3)
        A_FC, A_CF = _adjoint(R, p), _adjoint(R.T, -R.T @ p)
        q6 = rng.uniform(-5.0, 5.0)
        cz, sz = np.cos(q6), np.sin(q6)
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
        Ad = np.zeros((6, 6))
        Ad[:3, :3] = Ad[3:, 3:] = Rz
        np.testing.assert_allclose(roll_adjoint(A_CF, A_FC, q6), A_CF @ Ad @ A_FC,
                                   rtol=0, atol=1e-14)
    # By hand: q6 = 0 gives the identity (A_CF = A_FC^-1), and a camera at the flange origin
    # with its axes (X_FC = I) gives the roll's own adjoint diag(Rz, Rz) at q6 = pi/2.
    X_FC = np.eye(4)
    X_FC[0, 3] = 0.1
    np.testing.assert_allclose(wrist_roll_map(X_FC, 0.0), np.eye(6), atol=1e-15)
    Rz = np.array([[0.0, -1.0, 0], [1.0, 0.0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(wrist_roll_map(np.eye(4), np.pi / 2),
                               np.block([[Rz, np.zeros((3, 3))], [np.zeros((3, 3)), Rz]]),
                               atol=1e-15)


def test_joint_input_of_a_short_q_row_and_the_roll_layout():
    q = np.array([0.3, -0.2, 1.1, 0.4, -0.9, 2.0])
    np.testing.assert_array_equal(joint_input(q, True),
                                  np.r_[np.sin(q[1:5]), np.cos(q[1:5])])
    np.testing.assert_array_equal(joint_input(list(q)), np.r_[np.sin(q[1:]), np.cos(q[1:])])


def _random_mount(rng):
    a = rng.normal(size=3)
    k = a / np.linalg.norm(a)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    th = np.linalg.norm(a)
    R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    p = rng.normal(scale=0.1, size=3)
    return _adjoint(R, p), _adjoint(R.T, -R.T @ p)


@pytest.mark.parametrize("steps", [0, 1, 2, 3])
def test_gain_joint_rates_is_the_newton_refinement_written_with_numpy(steps):
    """N = M G(q6) with G = A_CF Ad(Rz(q6)) A_FC, qdot = N V, then qdot += N (V - J qdot)."""
    rng = np.random.default_rng(steps)
    for _ in range(20):
        J = rng.normal(size=(6, 6)) + 3.0 * np.eye(6)
        M = np.linalg.inv(J) + 0.01 * rng.normal(size=(6, 6))  # a network's near-inverse
        A_FC, A_CF = _random_mount(rng)
        q6 = rng.uniform(-4.0, 4.0)
        c, s = np.cos(q6), np.sin(q6)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        Ad = np.block([[Rz, np.zeros((3, 3))], [np.zeros((3, 3)), Rz]])
        V = rng.normal(size=6)
        N = M @ (A_CF @ Ad @ A_FC)
        want = N @ V
        for _ in range(steps):
            want = want + N @ (V - J @ want)
        np.testing.assert_allclose(gain_joint_rates(M, A_CF, A_FC, q6, V, J, steps), want,
                                   rtol=1e-12, atol=1e-13)
    # One step with N = J^-1 exactly solves J qdot = V from any start (here N V itself);
    # the identity mount at q6 = 0 is G = I exactly (a network that learned the roll).
    J = np.diag([1.0, 2.0, 4.0, 0.5, 0.25, 8.0])
    N = np.diag(1.0 / np.diag(J))
    V = np.arange(1.0, 7.0)
    I6 = np.eye(6)
    np.testing.assert_array_equal(gain_joint_rates(N, I6, I6, 0.0, V, J, steps), V / np.diag(J))
