"""Tests of vision/normalization.py against hand-computed normalizations.

Every expected value is written out from Hartley's definition (centroid, mean distance to it,
scale sqrt(d) / that distance), computed here with plain loops or given by hand, never with
the functions under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision.normalization import hartley_normalize, hartley_normalize_pair, similarity_matrix


def _reference(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Centroid and mean distance to it of one point set (N, d), with Python loops."""
    n, d = x.shape
    c = np.array([sum(float(x[i, j]) for i in range(n)) / n for j in range(d)])
    dist = sum(math.sqrt(sum((float(x[i, j]) - c[j]) ** 2 for j in range(d)))
               for i in range(n)) / n
    return c, dist


def test_square_normalizes_to_known_scale() -> None:
    # Square of side 2 about (3, 4): every corner is sqrt(2) from the centre, so s = 1.
    x = np.array([[2.0, 3.0], [4.0, 3.0], [4.0, 5.0], [2.0, 5.0]])
    xn, c, s, ok = hartley_normalize(x)
    np.testing.assert_allclose(c, [3.0, 4.0])
    assert s == pytest.approx(1.0) and bool(ok)
    np.testing.assert_allclose(xn, [[-1, -1], [1, -1], [1, 1], [-1, 1]], atol=1e-15)


def test_batched_3d_points_use_each_batch_own_centroid_and_scale() -> None:
    # Two 3-D sets with different spreads and offsets: each batch's scale is its own.
    rng = np.random.default_rng(3)
    x = np.stack([rng.normal(size=(7, 3)) * 0.5 + 10.0, rng.normal(size=(7, 3)) * 4.0 - 2.0])
    xn, c, s, ok = hartley_normalize(x)
    assert xn.shape == (2, 7, 3) and c.shape == (2, 3) and s.shape == (2,)
    for b in range(2):
        cb, db = _reference(x[b])
        np.testing.assert_allclose(c[b], cb, rtol=1e-13)
        assert s[b] == pytest.approx(math.sqrt(3.0) / db, rel=1e-13)
        np.testing.assert_allclose(xn[b], (x[b] - cb) * math.sqrt(3.0) / db, atol=1e-12)
        _, dn = _reference(xn[b])
        assert dn == pytest.approx(math.sqrt(3.0), rel=1e-12)
    assert ok.tolist() == [True, True]


def test_batched_2d_points_use_each_batch_own_scale() -> None:
    rng = np.random.default_rng(4)
    x = np.stack([rng.normal(size=(5, 2)), rng.normal(size=(5, 2)) * 30.0 + 7.0])
    xn, c, s, ok = hartley_normalize(x)
    for b in range(2):
        cb, db = _reference(x[b])
        np.testing.assert_allclose(c[b], cb, rtol=1e-13)
        assert s[b] == pytest.approx(math.sqrt(2.0) / db, rel=1e-13)
    assert ok.all()


@pytest.mark.parametrize("d", [2, 3])
def test_coincident_points_are_not_ok_even_with_zero_tolerance(d: int) -> None:
    # Mean distance 0 <= 0 x (1 + |c|): not ok, s = 1, xn = x - c = 0 (no division by 0).
    x = np.full((4, d), 2.5)
    xn, c, s, ok = hartley_normalize(x, rel_tol=0.0)
    assert not bool(ok) and float(s) == 1.0
    np.testing.assert_array_equal(xn, np.zeros((4, d)))
    np.testing.assert_array_equal(c, np.full(d, 2.5))


@pytest.mark.parametrize("d", [2, 3])
def test_degeneracy_threshold_is_rel_tol_times_one_plus_largest_centroid_coordinate(
        d: int) -> None:
    # Two points +-e about the origin on the first axis: mean distance e, centroid 0, so the
    # threshold is rel_tol x 1 = 0.1; e = 0.15 passes and e = 0.05 does not.
    def pts(e: float, centre: float = 0.0) -> np.ndarray:
        x = np.full((2, d), centre)
        x[:, 0] += [-e, e]
        return x

    assert bool(hartley_normalize(pts(0.15), rel_tol=0.1)[3])
    assert not bool(hartley_normalize(pts(0.05), rel_tol=0.1)[3])
    # Centroid (3, 3[, 3]): threshold 0.1 x (1 + 3) = 0.4; e = 0.45 passes, 0.35 does not.
    assert bool(hartley_normalize(pts(0.45, 3.0), rel_tol=0.1)[3])
    assert not bool(hartley_normalize(pts(0.35, 3.0), rel_tol=0.1)[3])


def test_degeneracy_threshold_uses_each_batch_own_centroid() -> None:
    # Batch 0 about the origin (threshold 0.1) with e = 0.15: ok. Batch 1 about 100 (threshold
    # 10.1) with e = 20: ok. A threshold taken from the largest centroid over all batches
    # (10.1) would wrongly fail batch 0.
    x = np.zeros((2, 2, 3))
    x[0, :, 0] = [-0.15, 0.15]
    x[1] = 100.0
    x[1, :, 0] += [-20.0, 20.0]
    _, _, s, ok = hartley_normalize(x, rel_tol=0.1)
    assert ok.tolist() == [True, True]
    np.testing.assert_allclose(s, [math.sqrt(3) / 0.15, math.sqrt(3) / 20.0], rtol=1e-12)


