"""RIVES (controllers/rives.py) on the paths the mutation run found unchecked: the checked
translation gradient, the pencil's SVD fallback and its root selection over several view
pairs, phase 1 on a visible subset, the switch when the rotation cannot be recovered, the
constructor's checks and what it hands to its IBVS, the free camera's integration rule and its
phase-3 IBVS on a subset.

References: FD interaction matrices of a hand projection and Drake's camera Jacobian
(tests/references.py), essential matrices from known poses, the rotational rows and the
dls damping written out, and the documented integration rule."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from egt_free_camera import egt_camera_pose, free_camera_rollout
from references import PlantReference, fd_interaction, project_by_hand

import controllers.epipolar_task as epipolar_task
from controllers.base import DIAG_INDEX, Fault, Observation, faults_of, frame_observation
from controllers.epipolar_task import epipolar_rows, estimate_essential_pencil
from controllers.rives import MEMORY, RivesLaw, RivesMemory, vision_translation_gradient
from models.target import box_corners
from vision.camera import PinholeCamera
from vision.epipolar import essential_from_poses
from vision.transforms import rotation_from_axis_angle

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def _cos(E, E_ref):
    """|cos| of the angle between two matrices (E is defined up to scale and sign)."""
    return abs(np.sum(E * E_ref)) / (np.linalg.norm(E) * np.linalg.norm(E_ref))


def _marks_world(task):
    return task.p_TM @ task.X_WT0[:3, :3].T + task.X_WT0[:3, 3]


def _exact_rows_by_hand(Fn, xy):
    """L_i = (Fn x_i)[0:2] . L_w(x_i, y_i) + e_i (y_i, -x_i, 0) and e_i = x_i^T Fn x_i."""
    xh = np.column_stack([xy, np.ones(len(xy))])
    x, y = xy.T
    lines = xh @ Fn.T
    e = np.einsum("ni,ni->n", xh, lines)
    L = (lines[:, :1] * np.column_stack([x * y, -(1 + x * x), y])
         + lines[:, 1:2] * np.column_stack([1 + y * y, -x * y, -x])
         + e[:, None] * np.column_stack([y, -x, np.zeros_like(x)]))
    return L, e


# ----------------------------------------------------------------------------- translation
def test_vision_translation_gradient_is_Lv_pinv_e_and_the_first_order_position_error(case_task):
    """The camera aligned with the desired one and displaced by delta (in C): the gradient is
    pinv(L_v) (s - s*) with L_v the translational block of the FD interaction matrix at the
    current view, and to first order it is delta itself (relative error ~ |delta| / Z ~ 5 %)."""
    X_WCd = PlantReference().set(case_task.q_desired).X_WC().GetAsMatrix4()
    delta = np.array([0.01, -0.02, 0.015])
    X_WC = X_WCd.copy()
    X_WC[:3, 3] += X_WCd[:3, :3] @ delta
    p_WM = _marks_world(case_task)
    uv, Z = project_by_hand(case_task.camera, X_WC, p_WM)
    uv_d, _ = project_by_hand(case_task.camera, X_WCd, p_WM)
    g = vision_translation_gradient(uv, uv_d, Z, case_task.camera)
    L_v = fd_interaction(case_task.camera, X_WC, p_WM)[:, :3]
    np.testing.assert_allclose(g, np.linalg.pinv(L_v) @ (uv - uv_d).reshape(-1), rtol=1e-6)
    np.testing.assert_allclose(g, delta, atol=0.1 * np.linalg.norm(delta))


# ----------------------------------------------------------------------------- pencil
def _box_views(seed, n):
    """n seeded current poses around EGT's start, the desired pose of EGT's demo, and the 8
    corners of a box in front of both (rank-7 design matrix for every pair)."""
    p_WP = box_corners([0.4, 0.3, 0.2]) + np.array([1.0, 2.0, 0.5])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        X0 = egt_camera_pose(rotation_from_axis_angle(0.3 * rng.normal(size=3)),
                             np.array([1.0, -0.2, 0.5]) + 0.4 * rng.normal(size=3))
        uv_a, Za = CAM.project_world(X0, p_WP)
        uv_d, Zd = CAM.project_world(Xd, p_WP)
        if np.all(Za > 0.1) and np.all(Zd > 0.1):
            out.append((CAM.to_normalized(uv_a), CAM.to_normalized(uv_d),
                        essential_from_poses(X0, Xd)))
    return out


def test_pencil_recovers_E_for_box_corners_from_several_view_pairs():
    """Whichever member of the pencil F1 + a F2 is the essential one (a = any real root of
    the cubic, small or large), it is found: E agrees with the poses' [t]x R."""
    for xy, xy_d, E_true in _box_views(seed=0, n=6):
        E = estimate_essential_pencil(xy, xy_d)
        assert E is not None
        assert _cos(E, E_true) > 1 - 1e-9


