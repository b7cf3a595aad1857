"""Mark detection in regions of interest: windows predicted from the last two frames, the
same answer as the full-frame search, and a full-frame search whenever a window fails."""

from __future__ import annotations

import numpy as np
import pytest

from models.target import target_marks
from simulation.render_camera import MARK_RADIUS_M, StaticRenderer
from vision.camera import PinholeCamera
from vision.mark_detection import (
    DetectorParams,
    Reason,
    classify_pixels,
    detect_marks,
    predict_regions,
)
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
SIZE = np.array([0.14, 0.10, 0.08])
P_TM = target_marks(SIZE)
PARAMS = DetectorParams(mark_radius_m=MARK_RADIUS_M)


@pytest.fixture(scope="module")
def frames():
    """Two nearby views of the target (a small motion between frames) and their images."""
    renderer = StaticRenderer(CAM, P_TM, SIZE)
    out = []
    for dx in (0.0, 0.0015):  # 3 px
        X_CT = make_pose(rotation_from_rpy(np.deg2rad([15.0, -10.0, 30.0])),
                         np.array([0.03 + dx, -0.02, 0.40]))
        out.append(renderer.render(X_CT))
    return out


def test_windows_by_hand():
    """Mark 0 at (100, 100) px, 4 px right of the frame before, Z = 0.4 m: radius
    800 * 2.5e-3 / 0.4 = 5 px, centre predicted at (104, 100), half size
    1.5 * 5 + 2 + 4 (motion) + 4 (margin) = 17.5 px. Mark 1 moved from nowhere: no motion.
    Mark 2 is not visible in the last frame: no window (a full-frame search)."""
    uv_last = np.array([[100.0, 100.0], [300.0, 200.0], [50.0, 50.0]])
    uv_prev = np.array([[96.0, 100.0], [0.0, 0.0], [40.0, 40.0]])
    got = predict_regions(uv_last, [True, True, False], [0.4, 0.4, 0.4], uv_prev,
                          [True, False, True], CAM, 2.5e-3)
    np.testing.assert_array_equal(got[0], [86, 82, 123, 119])  # floor(104 - 17.5) ...
    np.testing.assert_array_equal(got[1], [286, 186, 315, 215])  # half 13.5, no motion
    np.testing.assert_array_equal(got[2], [0, 0, 0, 0])


def test_regions_give_the_full_frame_answer(frames):
    (rgba0, depth0), (rgba1, depth1) = frames
    first = detect_marks(rgba0, depth0, CAM, PARAMS)
    assert first.visible.sum() == 8
    full = detect_marks(rgba1, depth1, CAM, PARAMS)
    regions = predict_regions(first.uv, first.visible, first.depth, first.uv, first.visible,
                              CAM, MARK_RADIUS_M)
    roi = detect_marks(rgba1, depth1, CAM, PARAMS, regions=regions)
    assert not roi.searched_full.any()  # every mark found in its window
    np.testing.assert_array_equal(roi.visible, full.visible)
    np.testing.assert_allclose(roi.uv, full.uv, rtol=0, atol=1e-12)
    np.testing.assert_allclose(roi.depth, full.depth, rtol=0, atol=1e-12)
    # The windows are small: together under 5 % of the image.
    sizes = (regions[:, 2] - regions[:, 0]) * (regions[:, 3] - regions[:, 1])
    assert sizes.sum() < 0.05 * CAM.width * CAM.height


def test_a_failing_window_falls_back_to_the_full_frame(frames):
    """A window that cuts mark 0's blob, one on an empty patch for mark 1, none for mark 2:
    those three are searched in the whole frame and found as there; the rest in windows."""
    (rgba0, depth0), _ = frames
    full = detect_marks(rgba0, depth0, CAM, PARAMS)
    regions = predict_regions(full.uv, full.visible, full.depth, full.uv, full.visible, CAM,
                              MARK_RADIUS_M)
    u, v = np.floor(full.uv[0]).astype(int)
    regions[0] = [u, v - 10, u + 12, v + 10]  # the blob's left half is outside
    regions[1] = [5, 5, 40, 40]  # nothing of mark 1's colour there
    regions[2] = 0
    roi = detect_marks(rgba0, depth0, CAM, PARAMS, regions=regions)
    np.testing.assert_array_equal(roi.searched_full, [True, True, True] + [False] * 5)
    np.testing.assert_array_equal(roi.visible, full.visible)
    np.testing.assert_allclose(roi.uv, full.uv, rtol=0, atol=1e-12)


