"""The compiled kernels of the vision side of the frame against independent references.

The projection of the marks (vision.marks._project_kernel), the Hartley-normalized 8-point
estimate (vision.fundamental_estimation.fundamental_core, epipoles_kernel), the frame's
estimate with its status (vision.epipolar_estimate.epipolar_frame_kernel) and RIVES's
Fn = K^T F K / ||.|| (controllers.epipolar_task.unit_normalized_fundamental_kernel), each
checked against hand-computed values or the numpy expression written out here, including
the edge cases the numpy forms handled (hidden marks, zero depth, too few marks, coincident
points, identical views, non-finite input -> the caller's error).
"""

from __future__ import annotations

import numpy as np
import pytest
from references import STATE_AT_ZERO, chain_at

from controllers.epipolar_task import normalized_fundamental, unit_normalized_fundamental_kernel
from diagrams.ports import NonFiniteInputError as PortNonFiniteError
from vision.camera import PinholeCamera
from vision.epipolar_estimate import estimate_epipolar_unchecked
from vision.errors import NonFiniteInputError
from vision.fundamental_estimation import fundamental_kernel, kernel_epipoles
from vision.marks import project_marks_unchecked

CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


def _rot(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis (3,) by angle rad."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _pose(R, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, p
    return X


# -- the projection of the marks ----------------------------------------------------------

def test_projection_by_hand_at_the_identity_pose():
    p_WM = np.array([[0.1, -0.05, 2.0], [0.0, 0.0, 1.0], [0.4, 0.3, 0.5]])
    uv, Z, vis = project_marks_unchecked(CAM, np.eye(4), p_WM)
    # u = 800 X / Z + 320, v = 780 Y / Z + 240
    np.testing.assert_allclose(uv, [[360.0, 220.5], [320.0, 240.0], [960.0, 708.0]],
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(Z, [2.0, 1.0, 0.5])
    np.testing.assert_array_equal(vis, [True, True, False])  # (960, 708) is outside
    assert vis.dtype == bool and uv.shape == (3, 2) and Z.shape == (3,)


def test_projection_equals_the_numpy_expression_for_a_rotated_camera():
    rng = np.random.default_rng(5)
    for _ in range(20):
        X_WC = _pose(_rot(rng.normal(size=3), rng.uniform(0, np.pi)), rng.normal(size=3))
        p_WM = X_WC[:3, 3] + rng.normal(size=(12, 3))
        p_CM = (p_WM - X_WC[:3, 3]) @ X_WC[:3, :3]  # R_CW (p_WM - p_WC)
        Z = p_CM[:, 2]
        uv = p_CM[:, :2] * [800.0, 780.0] / np.maximum(Z, 1e-6)[:, None] + [320.0, 240.0]
        vis = (Z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (
            uv[:, 1] < 480)
        got = project_marks_unchecked(CAM, X_WC, p_WM)
        np.testing.assert_allclose(got[0], uv, rtol=1e-13, atol=1e-9)
        np.testing.assert_allclose(got[1], Z, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(got[2], vis)


def test_projection_of_hidden_marks_zero_depth_and_the_borders():
    # Camera looking down +Z of W; marks behind, at Z = 0, at Z = min_depth, on the borders.
    p_WM = np.array([
        [0.1, 0.1, -1.0],     # behind: divided by min_depth, finite, not visible
        [0.0, 0.0, 0.0],      # Z = 0: at the principal point, not visible
        [0.0, 0.0, 1e-6],     # Z = min_depth: not visible (strictly in front only)
        [-0.4, -0.3076923076923077, 1.0],  # u = 0 exactly, v = 0 to rounding: visible
        [0.4, 0.0, 1.0],      # u = 640: outside [0, 640)
        [0.0, 0.3076923076923077, 1.0],    # v = 480 to rounding
    ])
    uv, Z, vis = project_marks_unchecked(CAM, np.eye(4), p_WM)
    np.testing.assert_allclose(uv[0], [320.0 + 800.0 * 0.1 / 1e-6, 240.0 + 780.0 * 0.1 / 1e-6])
    np.testing.assert_allclose(uv[1], [320.0, 240.0])
    assert uv[3, 0] == 0.0 and uv[4, 0] == 640.0
    np.testing.assert_array_equal(vis[:5], [False, False, False, uv[3, 1] >= 0.0, False])
    assert vis[5] == (uv[5, 1] < 480.0)
    assert Z[0] == -1.0 and Z[1] == 0.0


@pytest.mark.parametrize("where", ["translation", "rotation", "marks"])
def test_projection_of_non_finite_input_raises(where):
    X_WC, p_WM = np.eye(4), np.array([[0.1, 0.0, 1.0], [0.0, 0.1, 2.0]])
    if where == "translation":
        X_WC[1, 3] = np.nan
    elif where == "rotation":
        X_WC[2, 2] = np.inf  # Z = inf with a finite uv: still refused
    else:
        p_WM[1, 0] = 1e308 * 10
    with pytest.raises(NonFiniteInputError, match="overflowed"):
        project_marks_unchecked(CAM, X_WC, p_WM)


def test_projector_names_a_non_finite_joint_angle():
    """A NaN joint angle makes the camera pose NaN, which reaches the projection kernel,
    which flags it; the projector then names its robot_state port (not the kernel's
    overflow)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from diagrams.feature_projector import CameraFeatureProjector

    p_TM = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    bad = STATE_AT_ZERO.copy()
    bad[1] = np.nan
    builder = DiagramBuilder()
    good, broken = (builder.AddSystem(CameraFeatureProjector(CAM, p_TM, chain_at(np.eye(4)),
                                                              50.0, X_WT=np.eye(4)))
                    for _ in range(2))
    for proj, name, x in ((good, "good", STATE_AT_ZERO), (broken, "broken", bad)):
        proj.set_name(name)
        src = builder.AddSystem(ConstantVectorSource(x))
        builder.Connect(src.get_output_port(), proj.robot_state_port)
    context = builder.Build().CreateDefaultContext()
    with pytest.raises(PortNonFiniteError, match=r"broken: input port 'robot_state'.*\[1\]"):
        broken.capture(broken.GetMyContextFromRoot(context))
    uv, _, vis = good.capture(good.GetMyContextFromRoot(context))  # X_WC = I
    np.testing.assert_allclose(uv, [[320.0, 240.0], [400.0, 240.0]])
    assert vis.all()


# -- the 8-point estimate -----------------------------------------------------------------

def _eight_point_reference(a: np.ndarray, b: np.ndarray):
    """Hartley's normalized 8-point written out with numpy (the textbook form): F (3, 3)
    (||F|| = 1, largest-magnitude entry > 0) and the 9 singular values of the design
    matrix, zero-padded."""
    def normalize(x):
        c = x.mean(axis=0)
        s = np.sqrt(2.0) / np.mean(np.linalg.norm(x - c, axis=1))
        T = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
        return (np.column_stack([x, np.ones(len(x))]) @ T.T), T

    h1, T1 = normalize(a)
    h2, T2 = normalize(b)
    A = np.stack([np.kron(p2, p1) for p1, p2 in zip(h1, h2, strict=True)])  # x2^T F x1
    _, s, Vt = np.linalg.svd(A)
    U, S, V = np.linalg.svd(Vt[-1].reshape(3, 3))
    F = T2.T @ (U @ np.diag([S[0], S[1], 0.0]) @ V) @ T1
    F /= np.linalg.norm(F)
    F *= np.sign(F.flat[np.argmax(np.abs(F))])
    return F, np.r_[s, np.zeros(9 - len(s))]


def _two_views(rng, n: int, noise: float = 0.0):
    P = rng.uniform(-0.3, 0.3, (n, 3)) + [0.0, 0.0, 1.5]
    X_WC2 = _pose(_rot(rng.normal(size=3), 0.2), rng.normal(0, 0.15, 3))
    a = project_marks_unchecked(CAM, np.eye(4), P)[0]
    b = project_marks_unchecked(CAM, X_WC2, P)[0]
    return a + rng.normal(0, noise, a.shape), b + rng.normal(0, noise, b.shape)


@pytest.mark.parametrize("n, noise", [(8, 0.0), (9, 0.5), (12, 0.3), (40, 0.2)])
def test_fundamental_kernel_equals_the_textbook_eight_point(n, noise):
    a, b = _two_views(np.random.default_rng(n), n, noise)
    F_ref, s_ref = _eight_point_reference(a, b)
    k = fundamental_kernel(a, b)
    np.testing.assert_allclose(k.F, F_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.singular_values, s_ref, rtol=1e-12, atol=1e-12)
    assert k.singular_values[8] == (0.0 if n == 8 else k.singular_values[8])
    s1, s8, s9 = s_ref[0], s_ref[7], s_ref[8]
    assert k.degeneracy == pytest.approx(min(1.0, max(s9, 1e-6 * s1) / s8), rel=1e-9)
    assert not k.degenerate and k.rank2 and not k.not_normalizable
    # The residual: the RMS Sampson distance of the correspondences, by its definition.
    h1, h2 = np.column_stack([a, np.ones(n)]), np.column_stack([b, np.ones(n)])
    l1, l2 = h1 @ k.F.T, h2 @ k.F
    r = np.sum(h2 * l1, axis=1)
    d = np.sqrt(np.mean(r**2 / (l1[:, 0]**2 + l1[:, 1]**2 + l2[:, 0]**2 + l2[:, 1]**2)))
    assert k.residual == pytest.approx(d, rel=1e-7, abs=1e-12)
    if noise:
        assert k.residual > 0.05 * noise


def test_fundamental_kernel_of_coincident_points_and_identical_views():
    a, b = _two_views(np.random.default_rng(2), 10)
    k = fundamental_kernel(np.full((10, 2), 7.0), b)
    assert k.not_normalizable and k.degenerate and k.degeneracy == 1.0
    np.testing.assert_array_equal(k.F, 0.0)
    np.testing.assert_array_equal(k.singular_values, 0.0)
    k = fundamental_kernel(a, a.copy())  # zero baseline: a 3-D null space (x^T S x = 0)
    assert k.degenerate and k.degeneracy > 0.5 and not k.not_normalizable


def test_kernel_epipoles_are_the_camera_centres_seen_by_the_other_view():
    """e1 = the second camera's centre projected in view 1, e2 = the first's in view 2."""
    rng = np.random.default_rng(8)
    P = rng.uniform(-0.3, 0.3, (12, 3)) + [0.0, 0.0, 1.5]
    X_WC2 = _pose(_rot([0.2, 1.0, 0.1], 0.3), [0.3, -0.1, 0.2])
    a = project_marks_unchecked(CAM, np.eye(4), P)[0]
    b = project_marks_unchecked(CAM, X_WC2, P)[0]
    e1, e2 = kernel_epipoles(fundamental_kernel(a, b))
    c1 = CAM.K @ X_WC2[:3, 3]  # centre 2 in view 1 (camera 1 at the identity)
    c2 = CAM.K @ (X_WC2[:3, :3].T @ (np.zeros(3) - X_WC2[:3, 3]))  # centre 1 in view 2
    for e, c in ((e1, c1), (e2, c2)):
        c = c / np.linalg.norm(c) * np.sign(c[2])
        np.testing.assert_allclose(e, c, atol=1e-9)
        assert np.linalg.norm(e) == pytest.approx(1.0, rel=1e-14) and e[2] > 0


# -- the frame's estimate and its status --------------------------------------------------

def test_frame_estimate_uses_the_visible_marks_only():
    a, b = _two_views(np.random.default_rng(4), 12, 0.2)
    vis = np.ones(12, bool)
    vis[[2, 7]] = False
    a_bad = a.copy()
    a_bad[[2, 7]] = [np.nan, 1e9]  # hidden marks may hold anything
    F, e1, e2, status = estimate_epipolar_unchecked(a_bad, b, vis)
    F_ref, s_ref = _eight_point_reference(a[vis], b[vis])
    np.testing.assert_allclose(F, F_ref, atol=1e-9)
    assert status[0] == 1.0 and status[3] == 10.0
    assert status[1] == pytest.approx(max(s_ref[8], 1e-6 * s_ref[0]) / s_ref[7], rel=1e-9)
    assert status[2] > 0.0
    np.testing.assert_allclose(F @ e1, 0.0, atol=1e-9)
    np.testing.assert_allclose(F.T @ e2, 0.0, atol=1e-9)


def test_frame_estimate_invalid_cases_are_zeros_never_nan():
    a, b = _two_views(np.random.default_rng(6), 9)
    vis = np.ones(9, bool)
    vis[0] = vis[1] = False  # 7 visible
    for (F, e1, e2, st), expected in (
            (estimate_epipolar_unchecked(a, b, vis), [0.0, 1.0, 0.0, 7.0]),
            (estimate_epipolar_unchecked(a, a.copy(), np.ones(9, bool)), None),
            (estimate_epipolar_unchecked(np.full((9, 2), 3.0), b, np.ones(9, bool)),
             [0.0, 1.0, 0.0, 9.0])):
        np.testing.assert_array_equal(F, 0.0)
        np.testing.assert_array_equal(e1, 0.0)
        np.testing.assert_array_equal(e2, 0.0)
        if expected is None:  # identical views: degenerate, measured
            assert st[0] == 0.0 and st[1] > 0.5 and st[2] == 0.0 and st[3] == 9.0
        else:
            np.testing.assert_array_equal(st, expected)
        assert F.shape == (3, 3) and st.shape == (4,)


# -- RIVES's Fn from the loop's F ----------------------------------------------------------

def test_unit_normalized_fundamental_equals_k_transpose_f_k():
    rng = np.random.default_rng(11)
    for _ in range(10):
        F = rng.normal(size=(3, 3)) * [[1e-6, 1e-6, 1e-3], [1e-6, 1e-6, 1e-3], [1e-3, 1e-3, 1]]
        Fn, usable = unit_normalized_fundamental_kernel(F, 800.0, 780.0, 320.0, 240.0)
        ref = CAM.K.T @ F @ CAM.K
        assert usable
        np.testing.assert_allclose(Fn, ref / np.linalg.norm(ref), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bad", ["nan", "inf", "zero"])
def test_unusable_loop_f_falls_back_to_the_pencil(bad):
    a, b = _two_views(np.random.default_rng(12), 10)
    F = fundamental_kernel(a, b).F.copy()
    if bad == "zero":
        F[:] = 0.0
    else:
        F[1, 2] = np.nan if bad == "nan" else np.inf
    Fn, usable = unit_normalized_fundamental_kernel(F, 800.0, 780.0, 320.0, 240.0)
    assert not usable
    np.testing.assert_array_equal(Fn, 0.0)
    Fn, source = normalized_fundamental(F, True, a, b, np.ones(10, bool), CAM)
    assert source == "pencil" and np.isfinite(Fn).all()
    assert np.linalg.norm(Fn) == pytest.approx(1.0, rel=1e-12)


def test_frame_estimate_of_a_rank_one_f_is_invalid():
    """Four marks on a line in the current image and four others on a line in the desired
    one: the design matrix's null vector is unique (not degenerate) but F = u v^T has rank 1,
    so no epipoles: valid 0, F = 0, the degeneracy measured."""
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 640, (8, 2)), rng.uniform(0, 480, (8, 2))
    a[:4, 1] = 100 + 0.3 * a[:4, 0]
    b[4:, 1] = 200 - 0.5 * b[4:, 0]
    k = fundamental_kernel(a, b)
    assert not k.degenerate and not k.rank2
    assert np.linalg.svd(k.F, compute_uv=False)[1] < 1e-12  # rank 1
    F, e1, e2, status = estimate_epipolar_unchecked(a, b, np.ones(8, bool))
    np.testing.assert_array_equal(F, 0.0)
    np.testing.assert_array_equal(np.r_[e1, e2], 0.0)
    np.testing.assert_array_equal(status, [0.0, k.degeneracy, 0.0, 8.0])
