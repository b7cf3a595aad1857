"""The RIVES epipolar servo: its rows, EGT's demo on a free camera, the PUMA loop, the
degenerate and spurious cases."""

from __future__ import annotations

import numpy as np
import pytest
from egt_free_camera import egt_camera_pose, free_camera_rollout

from controllers.base import DIAG_INDEX, Fault, Observation, empty_diagnostics
from controllers.epipolar_task import epipolar_rows, estimate_essential_pencil
from controllers.rives import MEMORY, RivesLaw, RivesMemory
from vision.camera import PinholeCamera
from vision.epipolar import essential_from_poses, estimate_fundamental
from vision.transforms import invert_pose, rotation_from_axis_angle, transform_points

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def _rot(axis: int, a: float) -> np.ndarray:
    w = np.zeros(3)
    w[axis] = a
    return rotation_from_axis_angle(w)


def egt_demo():
    """EGT SIM_Rives00's poses (in Drake's camera convention) and 30 seeded points."""
    d = np.pi / 180
    X0 = egt_camera_pose(_rot(2, 10 * d) @ _rot(1, -10 * d) @ _rot(0, 20 * d), [-0.2, -1.0, 0.2])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    p_WP = np.array([1.0, 2.0, 0.7]) + np.random.default_rng(0).uniform(-1, 1, (30, 3)) / 3
    return X0, Xd, p_WP


def normalized_points(X_WC, p_WP):
    p = transform_points(invert_pose(X_WC), p_WP)
    assert np.all(p[:, 2] > 0)
    return p[:, :2] / p[:, 2:]