def test_pencil_falls_back_to_numpys_svd_when_lapack_does_not_converge(monkeypatch):
    """gesvd reporting non-convergence (info > 0, its outputs garbage): the estimate comes from
    numpy's full SVD instead and is still the true E (8 x 9 design matrix: a full V^T is
    needed for the two null vectors)."""
    def failing_gesvd(A, compute_uv=1, full_matrices=1):
        n, m = A.shape
        return np.eye(n), np.ones(min(n, m)), np.eye(m), 1

    monkeypatch.setattr(epipolar_task, "_GESVD", failing_gesvd)
    for xy, xy_d, E_true in _box_views(seed=1, n=2):
        E = estimate_essential_pencil(xy, xy_d)
        assert E is not None and _cos(E, E_true) > 1 - 1e-9


# ----------------------------------------------------------------------------- RivesLaw
def _egt_scene(n=30, seed=0):
    d = np.pi / 180
    R0 = (rotation_from_axis_angle([0, 0, 10 * d]) @ rotation_from_axis_angle([0, -10 * d, 0])
          @ rotation_from_axis_angle([20 * d, 0, 0]))
    X0 = egt_camera_pose(R0, [-0.2, -1.0, 0.2])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    p_WP = np.array([1.0, 2.0, 0.7]) + np.random.default_rng(seed).uniform(-1, 1, (n, 3)) / 3
    return X0, Xd, p_WP


def _egt_frame(hidden: int):
    """The EGT scene's first frame with mark `hidden` out of view: uv, uv_d (30, 2) px,
    Z, Z_d (30,) m, the visibility mask and the Observation (its F from the 8-point)."""
    X0, Xd, p_WP = _egt_scene()
    uv, Z = project_by_hand(CAM, X0, p_WP)
    uv_d, Z_d = project_by_hand(CAM, Xd, p_WP)
    vis = np.ones(30, bool)
    vis[hidden] = False
    return uv, uv_d, Z, Z_d, vis, frame_observation(uv, uv_d, Z, vis, np.zeros(6))


def test_phase1_on_a_visible_subset_flags_few_visible_and_uses_only_those_marks():
    """One of 30 marks hidden: n_visible 29, FEW_VISIBLE, phase 1, and
    V = (0, -gain L^+ e) with the exact rows over the 29 visible marks (written out)."""
    uv, uv_d, Z, Z_d, vis, obs = _egt_frame(4)
    assert obs.epipolar_valid
    law = RivesLaw(CAM, None, Z_d, period_s=1.0, gain=0.3, switch_threshold=1e-6)
    diag = np.zeros(8)
    V, mem = law.camera_twist(obs, law.initial_memory(), diag)
    assert diag[DIAG_INDEX["n_visible"]] == 29 and diag[DIAG_INDEX["phase"]] == 1
    assert Fault.FEW_VISIBLE in faults_of(diag)
    Fn = CAM.K.T @ obs.F @ CAM.K
    Fn /= np.linalg.norm(Fn)
    L, e = _exact_rows_by_hand(Fn, CAM.to_normalized(uv[vis]))
    np.testing.assert_allclose(V, np.r_[np.zeros(3), -0.3 * np.linalg.pinv(L) @ e],
                               atol=1e-12)
    assert RivesMemory(mem).e_norm == pytest.approx(np.linalg.norm(e), rel=1e-12)
    d = uv[vis] - uv_d[vis]
    assert diag[DIAG_INDEX["feature_error_px"]] == pytest.approx(
        np.sqrt(np.mean(np.sum(d * d, axis=1))), rel=1e-12)
    # All 30 visible: no FEW_VISIBLE.
    diag = np.zeros(8)
    law.camera_twist(frame_observation(uv, uv_d, Z, np.ones(30, bool), np.zeros(6)),
                     law.initial_memory(), diag)
    assert diag[DIAG_INDEX["n_visible"]] == 30 and faults_of(diag) == Fault.NONE


