"""What the camera measures (vision.marks) and the per-frame epipolar status
(vision.epipolar_estimate), against hand-projected marks and the true geometry of two
known views."""

from __future__ import annotations

import numpy as np
import pytest

from vision.camera import PinholeCamera
from vision.epipolar_estimate import estimate_epipolar, estimate_epipolar_unchecked
from vision.errors import NonFiniteInputError, VisionError
from vision.marks import (
    measure_marks,
    observe_marks,
    observe_marks_unchecked,
)
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(500.0, 400.0, 320.0, 240.0, 640, 480)
# Camera at (0, 0, -2) in W looking along +z_W (R = I), target translated by (0.1, 0, 0).
X_WC = make_pose(np.eye(3), [0.0, 0.0, -2.0])
X_WT = make_pose(np.eye(3), [0.1, 0.0, 0.0])
P_TM = np.array([[0.0, 0.0, 0.0], [0.2, -0.1, 0.5], [-0.1, 0.3, -1.0], [5.0, 0.0, 0.0],
                 [0.0, 0.0, -2.5], [0.0, 0.0, -1.999999]])


def hand_projection():
    p_C = P_TM + [0.1, 0.0, 2.0]  # R = I: p_C = p_T + p_WT - p_WC
    Z = p_C[:, 2]
    d = np.maximum(Z, 1e-6)
    uv = np.stack([500.0 * p_C[:, 0] / d + 320.0, 400.0 * p_C[:, 1] / d + 240.0], -1)
    vis = (Z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    return uv, Z, vis


def test_observe_marks_is_the_hand_projection() -> None:
    uv_ref, Z_ref, vis_ref = hand_projection()
    assert vis_ref.tolist() == [True, True, True, False, False, False]
    for f in (observe_marks, observe_marks_unchecked):
        uv, Z, vis = f(CAM, X_WC, X_WT, P_TM)
        np.testing.assert_allclose(uv, uv_ref, rtol=1e-12)
        np.testing.assert_allclose(Z, Z_ref, rtol=1e-12)
        assert vis.tolist() == vis_ref.tolist()


def test_observe_marks_with_rotated_frames() -> None:
    R_WC = rotation_from_rpy([0.1, -0.2, 0.3])
    R_WT = rotation_from_rpy([-0.3, 0.1, 0.2])
    X1 = make_pose(R_WC, [0.2, -0.1, -1.5])
    X2 = make_pose(R_WT, [0.0, 0.1, 0.3])
    p_W = P_TM[:3] @ R_WT.T + [0.0, 0.1, 0.3]
    p_C = (p_W - [0.2, -0.1, -1.5]) @ R_WC  # R_WC^T (p_W - p_WC)
    ref = np.stack([500 * p_C[:, 0] / p_C[:, 2] + 320, 400 * p_C[:, 1] / p_C[:, 2] + 240], -1)
    for f in (observe_marks, observe_marks_unchecked):
        uv, Z, _ = f(CAM, X1, X2, P_TM[:3])
        np.testing.assert_allclose(uv, ref, rtol=1e-12)
        np.testing.assert_allclose(Z, p_C[:, 2], rtol=1e-12)


def test_unchecked_visibility_edges_and_min_depth() -> None:
    # Marks exactly on the image edges: u = 0 and v = 0 are in, u = 640, v = 480 are out.
    p_C = np.array([[-0.64, 0.0, 1.0], [0.0, -0.6, 1.0], [0.64, 0.0, 1.0], [0.0, 0.6, 1.0],
                    [0.0, 0.0, 0.3]])
    X = make_pose(np.eye(3), np.zeros(3))
    uv, Z, vis = observe_marks_unchecked(CAM, X, X, p_C)
    np.testing.assert_allclose(uv[:4], [[0, 240], [320, 0], [640, 240], [320, 480]], atol=1e-9)
    assert vis.tolist() == [True, True, False, False, True]
    uv, Z, vis = observe_marks_unchecked(CAM, X, X, p_C, min_depth=0.3)
    assert vis.tolist() == [True, True, False, False, False]  # Z > min_depth, strictly
    with np.errstate(over="ignore"), pytest.raises(NonFiniteInputError):
        observe_marks_unchecked(CAM, X, X, np.array([[1e307, 0.0, 1.0]]))


def test_measure_marks_noise_is_seeded_by_seed_and_frame() -> None:
    args = (CAM, X_WC, X_WT, P_TM[:3])
    for f in (measure_marks,):
        uv0, Z0, vis0 = f(*args, 0.0, 1, 2)
        np.testing.assert_allclose(uv0, hand_projection()[0][:3], rtol=1e-12)
        a = f(*args, 0.5, 1, 2)[0]
        np.testing.assert_array_equal(a, f(*args, 0.5, 1, 2)[0])
        # The noise is the draw of default_rng([seed, frame]).
        ref = uv0 + np.random.default_rng([1, 2]).normal(0.0, 0.5, size=uv0.shape)
        np.testing.assert_allclose(a, ref, rtol=1e-12)
        assert not np.array_equal(a, f(*args, 0.5, 1, 3)[0])
        assert not np.array_equal(a, f(*args, 0.5, 2, 2)[0])
    # Visibility is re-evaluated on the noisy pixels: a mark 0.1 px inside the edge with
    # 50 px noise leaves the image in about half of the frames.
    X = make_pose(np.eye(3), np.zeros(3))
    edge = np.array([[-0.64 + 0.0002, 0.0, 1.0]] * 200)
    for f in (measure_marks,):
        _, _, vis = f(CAM, X, X, edge, 50.0, 0, 0)
        assert 40 < np.count_nonzero(vis) < 160


def two_views(n: int = 12, noise: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    P = rng.uniform([-0.4, -0.3, 1.5], [0.4, 0.3, 2.5], (n, 3))
    R = rotation_from_rpy([0.05, -0.2, 0.1])
    t = np.array([0.4, -0.1, 0.05])
    P2 = P @ R.T + t
    K = CAM.K
    uv1 = (P @ K.T)[:, :2] / P[:, 2:]
    uv2 = (P2 @ K.T)[:, :2] / P2[:, 2:]
    return (uv1 + rng.normal(0, noise, uv1.shape), uv2 + rng.normal(0, noise, uv2.shape), R, t)


def test_epipolar_status_of_two_known_views() -> None:
    uv1, uv2, R, t = two_views(12, noise=0.2)
    vis = np.ones(12, bool)
    F, e1, e2, status = estimate_epipolar(uv1, uv2, vis)
    assert status[0] == 1.0 and status[3] == 12
    assert 0.0 < status[1] < 0.5 and status[2] > 0.0
    assert np.linalg.norm(F) == pytest.approx(1.0)
    # Epipoles: images of the other camera's centre (C2 = -R^T t in view 1, t in view 2), as
    # unit homogeneous vectors (this near-sideways motion puts them far outside the image).
    for e, C in ((e1, -R.T @ t), (e2, t)):
        ref = CAM.K @ C
        ref /= np.linalg.norm(ref)
        assert np.linalg.norm(e) == pytest.approx(1.0)
        assert min(np.linalg.norm(e - ref), np.linalg.norm(e + ref)) < 0.1  # 0.2 px noise
    # Without noise they are exact (and oriented with a positive last entry).
    F0, e1, e2, _ = estimate_epipolar(*two_views(12)[:2], vis)
    for e, C in ((e1, -R.T @ t), (e2, t)):
        ref = CAM.K @ C
        np.testing.assert_allclose(e, ref / np.linalg.norm(ref) * np.sign(ref[2]), atol=1e-9)
    # The residual is the RMS Sampson distance of F on the used correspondences.
    h1, h2 = np.column_stack([uv1, np.ones(12)]), np.column_stack([uv2, np.ones(12)])
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    r = np.sum(h2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    assert status[2] == pytest.approx(np.sqrt(np.mean(r**2 / den)), rel=1e-9)


def test_epipolar_status_uses_only_visible_marks() -> None:
    uv1, uv2, _, _ = two_views(12)
    vis = np.ones(12, bool)
    vis[[2, 7]] = False
    junk1, junk2 = uv1.copy(), uv2.copy()
    junk1[2] = [np.nan, 1e9]
    junk2[7] = [-5e8, np.inf]
    got = estimate_epipolar(junk1, junk2, vis)
    ref = estimate_epipolar(uv1[vis], uv2[vis], np.ones(10, bool))
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    assert got[3][3] == 10


def test_epipolar_status_accepts_visibility_as_0_1_numbers() -> None:
    # Drake ports carry the visible flags as 0.0 / 1.0.
    uv1, uv2, _, _ = two_views(12)
    vis = np.ones(12, bool)
    vis[3] = False
    ref = estimate_epipolar(uv1, uv2, vis)
    for flags in (vis.astype(float), vis.astype(int)):
        for a, b in zip(estimate_epipolar(uv1, uv2, flags), ref, strict=True):
            np.testing.assert_array_equal(a, b)


def test_epipolar_status_too_few_or_degenerate() -> None:
    uv1, uv2, _, _ = two_views(12)
    vis = np.zeros(12, bool)
    vis[:7] = True
    F, e1, e2, status = estimate_epipolar(uv1, uv2, vis)
    assert not F.any() and not e1.any() and not e2.any()
    np.testing.assert_array_equal(status, [0.0, 1.0, 0.0, 7.0])
    vis[7] = True  # eight: enough
    assert estimate_epipolar(uv1, uv2, vis)[3][0] == 1.0
    # Identical views: degenerate -> F = 0, valid 0, the degeneracy reported.
    F, e1, e2, status = estimate_epipolar(uv1, uv1, np.ones(12, bool))
    assert not F.any() and not e1.any() and not e2.any()
    assert status[0] == 0.0 and status[1] > 0.5 and status[2] == 0.0 and status[3] == 12
    # Coincident points in one image: not normalizable, degenerate.
    F, _, _, status = estimate_epipolar_unchecked(np.full((9, 2), 3.0), uv2[:9], np.ones(9, bool))
    assert not F.any() and status[0] == 0.0 and status[1] == 1.0


def test_epipolar_status_checks_shapes_and_finite_visible_marks() -> None:
    uv1, uv2, _, _ = two_views(12)
    vis = np.ones(12, bool)
    for a, b, m in ((uv1, uv2[:11], vis), (uv1, uv2, vis[:11]), (uv1[:, :1], uv2[:, :1], vis),
                    (uv1[None], uv2[None], vis)):
        with pytest.raises(VisionError):
            estimate_epipolar(a, b, m)
    bad = uv2.copy()
    bad[4, 1] = np.nan
    with pytest.raises(NonFiniteInputError, match="uv_desired"):
        estimate_epipolar(uv1, bad, vis)
    with pytest.raises(NonFiniteInputError, match="uv "):
        estimate_epipolar(bad, uv1, vis)