def test_egt_pose_convention_is_drakes_camera():
    # f_Rt2H(I, t): the optical axis (camera +Z) along world +y, camera +Y (down) = world -z.
    X = egt_camera_pose(np.eye(3), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(X[:3, 2], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(X[:3, 1], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(X[:3, 3], [1, 2, 3])
    assert np.isclose(np.linalg.det(X[:3, :3]), 1.0)


def test_rotational_rows_match_finite_differences():
    X0, Xd, p_WP = egt_demo()

    def e_of(X):
        return epipolar_rows(essential_from_poses(X, Xd), normalized_points(X, p_WP))[0]

    E = essential_from_poses(X0, Xd)
    xy = normalized_points(X0, p_WP)
    h = 1e-6
    fd = np.zeros((len(p_WP), 3))
    for j in range(3):  # small rotations of C about its own axes, i.e. w_C expressed in C
        Xp, Xm = X0.copy(), X0.copy()
        Xp[:3, :3] = X0[:3, :3] @ _rot(j, h)
        Xm[:3, :3] = X0[:3, :3] @ _rot(j, -h)
        fd[:, j] = (e_of(Xp) - e_of(Xm)) / (2 * h)
    L = epipolar_rows(E, xy, "exact")[1]
    assert np.max(np.abs(L - fd)) < 1e-8 * np.max(np.abs(fd))
    # EGT's row drops e_i (y, -x, 0): same equilibrium, not the derivative away from it.
    L_egt = epipolar_rows(E, xy, "egt")[1]
    e = epipolar_rows(E, xy)[0]
    np.testing.assert_allclose(L - L_egt, e[:, None] * np.column_stack(
        [xy[:, 1], -xy[:, 0], np.zeros(len(xy))]), atol=1e-14)
    assert np.max(np.abs(L_egt - fd)) > 1e-3


def test_epipolar_error_vanishes_iff_orientation_aligned():
    X0, Xd, p_WP = egt_demo()
    Xa = X0.copy()
    Xa[:3, :3] = Xd[:3, :3]  # same orientation, different position
    for X, aligned in ((Xa, True), (X0, False)):
        e = epipolar_rows(essential_from_poses(X, Xd), normalized_points(X, p_WP))[0]
        assert (np.max(np.abs(e)) < 1e-14) == aligned


def test_egt_demo_free_camera_egt_variant():
    """EGT's demo: lambda = 0.1 per iteration, beta = 0.1, switch at ||L^+ e|| < 1e-3."""
    X0, Xd, p_WP = egt_demo()
    law = RivesLaw(CAM, None, np.ones(30), period_s=1.0, gain=0.1, variant="egt",
                   switch_threshold=1e-3, translation_gain=0.1, final_px=1.0)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=200)
    phase = r["phase"]
    assert np.any(phase == 2) and not np.any(phase == 3)
    k_sw = int(np.argmax(phase == 2))
    # EGT's reference (its Python re-run) switches at iteration 58. The rollout is
    # deterministic, and ||L^+ e|| shrinks ~10 % per iteration, crossing the threshold with
    # margins of 6.6 % (iteration 57: 1.066e-3) and 4 % (58: 0.960e-3), far beyond rounding:
    # so the iteration is exact.
    assert k_sw == 58
    phi = r["memory"][:, MEMORY.index("phi1_norm")]
    assert phi[k_sw - 1] > 1.03e-3 and phi[k_sw] < 0.97e-3
    assert r["memory"][-1, MEMORY.index("switch_iteration")] == k_sw
    rot = np.linalg.norm(r["pose_error"][:, 3:], axis=1)
    assert rot[k_sw] < 2e-3
    assert rot[-1] < 1e-6
    trans = np.linalg.norm(r["pose_error"][:, :3], axis=1)
    assert np.all(np.diff(trans[k_sw:]) < 0)  # falls monotonically in phase 2
    np.testing.assert_allclose(trans[:k_sw + 1], trans[0], rtol=1e-12)  # phase 1: rotation only
    # x 0.98 per step (v = -lambda beta 2 (t - t*)) from 2.0 m: 0.116 m after 200 iterations.
    np.testing.assert_allclose(trans[-1], trans[k_sw] * 0.98 ** (199 - k_sw), rtol=1e-9)
    assert np.all(np.isfinite(r["V_C"]))


def test_egt_demo_free_camera_vision_variant_converges():
    X0, Xd, p_WP = egt_demo()
    law = RivesLaw(CAM, None, np.ones(30), period_s=1.0, gain=0.1, variant="vision",
                   switch_threshold=1e-3, translation_gain=1.0, final_px=1.0)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=300)
    phase = r["phase"]
    k_sw, k_fin = int(np.argmax(phase == 2)), int(np.argmax(phase == 3))
    assert 0 < k_sw < k_fin  # rotation, then translation, then the IBVS finish
    assert np.all(np.diff(phase) >= 0)  # latched: never goes back
    assert np.linalg.norm(r["pose_error"][-1]) < 1e-6
    assert r["feature_error_px"][-1] < 1e-4
    assert np.all(np.isfinite(r["V_C"]))


def test_pencil_estimate_recovers_E_for_exact_box_corners():
    """The 8 corners of a box: the 8-point design matrix has rank 7 for every view pair."""
    from models.target import box_corners

    X0, Xd, _ = egt_demo()
    p_WP = box_corners([0.4, 0.3, 0.2]) + np.array([1.0, 2.0, 0.5])
    uv_a, _ = CAM.project_world(X0, p_WP)
    uv_d, _ = CAM.project_world(Xd, p_WP)
    assert estimate_fundamental(uv_a, uv_d, raise_on_degenerate=False).degenerate
    E = estimate_essential_pencil(CAM.to_normalized(uv_a), CAM.to_normalized(uv_d))
    E_true = essential_from_poses(X0, Xd)
    cos = abs(np.sum(E * E_true)) / (np.linalg.norm(E) * np.linalg.norm(E_true))
    assert cos > 1 - 1e-9
    # Identical views: the null space is 3-D, no estimate.
    assert estimate_essential_pencil(CAM.to_normalized(uv_d), CAM.to_normalized(uv_d)) is None


@pytest.fixture(scope="module")
def rives_case():
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task
    from simulation.scenario import load_scenario

    kin = PumaKinematics()
    s = load_scenario("rives")
    task = resolve_task(s, kin)
    return s, task, kin, make_law(s, task, kin)


@pytest.mark.parametrize("baseline_m", [0.0, 1e-9])
def test_identical_views_and_tiny_baselines_fall_back_without_nan(rives_case, baseline_m):
    from vision.epipolar_estimate import estimate_epipolar

    s, task, kin, law = rives_case
    X_WCd = kin.X_WC(task.q_desired)
    X = X_WCd.copy()
    X[:3, 3] += baseline_m * X_WCd[:3, 0]
    X_WT = task.X_WT(0.0)
    uv, Z = task.camera.project_world(X, transform_points(X_WT, task.p_TM))
    vis = np.ones(task.num_points, bool)
    F, _, _, status = estimate_epipolar(uv, task.uv_desired, vis)
    for F_in, valid in ((F, bool(status[0] > 0.5)), (None, False), (np.full((3, 3), 0.0), True)):
        obs = Observation(uv=uv, uv_desired=task.uv_desired, Z=Z, visible=vis,
                          q=task.q_desired.copy(), F=F_in, epipolar_valid=valid)
        cmd = law.command(obs, law.initial_memory())
        assert np.all(np.isfinite(cmd.qdot)) and np.all(np.isfinite(cmd.memory))
        assert np.all(np.isfinite(cmd.diagnostics))
        assert cmd.diagnostics[DIAG_INDEX["phase"]] == 3  # latched IBVS fallback
        assert RivesMemory(cmd.memory).phase == 3
        assert Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]])) & Fault.EPIPOLAR_DEGENERATE
        assert np.max(np.abs(cmd.qdot)) < 1e-6  # at (or 1 nm from) the goal: ~no motion
        cmd2 = law.command(obs, cmd.memory)  # stays latched
        assert RivesMemory(cmd2.memory).phase == 3