def test_switch_without_a_recoverable_rotation_proceeds_for_any_spurious_angle(case_task, kin):
    """Below the switch threshold with a rank-1 F (no pose recoverable) the angle counts as 0,
    so even with spurious_angle 0.5 rad the law switches to phase 2 rather than recovering."""
    from vision.marks import observe_marks

    uv, Z, vis = observe_marks(case_task.camera, kin.X_WC(case_task.q0), case_task.X_WT0,
                               case_task.p_TM)
    obs = frame_observation(uv, case_task.uv_desired, Z, vis, case_task.q0, t=0.4)
    U, s, Vt = np.linalg.svd(obs.F)
    obs.F = s[0] * np.outer(U[:, 0], Vt[0])
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, switch_threshold=1e9,
                   spurious_angle=0.5)
    _, mem = law.camera_twist(obs, law.initial_memory(), np.zeros(8))
    assert RivesMemory(mem).phase == 2 and RivesMemory(mem).recovering == 0
    assert RivesMemory(mem).switch_time_s == pytest.approx(0.4)


@pytest.mark.parametrize("key", ["gain", "switch_threshold", "period_s"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_rives_constructor_refuses_a_non_positive_or_non_finite_parameter(key, bad):
    kw = {"gain": 1.0, "switch_threshold": 1e-2, "period_s": 0.02, key: bad}
    period = kw.pop("period_s")
    with pytest.raises(ValueError, match=key):
        RivesLaw(CAM, None, np.ones(8), period, **kw)


@pytest.mark.parametrize("key", ["translation_gain", "final_px"])
def test_rives_constructor_accepts_zero_but_refuses_negative_gains_and_thresholds(key):
    RivesLaw(CAM, None, np.ones(8), 0.02, **{key: 0.0})
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=key):
            RivesLaw(CAM, None, np.ones(8), 0.02, **{key: bad})


def test_rotational_rows_refuses_an_unknown_form_naming_it():
    with pytest.raises(ValueError, match="bogus"):
        epipolar_rows(np.eye(3), np.zeros((8, 2)), "bogus")
    with pytest.raises(ValueError, match="rows 'bogus'"):
        RivesLaw(CAM, None, np.ones(8), 0.02, rows="bogus")


def test_initial_memory_layout_without_warnings():
    law = RivesLaw(CAM, None, np.ones(8), 0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. numpy deprecations
        m = law.initial_memory()
    assert m.shape == (len(MEMORY),)
    assert RivesMemory(m).phase == 1.0
    for key in ("switch_time_s", "switch_iteration", "final_time_s"):
        assert getattr(RivesMemory(m), key) == -1.0
    assert RivesMemory(m).best_error_px == np.finfo(np.float64).max
    rest = [i for i, k in enumerate(MEMORY)
            if k not in ("phase", "switch_time_s", "switch_iteration", "final_time_s",
                         "best_error_px")]
    np.testing.assert_array_equal(m[rest], 0.0)


def test_phase3_ibvs_gets_the_received_depths_and_damping_parameters(case_task, kin):
    """Phase 3 with depths received twice the true ones, sigma_threshold 0.5 and max_damping
    0.1: the IBVS twist uses
    L_fd diag(1/2, 1/2, 1/2, 1, 1, 1) (translational block ~ 1/Z), and the joint mapping damps
    with d = 0.1 sqrt(1 - (s_min / 0.5)^2), s_min of Drake's J_C(q0) (~0.2 < 0.5)."""
    from vision.marks import observe_marks

    q = case_task.q0
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, gain=1.0,
                   sigma_threshold=0.5, max_damping=0.1)
    uv, Z, vis = observe_marks(case_task.camera, kin.X_WC(q), case_task.X_WT0, case_task.p_TM)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=2.0 * Z, visible=vis, q=q)
    mem = law.initial_memory()
    RivesMemory(mem).phase = 3.0
    X_WC = PlantReference().set(q).X_WC().GetAsMatrix4()
    L = fd_interaction(case_task.camera, X_WC, _marks_world(case_task))
    L = L * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    V_ref = -np.linalg.pinv(L) @ (uv - case_task.uv_desired).reshape(-1)
    V, _ = law.camera_twist(obs, mem, np.zeros(8))
    np.testing.assert_allclose(V, V_ref, rtol=1e-6, atol=1e-8)
    cmd = law.command(obs, mem)
    s_min = np.linalg.svd(PlantReference().set(q).J_C(), compute_uv=False)[-1]
    assert s_min < 0.5
    assert cmd.diagnostics[DIAG_INDEX["damping"]] == pytest.approx(
        0.1 * np.sqrt(1.0 - (s_min / 0.5) ** 2), rel=1e-6)


