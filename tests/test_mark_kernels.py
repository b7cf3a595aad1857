"""The mark detector's compiled kernels (vision.mark_kernels) against independent references:
scipy.ndimage.label for the 8-connected labelling (random and adversarial masks), numpy's
eigh for the 3x3 Jacobi solver, the level sets' moments taken directly with numpy, and the
classification of a window against the whole frame's (itself checked against colorsys in
tests/test_vision_mark_geometry.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from vision import mark_kernels as mk
from vision.mark_detection import DetectorParams, _prm, hue_rgb

EIGHT = np.ones((3, 3), dtype=bool)
FOUR = ndimage.generate_binary_structure(2, 1)


def _pixels_of(mask: np.ndarray, r0: int = 0, c0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The set pixels of mask in raster order, offset by (r0, c0): rows, cols (P,) int64."""
    rows, cols = np.nonzero(mask)
    return (rows + r0).astype(np.int64), (cols + c0).astype(np.int64)


def _scipy_labels(mask: np.ndarray, structure=EIGHT) -> tuple[np.ndarray, np.ndarray]:
    """scipy's labels of mask's set pixels in raster order, and the pieces' sizes."""
    lab, n = ndimage.label(mask, structure=structure)
    per_pixel = lab[mask]
    return per_pixel, np.bincount(per_pixel, minlength=n + 1)[1:]


def _adversarial_masks() -> dict[str, np.ndarray]:
    m = {}
    a = np.zeros((6, 6), bool)
    a[0, 0] = a[1, 1] = a[2, 2] = a[3, 3] = True  # a diagonal chain: one piece (8), four (4)
    m["diagonal chain"] = a
    b = np.zeros((7, 9), bool)
    b[1:5, 1] = b[1:5, 5] = True  # a U: two arms met first, joined at the bottom
    b[4, 1:6] = True
    b[0, 8] = True
    m["U joined below"] = b
    c = np.indices((8, 8)).sum(axis=0) % 2 == 0  # checkerboard: one piece (8), 32 (4)
    m["checkerboard"] = c
    d = np.zeros((5, 12), bool)
    d[:, :3] = True  # two touching squares at a corner, and one apart
    d[0, 3:6] = False
    d[:2, 3] = False
    d[2:, 3:5] = True
    d[0, 9:12] = d[4, 9:12] = True
    m["touching blobs"] = d
    e = np.zeros((5, 5), bool)
    e[0, :] = e[-1, :] = e[:, 0] = e[:, -1] = True  # a ring on the box's border, a dot inside
    e[2, 2] = True
    m["ring at the border and a dot"] = e
    f = np.zeros((1, 1), bool)
    f[0, 0] = True
    m["one pixel"] = f
    g = np.zeros((9, 9), bool)
    g[::2, :] = True  # stripes joined at alternating ends: a snake, one piece
    g[1::4, -1] = True
    g[3::4, 0] = True
    m["snake"] = g
    return m


@pytest.mark.parametrize("name", list(_adversarial_masks()))
def test_labels_are_scipys_on_adversarial_masks(name: str) -> None:
    mask = _adversarial_masks()[name]
    rows, cols = _pixels_of(mask, 37, 101)  # anywhere in the image: only offsets matter
    labels, sizes = mk.label_pieces(rows, cols)
    want_labels, want_sizes = _scipy_labels(mask)
    np.testing.assert_array_equal(labels, want_labels)
    np.testing.assert_array_equal(sizes, want_sizes)


def test_labels_are_eight_connected_not_four() -> None:
    mask = _adversarial_masks()["diagonal chain"]
    labels, sizes = mk.label_pieces(*_pixels_of(mask))
    assert len(sizes) == 1 and ndimage.label(mask, structure=FOUR)[1] == 4
    mask = _adversarial_masks()["checkerboard"]
    assert len(mk.label_pieces(*_pixels_of(mask))[1]) == 1
    assert ndimage.label(mask, structure=FOUR)[1] == 32


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("density", [0.15, 0.4, 0.6])
def test_labels_are_scipys_on_random_masks(seed: int, density: float) -> None:
    rng = np.random.default_rng(seed)
    mask = rng.random((rng.integers(1, 30), rng.integers(1, 30))) < density
    mask[0, rng.integers(mask.shape[1])] = True  # pixels on the box's edges
    mask[-1, rng.integers(mask.shape[1])] = True
    labels, sizes = mk.label_pieces(*_pixels_of(mask))
    want_labels, want_sizes = _scipy_labels(mask)
    np.testing.assert_array_equal(labels, want_labels)
    np.testing.assert_array_equal(sizes, want_sizes)