def test_spurious_180_degree_equilibrium_is_detected_and_left():
    # Desired camera looking along world +y; the current one 0.5 m behind it on its optical
    # axis, rotated 180 deg about that axis (= the baseline): x^T F x == 0 for every mark.
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    X0 = Xd.copy()
    X0[:3, 3] -= 0.5 * Xd[:3, 2]
    X0[:3, :3] = Xd[:3, :3] @ _rot(2, np.pi)
    p_WP = np.array([1.1, 2.0, 0.0]) + np.random.default_rng(3).uniform(-0.3, 0.3, (12, 3))
    e0 = epipolar_rows(essential_from_poses(X0, Xd), normalized_points(X0, p_WP))[0]
    assert np.max(np.abs(e0)) < 1e-12  # the equilibrium is real
    law = RivesLaw(CAM, None, np.ones(12), period_s=0.1, gain=1.0, switch_threshold=1e-2,
                   translation_gain=1.0, final_px=1.0)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=200)
    faults = r["faults"].astype(int)
    assert faults[0] & Fault.SPURIOUS_EQUILIBRIUM
    assert r["phase"][0] == 1  # no switch on the spurious equilibrium
    assert r["memory"][-1, MEMORY.index("spurious_detections")] == 1
    k_sw = int(np.argmax(r["phase"] == 2))
    assert k_sw > 0
    assert np.linalg.norm(r["pose_error"][k_sw, 3:]) < 0.02  # switched at the true alignment
    assert not faults[-1] & Fault.SPURIOUS_EQUILIBRIUM
    assert np.linalg.norm(r["pose_error"][-1]) < 1e-4
    assert np.all(np.isfinite(r["V_C"]))


def test_phase_switch_is_latched_and_logged():
    X0, Xd, p_WP = egt_demo()
    law = RivesLaw(CAM, None, np.ones(30), period_s=0.5, gain=0.2, variant="egt",
                   switch_threshold=1e-3, translation_gain=0.1, final_px=0.0)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=120)
    k_sw = int(np.argmax(r["phase"] == 2))
    assert np.all(r["phase"][k_sw:] == 2) and np.all(r["phase"][:k_sw] == 1)
    assert r["memory"][-1, MEMORY.index("switch_time_s")] == pytest.approx(0.5 * k_sw)
    phi = r["phi1_norm"]
    assert phi[k_sw] < 1e-3 <= phi[k_sw - 1]