# ----------------------------------------------------------------------------- free camera
def test_free_camera_rollout_integrates_the_twist_as_documented_from_an_integer_pose():
    """p <- p + R v T and R <- R exp([w] T), frame by frame, from a start pose given as an
    integer array (EGT's f_Rt2H(I, t) has entries 0 and +-1; it is taken as float)."""
    X0 = egt_camera_pose(np.eye(3), [1.0, -1.0, 0.0]).astype(int)
    Xd = egt_camera_pose(rotation_from_axis_angle([0.1, -0.05, 0.08]), [1.1, 0.5, 0.0])
    p_WP = np.array([1.0, 2.0, 0.7]) + np.random.default_rng(0).uniform(-1, 1, (30, 3)) / 3
    law = RivesLaw(CAM, None, np.ones(30), period_s=0.5, gain=0.2, variant="egt",
                   switch_threshold=1e-3, translation_gain=0.5, final_px=0.0)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=4)
    X, V = r["X_WC"], r["V_C"]
    np.testing.assert_array_equal(X[0], X0)
    assert np.linalg.norm(V[0]) > 1e-3  # it moves
    for k in range(3):
        R = X[k, :3, :3]
        np.testing.assert_allclose(X[k + 1, :3, 3], X[k, :3, 3] + R @ V[k, :3] * 0.5,
                                   atol=1e-12)
        np.testing.assert_allclose(X[k + 1, :3, :3], R @ rotation_from_axis_angle(0.5 * V[k, 3:]),
                                   atol=1e-12)


def test_free_camera_phase3_ibvs_runs_on_the_marks_in_front():
    """8 marks, one between the two cameras (behind the current one): 7 visible, so no F and
    phase 3 at once; the twist is -gain pinv(L) e over the 7 (FD interaction matrix)."""
    Xd = egt_camera_pose(np.eye(3), [0.0, 0.0, 0.0])  # looking along world +y
    X0 = egt_camera_pose(rotation_from_axis_angle([0.0, 0.0, 0.05]), [0.05, 0.3, 0.02])
    # 0.5-1.1 m ahead of the current camera (a visible mark may be nearer than 1 m)
    p_WP = np.array([0.0, 1.1, 0.0]) + np.random.default_rng(2).uniform(-0.3, 0.3, (8, 3))
    p_WP[3] = [0.0, 0.15, 0.0]  # in front of Xd (y = 0), behind X0 (y = 0.3)
    law = RivesLaw(CAM, None, np.ones(8), period_s=0.1, gain=0.7)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=1)
    assert r["phase"][0] == 3
    front = np.r_[0:3, 4:8]
    uv, _ = project_by_hand(CAM, X0, p_WP[front])
    uv_d, _ = project_by_hand(CAM, Xd, p_WP[front])
    L = fd_interaction(CAM, X0, p_WP[front])
    np.testing.assert_allclose(r["V_C"][0], -0.7 * np.linalg.pinv(L) @ (uv - uv_d).reshape(-1),
                               rtol=1e-6, atol=1e-9)


def _hartley_by_hand(x):
    """Centroid to the origin, mean distance sqrt(2), homogeneous (Hartley 1997)."""
    c = x.mean(axis=0)
    d = np.linalg.norm(x - c, axis=1).mean()
    return np.column_stack([(x - c) * np.sqrt(2.0) / d, np.ones(len(x))])


