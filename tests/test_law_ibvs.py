"""IBVS (controllers/ibvs.py) and the shared law helpers (controllers/base.py) on the paths the
mutation run found unchecked: the checked `ibvs_twist` under each depth policy, the default
gain and damping, the depth-model error, the joint-limit secondary task (inert with a
full-rank L, active when L loses rank), the least-squares solver's rank test, the joint-limit
and non-finite fault flags, and the Observation helpers.

References: interaction matrices by finite differences of a hand projection and the camera
Jacobian of a MultibodyPlant of its own (tests/references.py), the published joint limits
(tests/puma_reference.py), numpy's pinv, and hand-computed numbers."""

from __future__ import annotations

import numpy as np
import pytest
from puma_reference import LIMITS_RAD
from references import PlantReference, fd_interaction, project_by_hand

from controllers.base import (
    DIAG_INDEX,
    Fault,
    Observation,
    empty_diagnostics,
    faults_of,
    frame_observation,
)
from controllers.ibvs import DepthPolicy, IbvsLaw, ibvs_twist, least_squares
from vision.marks import observe_marks

# FD interaction matrices (h = 1e-6, central) are good to ~1e-9 relative; 1e-6 leaves room for
# pinv's conditioning, as in tests/test_controller_system.py.
RTOL, ATOL = 1e-6, 1e-8


def _marks_world(task):
    return task.p_TM @ task.X_WT0[:3, :3].T + task.X_WT0[:3, 3]


def _scene(task, kin, q):
    uv, Z, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)
    return uv, Z, vis


def _L_fd(task, q):
    return fd_interaction(task.camera, PlantReference().set(q).X_WC().GetAsMatrix4(),
                          _marks_world(task))


def _J_ref(q):
    return PlantReference().set(q).J_C()


# ----------------------------------------------------------------------------- ibvs_twist
@pytest.mark.parametrize("policy", list(DepthPolicy))  # ibvs_twist compares by identity
def test_ibvs_twist_uses_the_policy_interaction_matrix(case_task, kin, policy):
    """The checked ibvs_twist: L at the current view (FD at q0), at the desired view (FD at
    q_desired, whose features and depths are uv_desired, Z_desired) or their mean, and
    V = -gain L^+ e."""
    uv, Z, _ = _scene(case_task, kin, case_task.q0)
    Lc, Ld = _L_fd(case_task, case_task.q0), _L_fd(case_task, case_task.q_desired)
    L_ref = {"current": Lc, "desired": Ld, "mean": 0.5 * (Lc + Ld)}[policy]
    V, L = ibvs_twist(uv, case_task.uv_desired, Z, case_task.Z_desired, case_task.camera,
                      1.5, policy)
    np.testing.assert_allclose(L, L_ref, rtol=RTOL, atol=1e-6 * np.abs(L_ref).max())
    e = (uv - case_task.uv_desired).reshape(-1)
    np.testing.assert_allclose(V, -1.5 * np.linalg.pinv(L_ref) @ e, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("policy", list(DepthPolicy))
@pytest.mark.parametrize("hidden", [(), (1, 6)])
def test_the_laws_compiled_twist_is_the_fd_interaction_least_squares(case_task, kin, policy,
                                                                      hidden):
    """IbvsLaw.twist (the per-frame kernel camera_twist) against -gain L^+ e with L from
    finite differences of a hand projection, under each policy, on all marks and with two
    hidden (their rows dropped)."""
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    vis = vis.copy()
    vis[list(hidden)] = False
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=2.5,
                  depth_policy=policy)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q0)
    V = law.twist(obs, empty_diagnostics())
    Lc, Ld = _L_fd(case_task, case_task.q0), _L_fd(case_task, case_task.q_desired)
    L = {"current": Lc, "desired": Ld, "mean": 0.5 * (Lc + Ld)}[policy]
    rows = np.repeat(vis, 2)
    e = (uv - case_task.uv_desired).reshape(-1)[rows]
    np.testing.assert_allclose(V, -2.5 * np.linalg.pinv(L[rows]) @ e, rtol=RTOL, atol=ATOL)