def test_mixed_batch_degenerate_entry_has_unit_scale() -> None:
    x = np.stack([np.full((3, 2), 1.0), np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])])
    xn, c, s, ok = hartley_normalize(x)
    assert ok.tolist() == [False, True]
    assert s[0] == 1.0
    _, d1 = _reference(x[1])
    assert s[1] == pytest.approx(math.sqrt(2.0) / d1, rel=1e-13)
    np.testing.assert_array_equal(xn[0], np.zeros((3, 2)))


def test_similarity_matrix_maps_points_to_normalized_points() -> None:
    # T = [[s I, -s c], [0, 1]] written out by hand for c = (1, -2), s = 3.
    T = similarity_matrix(np.array([1.0, -2.0]), 3.0)
    np.testing.assert_array_equal(T, [[3, 0, -3], [0, 3, 6], [0, 0, 1]])
    T = similarity_matrix(np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]]), np.array([2.0, 0.5]))
    assert T.shape == (2, 4, 4)
    np.testing.assert_array_equal(T[0], [[2, 0, 0, -2], [0, 2, 0, -4], [0, 0, 2, -6],
                                         [0, 0, 0, 1]])
    np.testing.assert_array_equal(T[1], [[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, -0.5],
                                         [0, 0, 0, 1]])


def test_similarity_matrix_with_integer_inputs_is_float() -> None:
    T = similarity_matrix(np.array([1, 2]), 2)
    assert T.dtype == float
    np.testing.assert_array_equal(T, [[2, 0, -2], [0, 2, -4], [0, 0, 1]])


def test_pair_matches_per_image_reference() -> None:
    rng = np.random.default_rng(5)
    a = rng.normal(size=(9, 2)) * 50.0 + 300.0
    b = rng.normal(size=(9, 2)) * 5.0 - 20.0
    H, c, sa, sb, ok = hartley_normalize_pair(a.copy(), b.copy())
    ca, da = _reference(a)
    cb, db = _reference(b)
    np.testing.assert_allclose(c, [*ca, *cb], rtol=1e-13)
    assert sa == pytest.approx(math.sqrt(2) / da, rel=1e-13)
    assert sb == pytest.approx(math.sqrt(2) / db, rel=1e-13)
    assert ok is True
    np.testing.assert_allclose(H[:, :2], (a - ca) * sa, atol=1e-12)
    np.testing.assert_allclose(H[:, 3:5], (b - cb) * sb, atol=1e-12)
    np.testing.assert_array_equal(H[:, 2], 1.0)
    np.testing.assert_array_equal(H[:, 5], 1.0)


@pytest.mark.parametrize("degenerate", ["a", "b"])
def test_pair_coincident_image_is_not_ok_with_unit_scales(degenerate: str) -> None:
    # Either image's points coinciding (even with rel_tol = 0) makes the pair not ok, and then
    # both scales are 1 (as hartley_normalize's s for a degenerate set).
    good = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    same = np.full((4, 2), 7.0)
    a, b = (same, good) if degenerate == "a" else (good, same)
    H, c, sa, sb, ok = hartley_normalize_pair(a.copy(), b.copy(), rel_tol=0.0)
    assert ok is False and sa == 1.0 and sb == 1.0
    np.testing.assert_allclose(H[:, :2], a - a.mean(axis=0), atol=0)
    np.testing.assert_allclose(H[:, 3:5], b - b.mean(axis=0), atol=0)


@pytest.mark.parametrize("which", ["a", "b"])
def test_pair_degeneracy_threshold_per_image(which: str) -> None:
    # One image's points: +-e about centre m on u. Threshold rel_tol (1 + |m|) with rel_tol 0.1.
    good = np.array([[0.0, 0.0], [4.0, 0.0]])

    def pts(e: float, m: float) -> np.ndarray:
        return np.array([[m - e, m], [m + e, m]])

    def ok(e: float, m: float) -> bool:
        x = pts(e, m)
        a, b = (x, good) if which == "a" else (good, x)
        return hartley_normalize_pair(a.copy(), b.copy(), rel_tol=0.1)[4]

    assert ok(0.15, 0.0) and not ok(0.05, 0.0)   # threshold 0.1
    assert ok(1.05, 9.0) and not ok(0.95, 9.0)   # threshold 0.1 x 10 = 1.0


def test_pair_matches_hand_values() -> None:
    # A square of side 2 (s = 1) and one of side 4 about (10, 0) (corners at 2 sqrt(2),
    # s = 1/2).
    a = np.array([[2.0, 3.0], [4.0, 3.0], [4.0, 5.0], [2.0, 5.0]])
    b = np.array([[8.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0]])
    H, c, sa, sb, ok = hartley_normalize_pair(a, b)
    assert ok and c == pytest.approx((3.0, 4.0, 10.0, 0.0))
    assert sa == pytest.approx(1.0) and sb == pytest.approx(0.5)
    corners = [[-1, -1], [1, -1], [1, 1], [-1, 1]]
    np.testing.assert_allclose(H, [[*p, 1, *p, 1] for p in corners], atol=1e-14)