def _pencil_verdict_against_the_criterion(xy, xy_d, E_true):
    """estimate_essential_pencil returns None iff max(s8, 1e-6 s1) / s7 > 0.5 for the singular
    values of the Hartley-normalized design matrix (built here by hand, rows x_d (x) x_a),
    else E of the poses. Returns whether it refused."""
    A = np.einsum("ni,nj->nij", _hartley_by_hand(xy_d), _hartley_by_hand(xy)).reshape(-1, 9)
    s = np.r_[np.linalg.svd(A, compute_uv=False), np.zeros(9)][:9]
    ratio = max(s[7], 1e-6 * s[0]) / s[6]
    assert abs(ratio - 0.5) > 0.05  # the verdict is not a rounding question
    E = estimate_essential_pencil(xy, xy_d)
    assert (E is None) == (ratio > 0.5), ratio
    if E is not None:
        assert _cos(E, E_true) > 1 - 1e-6
    return E is None


def test_pencil_refuses_near_planar_marks_as_the_documented_rank_criterion_says():
    """12 marks ever closer to a plane (off it by 0 ... 0.1 m, exact projections): s8 / s7 of
    the design matrix decides (ratios 0.28 ... 0.71 here, none near 0.5); both outcomes."""
    X0 = egt_camera_pose(rotation_from_axis_angle([0.1, -0.2, 0.15]), [0.8, -0.3, 0.4])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    rng = np.random.default_rng(0)
    outcomes = set()
    for dev in (0.0, 1e-4, 1e-3, 1e-2, 3e-2, 0.1):
        p = np.column_stack([rng.uniform(0.5, 1.5, 12), 2.0 + dev * rng.normal(size=12),
                             rng.uniform(-0.4, 0.4, 12)])
        outcomes.add(_pencil_verdict_against_the_criterion(
            CAM.to_normalized(CAM.project_world(X0, p)[0]),
            CAM.to_normalized(CAM.project_world(Xd, p)[0]), essential_from_poses(X0, Xd)))
    assert outcomes == {True, False}


def test_pencil_refuses_a_micrometre_baseline_by_the_rank_tol_floor():
    """The box's 8 corners (s8 ~ 0: rank 7 for any baseline) seen across baselines of 1 mm
    down to 1 um: s7 shrinks with the baseline, and below ~10 um the floor 1e-6 s1 exceeds
    s7 / 2, so the baseline counts as zero (ratios 0.006, 0.06, 2.1, 6.3)."""
    p = box_corners([0.4, 0.3, 0.2]) + np.array([1.0, 2.0, 0.5])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    xy_d = CAM.to_normalized(CAM.project_world(Xd, p)[0])
    verdicts = []
    for b in (1e-3, 1e-4, 3e-6, 1e-6):
        X0 = egt_camera_pose(rotation_from_axis_angle([0.05, -0.1, 0.08]),
                             [1.1 + b, 0.5 - 0.5 * b, 0.3 * b])
        verdicts.append(_pencil_verdict_against_the_criterion(
            CAM.to_normalized(CAM.project_world(X0, p)[0]), xy_d, essential_from_poses(X0, Xd)))
    assert verdicts == [False, False, True, True]


def test_pencil_works_from_seven_marks():
    """N = 7 (documented minimum): the design matrix is 7 x 9, its null space 2-D, and the
    essential member of the pencil is E of the poses."""
    X0, Xd, p_WP = _egt_scene(n=7, seed=4)
    xy = CAM.to_normalized(project_by_hand(CAM, X0, p_WP)[0])
    xy_d = CAM.to_normalized(project_by_hand(CAM, Xd, p_WP)[0])
    E = estimate_essential_pencil(xy, xy_d)
    assert E is not None and _cos(E, essential_from_poses(X0, Xd)) > 1 - 1e-9
    assert estimate_essential_pencil(xy[:6], xy_d[:6]) is None  # below the minimum