def test_ibvs_twist_secondary_gain_defaults_to_zero_and_acts_at_unit_gain(case_task, kin):
    """Two marks (L is 4 x 6, a 2-D null space): a gradient without a gain is ignored (the
    default gain is 0); with gain 1 the term (I - L^+ L) g is added (L from FD)."""
    uv, Z, _ = _scene(case_task, kin, case_task.q0)
    uv, Z, uv_d, Z_d = uv[:2], Z[:2], case_task.uv_desired[:2], case_task.Z_desired[:2]
    L = _L_fd(case_task, case_task.q0)[:4]
    Lp = np.linalg.pinv(L)
    e = (uv - uv_d).reshape(-1)
    g = np.array([0.3, -0.6, 0.9, 0.15, 0.0, -0.3])
    plain = -2.0 * Lp @ e
    V, _ = ibvs_twist(uv, uv_d, Z, Z_d, case_task.camera, 2.0, secondary_gradient=g)
    np.testing.assert_allclose(V, plain, rtol=RTOL, atol=ATOL)
    V, _ = ibvs_twist(uv, uv_d, Z, Z_d, case_task.camera, 2.0, secondary_gradient=g,
                      secondary_gain=1.0)
    null_part = (np.eye(6) - Lp @ L) @ g
    assert np.linalg.norm(null_part) > 0.05  # the secondary term is not negligible
    np.testing.assert_allclose(V, plain - 2.0 * null_part, rtol=RTOL, atol=ATOL)


# ----------------------------------------------------------------------------- least_squares
def test_least_squares_is_the_minimum_norm_solution_for_a_rank_deficient_L_at_any_scale():
    """L = scale * B C has rank 4 (12 x 6): QR alone would return one of infinitely many
    solutions; the rank test (|R_ii| <= 1e-8 max |R_jj|, scale-free) sends it to pinv. At
    scale 1e6 QR's smallest |R_ii| is rounding noise ~1e-10, far above 1e-8 / max |R_jj|, so
    only a relative test catches it. Reference: numpy's pinv (minimum norm)."""
    rng = np.random.default_rng(11)
    B, C = rng.normal(size=(12, 4)), rng.normal(size=(4, 6))
    e = rng.normal(size=12)
    for scale in (1.0, 1e6):
        L = scale * (B @ C)
        x = least_squares(L, e)
        ref = np.linalg.pinv(L) @ e
        np.testing.assert_allclose(x, ref, rtol=1e-8, atol=1e-12 / scale)
    # Full column rank, square (m = n) and tall: the exact / least-squares solution.
    A = rng.normal(size=(6, 6))
    b = rng.normal(size=6)
    np.testing.assert_allclose(least_squares(A, b), np.linalg.solve(A, b), rtol=1e-10)
    A = rng.normal(size=(10, 6))
    b = rng.normal(size=10)
    np.testing.assert_allclose(least_squares(A, b), np.linalg.pinv(A) @ b, rtol=1e-10)


def test_least_squares_against_the_normal_equations_on_interaction_like_matrices():
    """Tall L (2N x 6, N = 4..8, pixel-scale entries ~1e3 beside ~1) and wide / one-column
    cases against independent solutions: the normal equations (L^T L) x = L^T e for full
    column rank, pinv for m < n; a column already triangular below the diagonal (a zero
    Householder step) and a zero e."""
    rng = np.random.default_rng(5)
    for n_pts in (4, 6, 8):
        L = rng.normal(size=(2 * n_pts, 6)) * np.array([800, 800, 800, 1e3, 1e3, 500.0])
        e = rng.normal(scale=30.0, size=2 * n_pts)
        ref = np.linalg.solve(L.T @ L, L.T @ e)
        np.testing.assert_allclose(least_squares(L, e), ref, rtol=1e-9)
        np.testing.assert_allclose(least_squares(L[:, :3], e),
                                   np.linalg.solve(L[:, :3].T @ L[:, :3], L[:, :3].T @ e),
                                   rtol=1e-9)
    L = rng.normal(size=(5, 3))
    L[1:, 0] = 0.0  # the first column needs no reflection
    e = rng.normal(size=5)
    np.testing.assert_allclose(least_squares(L, e), np.linalg.solve(L.T @ L, L.T @ e),
                               rtol=1e-10)
    assert np.array_equal(least_squares(L, np.zeros(5)), np.zeros(3))
    W = rng.normal(size=(3, 5))  # m < n: the minimum-norm solution
    b = rng.normal(size=3)
    np.testing.assert_allclose(least_squares(W, b), np.linalg.pinv(W) @ b, rtol=1e-10)
    np.testing.assert_allclose(least_squares(np.array([[2.0], [0.0], [0.0]]), np.ones(3)),
                               [0.5], rtol=1e-15)
    # A column nearly triangular (sub-diagonal 1e-9 of the diagonal): the reflection must
    # take beta = -sign(a_kk) ||a_k|| (the other sign cancels to a zero divisor).
    L = np.array([[1.0, 0.0], [1e-9, 1.0], [0.0, 1.0]])
    e = np.array([1.0, 2.0, 0.0])
    np.testing.assert_allclose(least_squares(L, e), np.linalg.pinv(L) @ e, rtol=1e-12)