def test_a_mark_that_left_its_window_is_still_found(frames):
    """Windows from the first view on the second view moved by 25 px: the marks are outside
    their windows, so each is found by the full-frame search, at the full-frame answer."""
    (rgba0, depth0), _ = frames
    first = detect_marks(rgba0, depth0, CAM, PARAMS)
    shifted = np.roll(rgba0, 25, axis=1), np.roll(depth0, 25, axis=1)
    full = detect_marks(*shifted, CAM, PARAMS)
    regions = predict_regions(first.uv, first.visible, first.depth, first.uv, first.visible,
                              CAM, MARK_RADIUS_M)
    roi = detect_marks(*shifted, CAM, PARAMS, regions=regions)
    assert roi.searched_full[full.visible].all()
    np.testing.assert_array_equal(roi.visible, full.visible)
    np.testing.assert_allclose(roi.uv, full.uv, rtol=0, atol=1e-12)


def test_a_lost_mark_is_searched_in_the_whole_frame_until_found_again(frames):
    """The loop's sequence (windows from the last two detections, as MarkDetector's track):
    frame A, the first: the whole frame for every mark; frame B, mark 3 painted out: its
    window holds nothing of its colour, so it is searched in the whole frame (MISSING there
    too); frame C, mark 3 back: it was not visible in the last frame, so it has no window
    and the whole frame finds it. Every frame's answer is the full-frame search's."""
    (rgba0, depth0), _ = frames
    rows, cols, k, _ = classify_pixels(rgba0, PARAMS)
    lost = rgba0.copy()
    lost[rows[k == 3], cols[k == 3], :3] = 2  # below min_value: not a mark's pixel
    track = []
    for name, image in (("A", rgba0), ("B", lost), ("C", rgba0)):
        last, prev = (track[-1], track[-2 if len(track) > 1 else -1]) if track else (None, None)
        regions = None if last is None else predict_regions(
            last.uv, last.visible, last.depth, prev.uv, prev.visible, CAM, MARK_RADIUS_M)
        det = detect_marks(image, None, CAM, PARAMS, regions=regions)
        full = detect_marks(image, None, CAM, PARAMS)
        np.testing.assert_array_equal(det.reason, full.reason, err_msg=name)
        np.testing.assert_allclose(det.uv, full.uv, rtol=0, atol=1e-12, err_msg=name)
        searched = {"A": [True] * 8, "B": [False] * 3 + [True] + [False] * 4,
                    "C": [False] * 3 + [True] + [False] * 4}[name]
        np.testing.assert_array_equal(det.searched_full, searched, err_msg=name)
        track.append(det)
    assert track[1].reason[3] == Reason.MISSING and track[2].visible.all()


@pytest.mark.parametrize("side", ["left", "top", "right", "bottom"])
def test_a_window_holding_the_blob_but_not_its_ring_falls_back(frames, side):
    """Mark 0's window cut on one side to a pixel beyond its blob: the blob is inside and off
    the window's edge, but the ring the tests may look at (1.5 r_px + 2 px around the
    silhouette) is not, so the mark is searched in the whole frame; the others in windows."""
    (rgba0, depth0), _ = frames
    full = detect_marks(rgba0, None, CAM, PARAMS)
    regions = predict_regions(full.uv, full.visible, full.depth, full.uv, full.visible, CAM,
                              MARK_RADIUS_M)
    rows, cols, k, _ = classify_pixels(rgba0, PARAMS)
    r, c = rows[k == 0], cols[k == 0]
    i = ["left", "top", "right", "bottom"].index(side)
    regions[0, i] = [c.min() - 1, r.min() - 1, c.max() + 2, r.max() + 2][i]
    roi = detect_marks(rgba0, None, CAM, PARAMS, regions=regions)
    np.testing.assert_array_equal(roi.searched_full, [True] + [False] * 7)
    np.testing.assert_array_equal(roi.visible, full.visible)
    np.testing.assert_allclose(roi.uv, full.uv, rtol=0, atol=1e-12)
