"""vision/: the real gaps and the tested message among the survivors of the fresh seed-6
mutation sample (docs/mutation.md, "vision/, laws and diagrams/: fresh seed 6"): luma of an
RGBA colour, the visibility of no marks, the coplanarity test of a pose model off the
origin and the reason of a pose refused for its RMS, against hand values and documented
rules."""

from __future__ import annotations

import numpy as np
import pytest

from models.target import target_marks
from vision.camera import PinholeCamera
from vision.errors import DegenerateGeometryError
from vision.mark_detection import luma
from vision.marks import observe_marks, project_marks_unchecked
from vision.pose_estimation import check_pose_model, estimate_target_pose_unchecked
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def test_luma_of_an_rgba_colour_ignores_its_alpha():
    """FXAA's weights on r, g, b by hand; the alpha channel (as in the marks' RGBA rows and
    Drake's rendered images) does not count."""
    rgba = np.array([[0.2, 0.4, 0.6, 1.0], [1.0, 0.0, 0.0, 0.5]])
    by_hand = [0.299 * 0.2 + 0.587 * 0.4 + 0.114 * 0.6, 0.299]
    np.testing.assert_allclose(luma(rgba), by_hand, rtol=0, atol=1e-15)
    np.testing.assert_allclose(luma(rgba[:, :3]), by_hand, rtol=0, atol=1e-15)


def test_no_marks_give_a_boolean_visibility_that_masks_nothing():
    for uv, Z, vis in (observe_marks(CAM, np.eye(4), np.eye(4), np.zeros((0, 3))),
                       project_marks_unchecked(CAM, np.eye(4), np.zeros((0, 3)))):
        assert vis.shape == (0,) and vis.dtype == bool  # documented visible (N,) bool
        assert uv[vis].shape == (0, 2) and Z[vis].shape == (0,)


def test_coplanar_marks_away_from_the_origin_are_refused():
    """Six marks on the plane z = 0.5 m (not through the target's origin): coplanar, so the
    DLT start is undetermined, wherever the plane is; lifting one mark off it is accepted."""
    p = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.5], [0.0, 0.1, 0.5], [0.1, 0.1, 0.5],
                  [0.05, 0.02, 0.5], [0.02, 0.07, 0.5]])
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        check_pose_model(p)
    q = p.copy()
    q[4, 2] = 0.55
    np.testing.assert_array_equal(check_pose_model(q), q)


def test_a_pose_refused_for_its_rms_says_so_with_the_bound():
    """The case study's marks 0.40 m in front, 3 px of seeded noise: the RMS at the best pose
    is ~3.8 px (> the 0.5 px asked), so the estimate is refused and its reason names it."""
    p = target_marks(np.array([0.14, 0.10, 0.08]))
    X_CT = make_pose(rotation_from_rpy(np.deg2rad([15.0, -10.0, 30.0])),
                     np.array([0.03, -0.02, 0.40]))
    uv, _, vis = observe_marks(CAM, np.eye(4), X_CT, p)  # camera at W
    assert vis.all()
    uv = uv + np.random.default_rng(6).normal(0.0, 3.0, uv.shape)
    est = estimate_target_pose_unchecked(p, uv, vis, CAM, None, 0.5)
    assert not est.ok and est.X_CT is None and est.rms_px > 0.5
    assert isinstance(est.reason, str)
    assert est.reason.startswith("RMS reprojection error") and est.reason.endswith("> 0.5")