# ----------------------------------------------------------------------------- IbvsLaw
def test_ibvs_law_default_gain_is_4(case_task, kin):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q0)
    e = (uv - case_task.uv_desired).reshape(-1)
    V = -4.0 * np.linalg.pinv(_L_fd(case_task, case_task.q0)) @ e
    qdot = law.command(obs, law.initial_memory()).qdot
    np.testing.assert_allclose(_J_ref(case_task.q0) @ qdot, V, rtol=RTOL, atol=ATOL)


def test_ibvs_law_default_damping_near_the_wrist_singularity(case_task, kin):
    """Defaults sigma_threshold 0.02, max_damping 0.05: d = 0.05 sqrt(1 - (s_min / 0.02)^2)
    with s_min of Drake's J_C (dls formula written out), and qdot the damped least squares
    solution of the normal equations."""
    q = case_task.q_desired.copy()
    q[4] = 0.02  # near the wrist singularity q5 = 0: s_min ~ 0.01, inside the threshold
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=0.5)
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=q)
    J = _J_ref(q)
    s_min = np.linalg.svd(J, compute_uv=False)[-1]
    assert 0.002 < s_min < 0.018  # the damping is strictly between 0 and its maximum
    d_ref = 0.05 * np.sqrt(1.0 - (s_min / 0.02) ** 2)
    diag = empty_diagnostics()
    V = law.twist(obs, diag)
    qdot = law.to_joint_rates(obs, V, diag)
    assert diag[DIAG_INDEX["damping"]] == pytest.approx(d_ref, rel=1e-6)
    ref = np.linalg.solve(J.T @ J + d_ref**2 * np.eye(6), J.T @ V)
    assert np.max(np.abs(ref) / np.array([8.0, 10, 10, 5, 5, 5])) < 1.0  # no speed scaling
    np.testing.assert_allclose(qdot, ref, rtol=1e-5, atol=1e-8)


def test_ibvs_uses_the_received_depths_as_they_come(case_task, kin):
    """Depths received twice the true ones (the sensing path's depth fault): the
    translational block of L is proportional to 1/Z, the rotational one independent of Z, so
    the law uses L_fd diag(1/2, 1/2, 1/2, 1, 1, 1)."""
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=1.0)
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=2.0 * Z, visible=vis,
                      q=case_task.q0)
    L = _L_fd(case_task, case_task.q0) * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    e = (uv - case_task.uv_desired).reshape(-1)
    V = law.twist(obs, empty_diagnostics())
    np.testing.assert_allclose(V, -np.linalg.pinv(L) @ e, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("policy", ["current", "desired"])
def test_ibvs_secondary_task_is_inert_when_L_has_full_column_rank(case_task, kin, policy):
    """8 marks in general position: null(L) = {0}, so secondary_gain > 0 changes nothing;
    under 'desired' L is the FD matrix at the desired view (features and depths)."""
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=2.0,
                  secondary_gain=0.5, depth_policy=policy)
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q0)
    e = (uv - case_task.uv_desired).reshape(-1)
    q_L = case_task.q0 if policy == "current" else case_task.q_desired
    V = law.twist(obs, empty_diagnostics())
    np.testing.assert_allclose(V, -2.0 * np.linalg.pinv(_L_fd(case_task, q_L)) @ e,
                               rtol=RTOL, atol=ATOL)