def test_command_maps_the_twist_like_ibvs(rives_case):
    s, task, kin, law = rives_case
    diag = empty_diagnostics()
    V_C = np.array([0.01, -0.02, 0.03, 0.1, -0.05, 0.2])
    obs = Observation(uv=task.uv_desired, uv_desired=task.uv_desired, Z=task.Z_desired,
                      visible=np.ones(task.num_points, bool), q=task.q0.copy())
    qdot = law.ibvs.to_joint_rates(obs, V_C, diag)
    np.testing.assert_allclose(kin.J_C(task.q0) @ qdot, V_C, atol=1e-9)


def test_closed_puma_loop_converges(rives_case):
    from simulation.simulate import simulate_task

    s, task, kin, law = rives_case
    task.duration_s = 3.0
    r = simulate_task(task, law, stop_after_converged_s=0.1, kinematics=kin)
    assert r.status == "converged", r.message
    assert r.metrics["final_feature_error_px"] < 1.0
    phase = r.logs["diagnostics"][:, DIAG_INDEX["phase"]]
    assert {1.0, 2.0, 3.0} <= set(phase.tolist())
    assert np.all(np.diff(phase[phase > 0]) >= 0)
    assert np.all(np.isfinite(r.logs["state"]))


def test_phase_times_from_diagnostics_log():
    from experiments.report_rives import phase_times

    T = 0.02
    for phases, switch, final in (([0, 1, 1, 2, 2, 3, 3], 3, 5), ([0, 1, 3, 3], None, 2)):
        d = np.zeros((len(phases), len(DIAG_INDEX)))
        d[:, DIAG_INDEX["phase"]] = phases
        out = phase_times({"diagnostics": d, "diagnostics_t": T * np.arange(len(phases))}, T)
        assert out["phase_switch_iteration"] == switch
        assert out["final_phase_iteration"] == final
        assert out["phase_switch_time_s"] == (None if switch is None else pytest.approx(T * switch))


def test_a_stalled_phase_2_hands_over_to_ibvs(rives_case):
    """Phase 2 that stops making progress (e.g. under noise) latches the IBVS finish."""
    from controllers.rives import FINAL_BY_STALL, STALL_FRAMES
    from vision.epipolar_estimate import estimate_epipolar
    from vision.marks import observe_marks

    s, task, kin, law = rives_case
    X_WCd = task.X_WT0 @ task.X_TCd
    X_WC = X_WCd.copy()
    X_WC[:3, 3] += X_WCd[:3, :3] @ np.array([0.03, -0.02, 0.0])  # aligned, translated
    uv, Z, vis = observe_marks(task.camera, X_WC, task.X_WT0, task.p_TM)
    F, _, _, status = estimate_epipolar(uv, task.uv_desired, vis)
    assert status[0] == 1.0
    memory = law.initial_memory()
    phases = []
    for k in range(STALL_FRAMES + 10):  # the camera never moves: the error cannot improve
        obs = Observation(uv=uv, uv_desired=task.uv_desired, Z=Z, visible=vis, q=task.q0,
                          F=F, epipolar_valid=True, t=k * 0.02)
        cmd = law.command(obs, memory)
        memory = cmd.memory
        phases.append(int(cmd.diagnostics[DIAG_INDEX["phase"]]))
    assert obs.feature_error_px() > law.final_px  # not the ordinary hand-over
    assert phases[0] == 2, "aligned orientation: the switch happens at once"
    k3 = phases.index(3)
    assert STALL_FRAMES <= k3 <= STALL_FRAMES + 1 and set(phases[k3:]) == {3}
    assert RivesMemory(memory).final_reason == FINAL_BY_STALL
