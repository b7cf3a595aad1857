"""vision/: the real gaps among the survivors of the fresh seed-5 mutation sample
(docs/mutation.md, "vision/, laws and diagrams/: fresh seed 5"), each against a hand value
or a known pose: the singular-camera cut of decompose_projection_matrix, the homogeneous
refusal threshold of sampson_distance, the batch estimate's degeneracy flag at its clamp,
and the known-normal homography decomposition's inputs and a normal along (1, 1, 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.calibration import decompose_projection_matrix
from vision.epipolar_distances import sampson_distance
from vision.errors import DegenerateGeometryError, VisionError
from vision.fundamental_estimation import estimate_fundamental, estimate_fundamental_batch
from vision.homography import decompose_homography_known_normal, virtual_plane_homography


def test_a_camera_block_of_condition_1e13_is_singular_and_1e11_is_not():
    """M = [diag(1, 1e-3, s3) | (0, 0, 1)]: max |M| = 1, singular values (1, 1e-3, s3).
    The cut is s3 <= 1e-12 s1 (the largest): s3 = 1e-13 is refused although it is far
    above 1e-12 s2 = 1e-15; s3 = 1e-11 is a finite camera: K = A / s3, R = I, p = (0, 0, 1/s3)."""
    def M(s3):
        out = np.zeros((3, 4))
        out[:, :3] = np.diag([1.0, 1e-3, s3])
        out[2, 3] = 1.0
        return out

    with pytest.raises(DegenerateGeometryError, match="singular"):
        decompose_projection_matrix(M(1e-13))
    K, R, p = decompose_projection_matrix(M(1e-11))
    np.testing.assert_allclose(K, np.diag([1e11, 1e8, 1.0]), rtol=1e-9, atol=1e-3)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(p, [0.0, 0.0, 1e11], rtol=1e-9)


def test_sampson_refusal_threshold_is_relative_to_the_squared_pixel_scale():
    """F = [e]x with e = (300, 200, 1): F e = F^T e = 0 exactly, both epipoles at (300, 200)
    px, and every pair has x2^T F x1 = 0 (F is skew). Both points at (300 + delta, 200):
    F x1 = (0, delta, -200 delta) and F^T x2 = -F x2, so the denominator is 2 delta^2. The
    refusal is den <= 1e-28 max|F|^2 (1 + max|x|^2) = 1e-28 300^2 (1 + 300^2) = 8.1e-19 px^2:
    delta = 1e-10 px (den 2e-20) is at the epipoles, delta = 1e-8 px (den 2e-16) is not and
    its distance is 0 (to the rounding of F x1's third entry, ~1e-11 / 1.4e-8 px)."""
    F = np.array([[0.0, -1.0, 200.0], [1.0, 0.0, -300.0], [-200.0, 300.0, 0.0]])
    at = np.array([[300.0 + 1e-10, 200.0], [120.0, 40.0]])
    with pytest.raises(DegenerateGeometryError, match="point 0"):
        sampson_distance(F, at, at)
    off = np.array([[300.0 + 1e-8, 200.0], [120.0, 40.0]])
    np.testing.assert_allclose(sampson_distance(F, off, off), [0.0, 0.0], atol=1e-3)


def test_batch_flag_at_the_clamped_degeneracy_follows_the_strict_rule():
    """Identical views: the design matrix has rank 6, degeneracy = min(1, ...) = 1 exactly.
    'degenerate when degeneracy > degeneracy_tol': with tol = 1 nothing exceeds the clamp
    (not flagged, as the single estimate says), with tol = 0.999 it is flagged."""
    rng = np.random.default_rng(51)
    uv = rng.uniform(50.0, 600.0, size=(12, 2))
    _, deg, flag = estimate_fundamental_batch(uv[None], uv[None], degeneracy_tol=1.0)
    assert deg[0] == 1.0
    assert flag.tolist() == [False]
    single = estimate_fundamental(uv, uv, degeneracy_tol=1.0, raise_on_degenerate=False)
    assert single.degeneracy == 1.0 and not single.degenerate
    _, _, flag = estimate_fundamental_batch(uv[None], uv[None], degeneracy_tol=0.999)
    assert flag.tolist() == [True]


def _homography(R, p, n, d):
    return R + np.outer(p, n) / d


@pytest.mark.parametrize("n", [np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0),
                               np.array([-1.0, 1.0, 0.0]) / math.sqrt(2.0),
                               np.array([0.3, -0.4, 0.866])])
def test_known_normal_decomposition_recovers_the_pose_for_normals_in_the_xy_plane(n):
    """H = R + p n^T / d of a known pose; a normal (1, 1, 0)/sqrt 2 (|n_x| < 0.9) must not
    meet a helper direction parallel to it."""
    n = n / np.linalg.norm(n)
    R = Rotation.from_rotvec([0.2, -0.35, 0.5]).as_matrix()
    p = np.array([0.05, -0.12, 0.3])
    R_est, p_est = decompose_homography_known_normal(_homography(R, p, n, 0.7), n, 0.7)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(p_est, p, atol=1e-12)


def test_known_normal_decomposition_refuses_a_normal_of_two_dimensions():
    n = np.array([[0.0, 0.0, 1.0]])  # (1, 3): a unit row, not a (3,) normal
    with pytest.raises(VisionError, match=r"^n: expected at most 1 dimensions"):
        decompose_homography_known_normal(np.eye(3), n, 1.0)


def test_virtual_plane_homography_refuses_a_zero_depth_ratio():
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
    assert virtual_plane_homography(xy, xy, np.ones(3)) == pytest.approx(np.eye(3))
    for rho in ([1.0, 0.0, 1.0], [1.0, 1.0, -0.5]):
        with pytest.raises(VisionError, match="depth_ratio: must be > 0"):
            virtual_plane_homography(xy, xy, np.array(rho))