def test_ibvs_secondary_task_acts_when_the_marks_coincide(case_task, kin):
    """Three marks seen at one point (L has rank 2): the law adds -gain beta (I - L^+ L) g with
    g = J_C(q) grad h(q), h = sum(((q - q_mid) / range)^2) over the published limits, written
    out here with Drake's J_C."""
    q = case_task.q0
    X_WC = PlantReference().set(q).X_WC().GetAsMatrix4()
    p_WM = np.repeat((X_WC @ np.array([0.05, -0.03, 0.8, 1.0]))[None, :3], 3, axis=0)
    uv, Z = project_by_hand(case_task.camera, X_WC, p_WM)
    uv_d = uv + np.array([[10.0, -4.0], [-6.0, 8.0], [2.0, 2.0]])
    gain, beta = 0.5, 0.3
    law = IbvsLaw(case_task.camera, kin, Z, 0.02, gain=gain, secondary_gain=beta)
    obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=np.ones(3, bool), q=q)
    L = fd_interaction(case_task.camera, X_WC, p_WM)
    Lp = np.linalg.pinv(L, rcond=1e-8)  # FD rows of one point are identical: rank 2 exactly
    mid, rng = LIMITS_RAD.mean(axis=1), LIMITS_RAD[:, 1] - LIMITS_RAD[:, 0]
    g = _J_ref(q) @ (2.0 * (q - mid) / rng**2)
    e = (uv - uv_d).reshape(-1)
    null_part = (np.eye(6) - Lp @ L) @ g
    assert np.linalg.norm(null_part) > 0.1 * np.linalg.norm(g)
    V_ref = -gain * (Lp @ e + beta * null_part)
    V = law.twist(obs, empty_diagnostics())
    np.testing.assert_allclose(V, V_ref, rtol=RTOL, atol=1e-7)


def test_ibvs_flags_a_joint_limit_clamp(case_task, kin):
    """Joint 2 at 0.06 rad from its upper limit, asked for 1 rad/s over 20 ms: it stops at the
    0.05 rad margin (0.5 rad/s) and JOINT_LIMIT is raised; without the clamp no flag."""
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    q = case_task.q0.copy()
    q[1] = LIMITS_RAD[1, 1] - 0.06
    J = _J_ref(q)
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis, q=q)
    for rate, flagged in ((1.0, True), (-1.0, False)):
        wanted = np.array([0.0, rate, 0.0, 0.0, 0.0, 0.0])
        diag = empty_diagnostics()
        qdot = law.to_joint_rates(obs, J @ wanted, diag)
        assert (Fault.JOINT_LIMIT in faults_of(diag)) == flagged
        expected = np.array([0.0, 0.5 if flagged else -1.0, 0, 0, 0, 0])
        np.testing.assert_allclose(qdot, expected, atol=1e-6)


def test_a_non_finite_command_is_replaced_by_zero_and_flagged(case_task, kin):
    """A law whose gain is NaN produces a NaN twist: the joint command is zero and NONFINITE
    is raised (finite_or_zero)."""
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=float("nan"))
    uv, Z, vis = _scene(case_task, kin, case_task.q0)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q0)
    cmd = law.command(obs, law.initial_memory())
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    assert Fault.NONFINITE in faults_of(cmd.diagnostics)


# ----------------------------------------------------------------------------- base
def test_faults_of_reads_the_flag_bits():
    diag = np.zeros(8)
    diag[7] = 1.0 + 4.0 + 128.0  # "faults" is the last diagnostic
    assert faults_of(diag) == Fault.FEW_VISIBLE | Fault.SINGULAR | Fault.NONFINITE
    assert faults_of(np.zeros(8)) == Fault.NONE