def test_normalized_fundamental_sources_and_unit_norm():
    """'estimator': Fn = K^T F K / ||.||_F from the loop's valid F (>= 8 visible); 'pencil': the
    law's own estimate on the visible marks (flags given as 0/1), also of unit norm; nothing
    from 7 visible marks."""
    from controllers.epipolar_task import normalized_fundamental

    X0, Xd, p_WP = _egt_scene()
    uv, Z = project_by_hand(CAM, X0, p_WP)
    uv_d, _ = project_by_hand(CAM, Xd, p_WP)
    obs = frame_observation(uv, uv_d, Z, np.ones(30, bool), np.zeros(6))
    Fn, src = normalized_fundamental(obs.F, True, uv, uv_d, np.ones(30, bool), CAM)
    ref = CAM.K.T @ obs.F @ CAM.K
    assert src == "estimator"
    np.testing.assert_allclose(Fn, ref / np.linalg.norm(ref), atol=1e-12)
    flags = np.ones(30, int)
    flags[:23] = 0  # 7 left
    assert normalized_fundamental(obs.F, True, uv, uv_d, flags, CAM) == (None, "")
    # The box's 8 corners (rank-7 rows, where the pencil is needed) and a 9th mark, hidden.
    p_WP = np.vstack([box_corners([0.4, 0.3, 0.2]) + np.array([1.0, 2.0, 0.5]), [1.0, 2.0, 0.5]])
    uv, _ = project_by_hand(CAM, X0, p_WP)
    uv_d, _ = project_by_hand(CAM, Xd, p_WP)
    uv[8] = [1e4, -1e4]  # a hidden mark may hold anything
    flags = np.r_[np.ones(8, int), 0]
    Fn, src = normalized_fundamental(None, False, uv, uv_d, flags, CAM)
    assert src == "pencil"
    assert np.linalg.norm(Fn) == pytest.approx(1.0, rel=1e-12)
    assert _cos(Fn, essential_from_poses(X0, Xd)) > 1 - 1e-9


def test_camera_twist_leaves_the_callers_memory_and_resets_the_norms_without_F(case_task, kin):
    from vision.marks import observe_marks

    uv, Z, vis = observe_marks(case_task.camera, kin.X_WC(case_task.q0), case_task.X_WT0,
                               case_task.p_TM)
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    obs = frame_observation(uv, case_task.uv_desired, Z, vis, case_task.q0)
    mem0 = law.initial_memory()
    kept = mem0.copy()
    _, mem = law.camera_twist(obs, mem0, np.zeros(8))
    np.testing.assert_array_equal(mem0, kept)  # a new memory, the input is not written
    m = RivesMemory(mem)
    assert m.frame == 1 and m.e_norm > 0 and m.phi1_norm > 0
    vis7 = vis.copy()
    vis7[0] = False  # 7 marks: no F at all
    obs7 = frame_observation(uv, case_task.uv_desired, Z, vis7, case_task.q0)
    _, mem7 = law.camera_twist(obs7, mem, np.zeros(8))
    assert RivesMemory(mem7).phase == 3
    assert RivesMemory(mem7).e_norm == 0.0 and RivesMemory(mem7).phi1_norm == 0.0


def _rotated_about_the_optical_axis(theta):
    """The desired camera of EGT's demo and a current one 0.5 m behind it on its optical axis
    (the baseline), rotated by theta about that axis: R_CdC = Rz(theta), theta u = (0, 0,
    theta). 20 marks 1.5 m ahead."""
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    X0 = Xd.copy()
    X0[:3, 3] -= 0.5 * Xd[:3, 2]
    X0[:3, :3] = Xd[:3, :3] @ rotation_from_axis_angle([0.0, 0.0, theta])
    p_WP = np.array([1.1, 2.0, 0.0]) + np.random.default_rng(3).uniform(-0.3, 0.3, (20, 3))
    uv, Z = project_by_hand(CAM, X0, p_WP)
    uv_d, Z_d = project_by_hand(CAM, Xd, p_WP)
    return frame_observation(uv, uv_d, Z, np.ones(20, bool), np.zeros(6)), Z_d


