"""Tests for the survivors of the compiled kernels' held-out mutation sample, seed 10 (the
vision kernels; docs/mutation.md, "The compiled kernels"): the detector's search windows
for marks below the image's diagonal (a window whose top lies right of its left edge), and
the Hartley pair's degeneracy threshold on a centroid off the diagonal."""

from __future__ import annotations

import numpy as np
import pytest
from test_mark_roi import CAM, P_TM, PARAMS, SIZE

from simulation.render_camera import MARK_RADIUS_M, StaticRenderer
from vision.mark_detection import detect_marks, predict_regions
from vision.normalization import hartley_normalize_pair
from vision.transforms import make_pose, rotation_from_rpy


def test_windows_below_the_diagonal_give_the_full_frame_answer_without_a_full_search():
    """The target in the image's lower left (0.45 m away): every visible mark's window
    [u0, v0, u1, v1) has v0 > u0 (mark 0's is [93, 220, 122, 249]); each is found in its
    window (searched_full False) with the full frame's uv and depth, and only the mark the
    full-frame search does not see (no window) is searched in the whole frame.
    (detect_kernel 72: the window's left edge read as its top: a window with v0 >= u1 came
    out empty and its mark went to the full frame: the same uv, searched_full True.)"""
    X_CT = make_pose(rotation_from_rpy(np.deg2rad([15.0, -10.0, 30.0])),
                     np.array([-0.07, 0.06, 0.45]))
    rgba, depth = StaticRenderer(CAM, P_TM, SIZE).render(X_CT)
    full = detect_marks(rgba, depth, CAM, PARAMS)
    assert full.visible.sum() == 7
    regions = predict_regions(full.uv, full.visible, full.depth, full.uv, full.visible, CAM,
                              MARK_RADIUS_M)
    visible = full.visible
    assert (regions[visible, 1] >= regions[visible, 2]).sum() >= 4  # v0 >= u1: well below
    roi = detect_marks(rgba, depth, CAM, PARAMS, regions=regions)
    np.testing.assert_array_equal(roi.searched_full, ~visible)
    np.testing.assert_array_equal(roi.visible, visible)
    np.testing.assert_allclose(roi.uv, full.uv, rtol=0, atol=1e-12)
    np.testing.assert_allclose(roi.depth, full.depth, rtol=0, atol=1e-12)


@pytest.mark.parametrize("which", ["a", "b"])
@pytest.mark.parametrize("axis", [0, 1])
def test_pair_degeneracy_threshold_uses_the_larger_centroid_coordinate(which, axis):
    """Two points +-e about a centroid 9 px out along u (axis 0) or v (axis 1), the other
    coordinate 0: the mean distance e must exceed rel_tol (1 + max(|c_u|, |c_v|)) =
    0.1 x 10 = 1.0 (by hand), so e = 1.05 is ok and e = 0.95 is not, in either image.
    (normalize_pair_kernel 72: image a's threshold read |c_v| only, 0.1 for a centroid on u.)"""
    good = np.array([[0.0, 0.0], [4.0, 0.0]])

    def ok(e: float) -> bool:
        x = np.zeros((2, 2))
        x[:, axis] = [9.0 - e, 9.0 + e]
        a, b = (x, good) if which == "a" else (good, x)
        return bool(hartley_normalize_pair(a, b, rel_tol=0.1)[4])

    assert ok(1.05) and not ok(0.95)