def test_frame_observation_defaults_flags_and_feature_error(case_task, kin):
    uv, Z, _ = _scene(case_task, kin, case_task.q0)
    flags = np.array([1, 1, 1, 1, 1, 1, 1, 0])  # 0/1 flags, as the ports carry them
    obs = frame_observation(uv, case_task.uv_desired, Z, flags, [0.1, 0.2, 0.3, 0, 0, 0])
    assert obs.t == 0.0
    assert obs.visible.dtype == bool
    np.testing.assert_array_equal(obs.visible, flags == 1)
    np.testing.assert_array_equal(obs.q, [0.1, 0.2, 0.3, 0.0, 0.0, 0.0])
    d = uv[:7] - case_task.uv_desired[:7]
    assert obs.feature_error_px() == pytest.approx(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    np.testing.assert_array_equal(obs.Z, Z)


def test_feature_error_px_is_the_rms_over_the_visible_marks_only():
    """Distances 5, 0, (hidden), 10 px: RMS over the three visible = sqrt(125 / 3)."""
    uv_d = np.array([[100.0, 50.0], [10.0, 20.0], [300.0, 200.0], [7.0, 9.0]])
    uv = uv_d + np.array([[3.0, 4.0], [0.0, 0.0], [100.0, 100.0], [-6.0, 8.0]])
    obs = Observation(uv=uv, uv_desired=uv_d, Z=np.ones(4),
                      visible=np.array([True, True, False, True]), q=np.zeros(6))
    assert obs.feature_error_px() == pytest.approx(np.sqrt(125.0 / 3.0), rel=1e-15)
    obs.visible[:] = True
    assert obs.feature_error_px() == pytest.approx(np.sqrt((125.0 + 20000.0) / 4.0),
                                                   rel=1e-15)


def test_ibvs_twist_takes_a_policy_by_its_value_and_refuses_an_unknown_one():
    """A plain string selects the same policy as the enum member (it used to fall through to
    MEAN silently); an unknown one is refused, naming it."""
    from vision.camera import PinholeCamera

    cam = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    rng = np.random.default_rng(4)
    uv = rng.uniform(100, 500, (4, 2))
    uv_d = uv + rng.normal(0, 5, (4, 2))
    Z, Z_d = rng.uniform(0.3, 0.6, 4), rng.uniform(0.3, 0.6, 4)
    for p in DepthPolicy:
        np.testing.assert_array_equal(ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.0, p.value)[0],
                                      ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.0, p)[0])
    assert not np.allclose(ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.0, "current")[0],
                           ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.0, "mean")[0])
    with pytest.raises(ValueError, match="'closest'"):
        ibvs_twist(uv, uv_d, Z, Z_d, cam, 1.0, "closest")


def test_record_visibility_writes_the_count_the_error_and_flags_hidden_marks():
    """n_visible, feature_error_px (given or the RMS over the visible marks, by hand) and
    FEW_VISIBLE exactly when a mark is hidden."""
    from controllers.base import record_visibility

    uv = np.array([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
    obs = Observation(uv=uv, uv_desired=np.zeros((3, 2)), Z=np.ones(3),
                      visible=np.array([True, True, False]), q=np.zeros(6))
    diag = empty_diagnostics()
    assert record_visibility(diag, obs) == 2
    assert diag[DIAG_INDEX["n_visible"]] == 2
    assert diag[DIAG_INDEX["feature_error_px"]] == pytest.approx(np.sqrt(25.0 / 2))
    assert Fault.FEW_VISIBLE in Fault(int(diag[DIAG_INDEX["faults"]]))
    obs.visible[:] = True
    diag = empty_diagnostics()
    assert record_visibility(diag, obs, error_px=7.5) == 3
    assert diag[DIAG_INDEX["feature_error_px"]] == 7.5
    assert int(diag[DIAG_INDEX["faults"]]) == 0


@pytest.mark.parametrize("policy", list(DepthPolicy))
def test_the_unchecked_policy_interaction_is_the_checked_one(case_task, kin, policy):
    from controllers.ibvs import ibvs_interaction, ibvs_interaction_unchecked

    uv, Z, _ = _scene(case_task, kin, case_task.q0)
    args = (uv, case_task.uv_desired, Z, case_task.Z_desired, case_task.camera)
    np.testing.assert_allclose(ibvs_interaction_unchecked(*args, policy),
                               ibvs_interaction(*args, policy), rtol=1e-14, atol=1e-12)