def test_a_spurious_equilibrium_is_counted_flagged_and_rotated_away_from():
    """A switch candidate 170 deg from alignment (> spurious_angle = 90 deg): recovering = 1,
    one more detection, SPURIOUS_EQUILIBRIUM, and V = (0, -gain theta u(R_CdC))."""
    obs, Z_d = _rotated_about_the_optical_axis(np.deg2rad(170.0))
    law = RivesLaw(CAM, None, Z_d, 0.1, gain=0.8, switch_threshold=1e9)
    mem = law.initial_memory()
    RivesMemory(mem).spurious_detections = 1.0
    diag = np.zeros(8)
    V, mem = law.camera_twist(obs, mem, diag)
    assert RivesMemory(mem).recovering == 1.0 and RivesMemory(mem).spurious_detections == 2.0
    assert RivesMemory(mem).phase == 1
    assert Fault.SPURIOUS_EQUILIBRIUM in faults_of(diag)
    np.testing.assert_allclose(V, [0, 0, 0, 0, 0, -0.8 * np.deg2rad(170.0)], atol=1e-6)


@pytest.mark.parametrize("theta, cleared", [(0.3, True), (0.8, False)])
def test_recovery_rotates_by_theta_u_and_ends_below_the_default_recover_angle(theta, cleared):
    """While recovering: V = (0, -gain theta u(R_CdC)); below recover_angle (default 0.5 rad)
    the flag is cleared to 0, above it stays 1."""
    obs, Z_d = _rotated_about_the_optical_axis(theta)
    law = RivesLaw(CAM, None, Z_d, 0.1, gain=0.8)
    mem = law.initial_memory()
    RivesMemory(mem).recovering = 1.0
    V, mem = law.camera_twist(obs, mem, np.zeros(8))
    assert RivesMemory(mem).recovering == (0.0 if cleared else 1.0)
    np.testing.assert_allclose(V, [0, 0, 0, 0, 0, -0.8 * theta], atol=1e-6)


def _aligned_translated(case_task, delta):
    X_WCd = PlantReference().set(case_task.q_desired).X_WC().GetAsMatrix4()
    X_WC = X_WCd.copy()
    X_WC[:3, 3] += X_WCd[:3, :3] @ delta
    uv, Z = project_by_hand(case_task.camera, X_WC, _marks_world(case_task))
    return frame_observation(uv, case_task.uv_desired, Z, np.ones(8, bool), case_task.q_desired,
                             camera_pose_error=np.r_[delta, 0.0, 0.0, 0.0])


def test_phase2_with_the_default_gains_and_final_px(case_task, kin):
    """Defaults gain 4, translation_gain 1.5, final_px 3: an aligned camera displaced by delta,
    egt variant: V = -4 [1.5 * 2 delta; phi1] (phi1 from the rows written out) while the
    feature error is above 3 px; below 3 px phase 3 is latched (FINAL_BY_ERROR)."""
    from controllers.rives import FINAL_BY_ERROR

    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02, variant="egt")
    direction = np.array([0.6, -0.8, 0.0])
    err_per_m = _aligned_translated(case_task, 0.01 * direction).feature_error_px() / 0.01
    for err_px, phase in ((3.5, 2), (2.5, 3)):
        obs = _aligned_translated(case_task, err_px / err_per_m * direction)
        assert abs(obs.feature_error_px() - err_px) < 0.2  # ~linear at these scales
        mem = law.initial_memory()
        RivesMemory(mem).phase = 2.0
        V, mem = law.camera_twist(obs, mem, np.zeros(8))
        assert RivesMemory(mem).phase == phase
        if phase == 3:
            assert RivesMemory(mem).final_reason == FINAL_BY_ERROR
            continue
        Fn = case_task.camera.K.T @ obs.F @ case_task.camera.K
        Fn /= np.linalg.norm(Fn)
        L, e = _exact_rows_by_hand(Fn, case_task.camera.to_normalized(obs.uv))
        delta = obs.camera_pose_error[:3]
        np.testing.assert_allclose(V, -4.0 * np.r_[3.0 * delta, np.linalg.pinv(L) @ e],
                                   atol=1e-9)