def _main_piece_by_scipy(mask: np.ndarray, min_area: int):
    labels, sizes = _scipy_labels(mask)
    main = int(np.argmax(sizes)) + 1
    area = int(sizes[main - 1])
    if area < min_area:
        return int(mk.TOO_SMALL), area, None
    if len(sizes) > 1 and np.sort(sizes)[-2] >= max(min_area // 4, 0.05 * area):
        return int(mk.OCCLUDED), area, None
    return int(mk.VISIBLE), area, labels == main


@pytest.mark.parametrize("seed", range(8))
def test_main_piece_is_the_largest_scipy_piece(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = np.zeros((40, 40), bool)
    for _ in range(rng.integers(1, 4)):  # a few discs of random sizes, maybe touching
        r, c, rad = rng.integers(5, 35), rng.integers(5, 35), rng.uniform(1.0, 6.0)
        mask |= np.hypot(*np.indices(mask.shape) - np.array([r, c])[:, None, None]) <= rad
    for min_area in (5, 20, 60):
        reason, area, in_main = mk.main_piece(*_pixels_of(mask), min_area)
        want_reason, want_area, want_main = _main_piece_by_scipy(mask, min_area)
        assert (reason, area) == (want_reason, want_area)
        if want_main is None:
            assert not in_main.any()
        else:
            np.testing.assert_array_equal(in_main, want_main)


def test_main_piece_split_threshold_by_hand() -> None:
    mask = np.zeros((3, 40), bool)
    mask[:, :10] = True  # 30 px
    mask[:, 12:14] = True  # 6 px: >= max(20 // 4, 1.5) = 5: cut
    assert mk.main_piece(*_pixels_of(mask), 20)[:2] == (mk.OCCLUDED, 30)
    mask[:, 13] = False  # 3 px: below 5, a speck
    reason, area, in_main = mk.main_piece(*_pixels_of(mask), 20)
    assert (reason, area, int(in_main.sum())) == (mk.VISIBLE, 30, 30)


@pytest.mark.parametrize("seed", range(10))
def test_eigh3_matches_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-3, 5)
    A = A + A.T
    if seed % 3 == 0:  # a cone's scale: a large pair and a small odd eigenvalue
        V = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        A = V @ np.diag([-1.3, 1.6e4, 2.1e4]) @ V.T
    w, V = mk.eigh3(A)
    w_np, V_np = np.linalg.eigh(A)
    scale = np.abs(w_np).max()
    np.testing.assert_allclose(w, w_np, rtol=0, atol=1e-12 * scale)
    assert np.all(np.diff(w) >= 0)
    np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(A @ V, V * w, atol=1e-11 * scale)
    for k in range(3):  # the same eigenvectors up to sign
        assert abs(abs(V[:, k] @ V_np[:, k]) - 1.0) < 1e-10


def test_eigh3_of_a_diagonal_matrix_is_exact() -> None:
    w, V = mk.eigh3(np.diag([3.0, -2.0, 5.0]))
    np.testing.assert_array_equal(w, [-2.0, 3.0, 5.0])
    np.testing.assert_array_equal(np.abs(V), np.eye(3)[:, [1, 0, 2]])


def _moments_by_numpy(rows, cols, vals, levels, min_area):
    """Each level set's [n, cu, cv, cuu, cuv, cvv] straight from its pixels."""
    out, valid, ok = [], [], True
    for i, f in enumerate(levels):
        sel = vals >= f * vals.max()
        n = int(sel.sum())
        ok = ok and (n > 0 if i == 0 else n >= min_area)
        valid.append(ok)
        u, v = cols[sel] + 0.5, rows[sel] + 0.5
        if ok:
            cov = np.cov(np.stack([u, v]), bias=True) + np.eye(2) / 12.0
            out.append([n, u.mean(), v.mean(), cov[0, 0], cov[0, 1], cov[1, 1]])
        else:
            out.append([np.nan] * 6)
    return np.array(out), np.array(valid)


@pytest.mark.parametrize("seed", range(6))
def test_level_moments_are_the_level_sets_own(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows, cols = _pixels_of(rng.random((15, 18)) < 0.7, 200, 300)
    vals = rng.integers(10, 60, len(rows)).astype(float)  # ties on purpose
    levels = np.array([0.0, 0.3, 0.45, 0.6, 0.7, 0.95] if seed % 2 else [0.0, 0.7, 0.3])
    m, valid = mk.level_moments(rows, cols, vals, levels, 20)
    want, want_valid = _moments_by_numpy(rows, cols, vals, levels, 20)
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_allclose(m[valid], want[want_valid], rtol=1e-12, atol=1e-9)


def test_level_moments_stop_at_the_first_too_small_level() -> None:
    rows, cols = _pixels_of(np.ones((5, 5), bool))
    vals = np.full(25, 10.0)
    vals[:3] = 40.0  # 3 px at 0.9 of the peak, 25 above 0
    m, valid = mk.level_moments(rows, cols, vals, np.array([0.9, 0.95, 0.0]), 5)
    np.testing.assert_array_equal(valid, [True, False, False])  # the first always counts
    assert m[0, 0] == 3.0


@pytest.mark.parametrize("only", [-1, 2])
def test_a_window_classifies_as_the_whole_frame_does(only: int) -> None:
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (48, 64, 3)).astype(np.uint8)
    rgb[10:20, 30:40] = (255 * hue_rgb(90.0)).astype(np.uint8)  # a block of mark 2
    prm = _prm(DetectorParams())
    full = mk.classify_window(rgb, 0, 0, 48, 64, -1, prm, 8)
    got = mk.classify_window(rgb, 5, 25, 30, 50, only, prm, 8)
    r, c, k, v = full
    sel = (r >= 5) & (r < 30) & (c >= 25) & (c < 50) & ((k == only) | (only < 0))
    assert sel.sum() > 100
    for a, b in zip(got, full, strict=True):
        np.testing.assert_array_equal(a, b[sel])


@pytest.mark.parametrize("seed", range(4))
def test_brightest_first_is_numpys_stable_descending_order(seed: int) -> None:
    rng = np.random.default_rng(seed)
    vals = rng.integers(0, 6, rng.integers(1, 200)).astype(float)  # many ties
    np.testing.assert_array_equal(mk.brightest_first(vals), np.argsort(-vals, kind="stable"))


def test_a_pixel_exactly_at_a_level_belongs_to_it() -> None:
    rows, cols = _pixels_of(np.ones((4, 6), bool))
    vals = np.full(24, 10.0)
    vals[0], vals[5:11] = 40.0, 20.0  # the peak, and 6 pixels at exactly half of it
    m, valid = mk.level_moments(rows, cols, vals, np.array([0.0, 0.5]), 5)
    np.testing.assert_array_equal(valid, [True, True])
    np.testing.assert_array_equal(m[:, 0], [24.0, 7.0])


def test_the_saturation_pre_screen_is_a_quarter() -> None:
    # saturation (max - min) / max: 0.4 and 0.26 kept at min_saturation 0.25, 0.24 dropped.
    rgb = np.array([[[200, 120, 120], [200, 148, 148], [200, 152, 152]]], np.uint8)
    prm = _prm(DetectorParams(min_saturation=0.25))
    rows, cols, k, v = mk.classify_window(rgb, 0, 0, 1, 3, -1, prm, 8)
    assert cols.tolist() == [0, 1] and k.tolist() == [0, 0] and v.tolist() == [200.0, 200.0]
