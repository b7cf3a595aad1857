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


@pytest.mark.parametrize("sigma_threshold, max_damping", [(0.0, 0.05), (-1.0, 0.05),
                                                          (0.02, -0.1)])
def test_twist_to_joint_rates_refuses_each_bad_damping_parameter_alone(sigma_threshold,
                                                                      max_damping):
    from controllers.joint_mapping import twist_to_joint_rates

    with pytest.raises(ValueError, match="threshold|max_damping"):
        twist_to_joint_rates(np.eye(6), np.ones(6), sigma_threshold, max_damping)


def test_twist_to_joint_rates_drops_singular_values_below_1e_15_s1_like_numpy_pinv():
    """d = 0 (s_min = 0.05 >= threshold 0.02) but cond = 2e15 > 1e15: the pseudo-inverse drops
    the 0.05 direction, as np.linalg.pinv does (rcond 1e-15). J is diagonal, so its SVD and
    the expected rates are exact: qdot_i = V_i / s_i for the kept values, 0 for the dropped."""
    s = np.array([1e14, 2.0, 1.5, 1.0, 0.5, 0.05])
    V = np.array([1.0, 2.0, 3.0, -1.0, 0.5, 4.0])
    qdot, d, cond = twist_to_joint_rates(np.diag(s), V, sigma_threshold=0.02, max_damping=0.05)
    assert d == 0.0
    assert cond == pytest.approx(2e15, rel=1e-12)
    expected = np.array([1e-14, 1.0, 2.0, -1.0, 1.0, 0.0])
    np.testing.assert_allclose(qdot, expected, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(qdot, np.linalg.pinv(np.diag(s)) @ V, rtol=1e-12)
    # Just below the cut (s_min = 0.2 > 1e-15 s1 = 0.1) the direction is inverted.
    s[5] = 0.2
    qdot, d, _ = twist_to_joint_rates(np.diag(s), V, sigma_threshold=0.02, max_damping=0.05)
    assert d == 0.0 and qdot[5] == pytest.approx(4.0 / 0.2, rel=1e-12)


def test_an_exactly_singular_jacobian_gives_infinite_condition_and_full_damping():
    """s_min = 0 exactly: cond = inf without a division warning (RuntimeWarnings are errors),
    d = max_damping, and qdot_i = s_i V_i / (s_i^2 + d^2) on the diagonal J (hand formula)."""
    import warnings

    s = np.array([2.0, 1.5, 1.0, 0.8, 0.5, 0.0])
    J = np.diag(s)
    V = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 7.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        qdot, d, cond = twist_to_joint_rates(J, V, sigma_threshold=0.02, max_damping=0.05)
    assert cond == float("inf")
    assert d == 0.05
    expected = s * V / (s * s + 0.05**2)
    np.testing.assert_allclose(qdot[:6], expected, rtol=1e-12, atol=1e-15)
    assert qdot[5] == 0.0 and qdot.shape == (J.shape[1],)
    _, d_default, _ = twist_to_joint_rates(J, V)  # defaults: threshold 0.02, max_damping 0.05
    assert d_default == 0.05


def test_limit_joint_rates_default_margin_is_0_05_rad():
    """Without margin_rad the joint stops 0.05 rad before its limit (the documented default)."""
    limits = np.array([[-1.0, 1.0]] * 6)
    q = np.zeros(6)
    q[0] = 0.9
    qdot, clamped = limit_joint_rates(q, np.array([10.0, 0, 0, 0, 0, 0]), limits, period_s=0.01)
    assert clamped
    assert q[0] + qdot[0] * 0.01 == pytest.approx(0.95, abs=1e-12)


def test_limit_joint_rates_reaching_the_margin_exactly_is_not_a_clamp():
    """'Past' the margin clamps; arriving exactly on it does not, on either side (limits +-1,
    margin 0.25: hi = 0.75, and 0.5 + 25 * 0.01 == 0.75 exactly in floating point, the
    premise asserted first)."""
    limits = np.array([[-1.0, 1.0]] * 6)
    q = np.array([0.5, -0.5, 0, 0, 0, 0])
    qdot = np.array([25.0, -25.0, 0, 0, 0, 0])
    assert q[0] + qdot[0] * 0.01 == 0.75 and q[1] + qdot[1] * 0.01 == -0.75  # the premise
    out, clamped = limit_joint_rates(q, qdot, limits, period_s=0.01, margin_rad=0.25)
    assert not clamped
    np.testing.assert_array_equal(out, qdot)


def test_a_joint_already_inside_the_margin_may_stop_or_back_out_but_is_never_pushed():
    """q below the lower margin (lo = -0.95, q = -0.97): a rate further down is cut to 0, a rate
    back up is kept, and zero stays zero (the clamp bounds are [min(lo - q, 0), ...] / T)."""
    limits = np.array([[-1.0, 1.0]] * 6)
    q = np.array([-0.97, 0.97, 0.0, 0.0, 0.0, 0.0])
    for rates, expected in (([-1.0, 1.0, 0.3, 0, 0, 0], [0.0, 0.0, 0.3, 0, 0, 0]),
                            ([0.5, -0.5, 0, 0, 0, 0], [0.5, -0.5, 0, 0, 0, 0]),
                            ([0.0, 0.0, 0, 0, 0, 0], [0.0, 0.0, 0, 0, 0, 0])):
        out, clamped = limit_joint_rates(q, np.array(rates), limits, 0.01, margin_rad=0.05)
        assert clamped  # q + qdot T stays below lo (above hi): inside the margin band
        np.testing.assert_allclose(out, expected, atol=1e-15)


def test_limit_joint_rates_returns_float_rates_for_integer_input():
    limits = np.array([[-1.0, 1.0]] * 6)
    out, clamped = limit_joint_rates(np.zeros(6), np.array([1, 0, -1, 0, 2, 0]), limits, 0.01)
    assert not clamped and out.dtype == np.float64
    np.testing.assert_array_equal(out, [1.0, 0, -1.0, 0, 2.0, 0])
    out, _ = limit_joint_rates(np.zeros(6), np.array([1, 0, -1, 0, 2, 0]), limits, 0.01,
                               velocity_limits=np.full(6, 4.0))
    assert out.dtype == np.float64


def test_velocity_limits_scale_a_command_just_over_them():
    """1.5 x the limit on one joint: the whole vector is divided by 1.5 (ratio in (1, 2))."""
    limits = np.array([[-10.0, 10.0]] * 6)
    vmax = np.full(6, 2.0)
    qdot = np.array([3.0, 1.0, -0.5, 0.0, 0.2, 1.2])
    out, clamped = limit_joint_rates(np.zeros(6), qdot, limits, 0.01, velocity_limits=vmax)
    assert not clamped
    np.testing.assert_allclose(out, qdot / 1.5, rtol=1e-15)
    at_limit = np.array([2.0, 1.0, 0, 0, 0, 0])  # exactly at the limit: unchanged
    np.testing.assert_array_equal(limit_joint_rates(np.zeros(6), at_limit, limits, 0.01,
                                                    velocity_limits=vmax)[0], at_limit)


def test_limit_joint_rates_equals_the_array_rule_on_random_states():
    """Against the rule written with arrays (clip each rate so q + qdot T stays within the
    margins, then scale by the largest |qdot_i| / limit_i above 1), on random states near and
    past the limits, with and without velocity limits: the same values and clamp flags."""
    lim, T, margin = JOINT_LIMITS_RAD, 0.02, 0.05
    lo, hi = lim[:, 0] + margin, lim[:, 1] - margin
    rng = np.random.default_rng(17)
    n_clamped = n_scaled = 0
    for _ in range(400):
        q = rng.uniform(lim[:, 0] - 0.1, lim[:, 1] + 0.1)
        qdot = rng.normal(0.0, 10.0 ** rng.uniform(-1, 1.5), 6)
        q_next = q + qdot * T
        want_clamped = bool(np.any((q_next > hi) | (q_next < lo)))
        ref = np.clip(qdot, np.minimum(lo - q, 0.0) / T, np.maximum(hi - q, 0.0) / T) \
            if want_clamped else qdot.copy()
        out, clamped = limit_joint_rates(q, qdot, lim, T, margin_rad=margin)
        assert clamped == want_clamped
        np.testing.assert_allclose(out, ref, rtol=1e-15, atol=0.0)
        ratio = np.max(np.abs(ref) / VELOCITY_LIMITS)
        scaled = ref / ratio if ratio > 1.0 else ref
        out, clamped = limit_joint_rates(q, qdot, lim, T, margin_rad=margin,
                                         velocity_limits=VELOCITY_LIMITS)
        assert clamped == want_clamped
        np.testing.assert_allclose(out, scaled, rtol=1e-15, atol=0.0)
        n_clamped += want_clamped
        n_scaled += ratio > 1.0
    assert 50 < n_clamped < 350 and 50 < n_scaled < 350  # both branches exercised


def test_dls_damping_below_the_threshold_is_the_hand_value():
    """Diagonal J, s_min = 0.01 under the threshold 0.02: d = 0.05 sqrt(1 - (0.01/0.02)^2)
    = 0.05 sqrt(0.75) by hand, cond = 2 / 0.01, and qdot_i = s_i V_i / (s_i^2 + d^2)."""
    s = np.array([2.0, 1.5, 1.0, 0.8, 0.5, 0.01])
    V = np.array([0.3, -1.0, 0.5, 2.0, -0.7, 1.0])
    qdot, d, cond = twist_to_joint_rates(np.diag(s), V, sigma_threshold=0.02, max_damping=0.05)
    assert d == pytest.approx(0.05 * np.sqrt(0.75), rel=1e-14)
    assert cond == pytest.approx(200.0, rel=1e-14)
    np.testing.assert_allclose(qdot, s * V / (s * s + 0.05**2 * 0.75), rtol=1e-13)


def numpy_dls(J, V, threshold=0.02, max_damping=0.05):
    """The DLS rule written with numpy's SVD: d from s_min, qdot = V S (S^2 + d^2)^-1 U^T V_C
    (d = 0: numpy's pinv)."""
    s = np.linalg.svd(J, compute_uv=False)
    d = 0.0 if s[-1] >= threshold else max_damping * np.sqrt(1.0 - (s[-1] / threshold) ** 2)
    qdot = np.linalg.pinv(J) @ V if d == 0.0 else J.T @ np.linalg.solve(J @ J.T + d * d *
                                                                        np.eye(6), V)
    return qdot, d, s[0] / s[-1]


def test_jacobi_dls_is_numpys_svd_rule_on_camera_jacobians_regular_and_near_singular(kin):
    """On 600 postures (a third with the wrist near q5 = 0, s_min well under the threshold;
    a third with rank-deficient random J), the same d, cond and qdot as numpy's SVD and
    pinv / normal equations."""
    rng = np.random.default_rng(21)
    n_damped = 0
    for i in range(600):
        q = rng.uniform(JOINT_LIMITS_RAD[:, 0], JOINT_LIMITS_RAD[:, 1])
        if i % 3 == 0:
            q[4] = rng.normal(scale=3e-3)
        J = kin.J_C(q)
        if i % 3 == 2:  # rank 5 at a random scale: exactly damped at full damping
            U, _, Vt = np.linalg.svd(rng.normal(size=(6, 6)))
            J = 10.0 ** rng.uniform(-2, 2) * (U[:, :5] * rng.uniform(0.5, 2.0, 5)) @ Vt[:5]
        V = rng.normal(size=6)
        qdot, d, cond = twist_to_joint_rates(J, V)
        want, d_ref, cond_ref = numpy_dls(J, V)
        n_damped += d > 0.0
        assert d == pytest.approx(d_ref, rel=1e-9, abs=1e-12)
        if i % 3 != 2:
            assert cond == pytest.approx(cond_ref, rel=1e-6)
        np.testing.assert_allclose(qdot, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert n_damped > 250


def test_limit_joint_rates_refuses_mismatched_lengths_and_takes_any_joint_count():
    lim = np.array([[-1.0, 1.0]] * 3)
    out, clamped = limit_joint_rates(np.zeros(3), np.array([1.0, 100.0, 0.0]), lim, 0.01)
    assert clamped
    np.testing.assert_allclose(out, [1.0, 95.0, 0.0], rtol=1e-14)
    for args in ((np.zeros(3), np.zeros(4), lim), (np.zeros(3), np.zeros(3), lim[:, :1])):
        with pytest.raises(ValueError, match="limit_joint_rates"):
            limit_joint_rates(*args, 0.01)
    with pytest.raises(ValueError, match="velocity limits"):
        limit_joint_rates(np.zeros(3), np.zeros(3), lim, 0.01, velocity_limits=np.ones(6))