def test_free_camera_rollout_that_loses_the_target_records_a_zero_twist():
    """Only 2 of 8 marks in front of the camera: no F (phase 3) and too few marks for IBVS
    (TARGET_LOST): the rollout records V = 0 and the camera stays where it is."""
    Xd = egt_camera_pose(np.eye(3), [0.0, 0.0, 0.0])  # looking along world +y
    p_WP = np.random.default_rng(5).uniform(-0.3, 0.3, (8, 3))
    p_WP[:, 1] = np.r_[2.0, 2.2, -np.ones(6)]  # 6 marks behind the camera
    X0 = Xd.copy()
    X0[:3, 3] = [0.05, 0.0, 0.02]
    law = RivesLaw(CAM, None, np.ones(8), period_s=0.1)
    r = free_camera_rollout(law, X0, Xd, p_WP, steps=2)
    np.testing.assert_array_equal(r["V_C"], np.zeros((2, 6)))
    np.testing.assert_array_equal(r["X_WC"][1], X0)
    assert Fault.TARGET_LOST in Fault(int(r["faults"][0])) and r["phase"][0] == 3


def test_rives_default_max_damping_near_the_wrist_singularity(case_task, kin):
    """Defaults sigma_threshold 0.02, max_damping 0.05 (handed to its IBVS joint mapping):
    d = 0.05 sqrt(1 - (s_min / 0.02)^2), s_min of Drake's J_C (q5 = 0.02: s_min ~ 0.01)."""
    q = case_task.q_desired.copy()
    q[4] = 0.02
    law = RivesLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    obs = Observation(uv=case_task.uv_desired, uv_desired=case_task.uv_desired,
                      Z=case_task.Z_desired, visible=np.ones(8, bool), q=q)
    s_min = np.linalg.svd(PlantReference().set(q).J_C(), compute_uv=False)[-1]
    assert 0.002 < s_min < 0.018
    diag = np.zeros(8)
    law.ibvs.to_joint_rates(obs, np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0]), diag)
    assert diag[DIAG_INDEX["damping"]] == pytest.approx(
        0.05 * np.sqrt(1.0 - (s_min / 0.02) ** 2), rel=1e-6)


def test_the_inverse_map_hooks_get_the_frames_marks_and_make_the_twist():
    """RivesLaw's two inverse maps (the points the learned law overrides) receive, per phase,
    the visible marks (one of 30 hidden), the frame and its diagnostics, and what they return
    is what the twist is made of, with the analytic phi1 = pinv(L) e of the normalized F
    (by hand): phase 1 (0, -g phi1), phase 2 -g (beta t, phi1), phase 3 the final twist."""
    uv, uv_d, Z, Z_d, vis, obs = _egt_frame(7)
    Fn = CAM.K.T @ obs.F @ CAM.K
    Fn /= np.linalg.norm(Fn)
    xy = CAM.to_normalized(uv[vis])
    L, e = _exact_rows_by_hand(Fn, xy)
    phi1 = np.linalg.pinv(L) @ e
    t, final = np.array([1.0, 2.0, -3.0]), np.arange(6.0)
    calls = []

    class Hooked(RivesLaw):
        def translation_gradient(self, obs_, uv_, uv_d_, Z_, diag_):
            calls.append(("translation", uv_, uv_d_, Z_, obs_, diag_))
            return t

        def final_twist(self, obs_, diag_):
            calls.append(("final", obs_, diag_))
            return final

    law = Hooked(CAM, None, Z_d, period_s=1.0, gain=0.3, switch_threshold=1e-6,
                 translation_gain=0.7, final_px=0.0)
    for phase, expected in ((1, np.r_[np.zeros(3), -0.3 * phi1]),
                            (2, -0.3 * np.r_[0.7 * t, phi1]), (3, final)):
        calls.clear()
        mem = law.initial_memory()
        RivesMemory(mem).phase = phase
        diag = np.zeros(8)
        V, _ = law.camera_twist(obs, mem, diag)
        np.testing.assert_allclose(V, expected, rtol=1e-9, atol=1e-15)
        kinds = [c[0] for c in calls]
        assert kinds == {1: [], 2: ["translation"], 3: ["final"]}[phase]
        for c in calls:
            if c[0] == "translation":
                np.testing.assert_array_equal(c[1], uv[vis])
                np.testing.assert_array_equal(c[2], uv_d[vis])
                np.testing.assert_array_equal(c[3], Z[vis])
            else:
                assert c[1] is obs
            assert c[-2] is obs  # the learned maps read the whole frame
            assert c[-1] is diag  # and write into its diagnostics (their OOD score)
