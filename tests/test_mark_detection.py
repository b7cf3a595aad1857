"""The pure mark detector (vision.mark_detection) on synthetic images, no Drake.

The reference images are ray-cast here, independently of the detector: per pixel centre a
ray from the camera centre, its first hit on each sphere (or on an occluding rectangle),
Lambert shading from a light at the camera centre, 8-bit quantization. The reference centre
is the analytic projection of each sphere's centre.
"""

from __future__ import annotations

import numpy as np
import pytest

from vision.camera import PinholeCamera
from vision.mark_detection import (
    DetectorParams,
    Reason,
    apply_image_faults,
    cone_axis_center,
    detect_marks,
    mark_colors,
    pixel_conic,
    sphere_cone,
    sphere_image_center,
)

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
R = 0.0025  # the rendered marks' radius (m)
BACKGROUND = 15


def ray_cast(spheres, colors, camera=CAM, radius=R, plates=()):
    """rgb (H, W, 3) uint8 and depth (H, W) of spheres (n, 3) m in C with colours (n, 3) in
    [0, 1]; plates: (z, u0, u1, v0, v1) grey fronto-parallel rectangles at depth z."""
    H, W = camera.height, camera.width
    vv, uu = np.mgrid[0:H, 0:W]
    d = np.stack([(uu + 0.5 - camera.cx) / camera.fx, (vv + 0.5 - camera.cy) / camera.fy,
                  np.ones((H, W))], -1)
    depth = np.full((H, W), np.inf)
    rgb = np.full((H, W, 3), float(BACKGROUND))
    for c, col in zip(np.asarray(spheres, float), np.asarray(colors, float), strict=True):
        dc = d @ c
        dd = np.sum(d * d, -1)
        disc = dc**2 - dd * (c @ c - radius**2)
        hit = disc > 0
        t = np.where(hit, (dc - np.sqrt(np.maximum(disc, 0))) / dd, np.inf)
        nearer = t < depth
        p = d * t[..., None]
        n = (p - c) / radius
        cos = np.clip(-np.sum(n * d, -1) / np.sqrt(dd), 0, 1)
        rgb[nearer] = 255.0 * col[None] * cos[nearer][:, None]
        depth[nearer] = t[nearer]
    for z, u0, u1, v0, v1 in plates:
        m = (uu >= u0) & (uu < u1) & (vv >= v0) & (vv < v1) & (z < depth)
        rgb[m] = 115.0
        depth[m] = z
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8), depth.astype(np.float32)


def grid_spheres(depth=0.45, offset=(0.0, 0.0)):
    """8 spheres spread over the image (camera frame, m)."""
    uv = np.array([[80, 60], [320, 60], [560, 60], [80, 240], [560, 240], [80, 420],
                   [320, 420], [560, 415]], float) + np.asarray(offset)
    xy = CAM.to_normalized(uv)
    return np.hstack([xy * depth, np.full((8, 1), depth)])


COLORS = mark_colors(8)[:, :3]


def test_sub_pixel_centres_and_depths_on_ray_cast_spheres():
    rng = np.random.default_rng(3)
    errors, dz = [], []
    for _ in range(6):
        p = grid_spheres(rng.uniform(0.35, 0.6), rng.uniform(-7, 7, 2))
        rgb, depth = ray_cast(p, COLORS)
        det = detect_marks(rgb, depth, CAM)
        assert det.visible.all(), det.reason
        uv, Z = CAM.project(p)
        errors.append(np.linalg.norm(det.uv - uv, axis=1))
        dz.append(det.depth - Z)
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e**2)) < 0.1 and e.max() < 0.3
    assert np.abs(np.concatenate(dz)).max() < 2e-4


def test_without_a_depth_image_the_centres_are_the_same_and_the_depths_from_the_size():
    # Colour only: the same centres; each ball's distance from its known radius and the
    # size of its image (ray-cast Lambert shading), within a few per cent of the truth.
    rng = np.random.default_rng(5)
    dz = []
    for _ in range(4):
        p = grid_spheres(rng.uniform(0.35, 0.6), rng.uniform(-7, 7, 2))
        rgb, depth = ray_cast(p, COLORS)
        with_depth, colour = detect_marks(rgb, depth, CAM), detect_marks(rgb, None, CAM)
        assert colour.visible.all(), colour.reason
        np.testing.assert_array_equal(colour.uv, with_depth.uv)
        dz.append(colour.depth / CAM.project(p)[1] - 1.0)
    dz = np.concatenate(dz)
    assert np.abs(dz).max() < 0.06 and abs(dz.mean()) < 0.02


def test_perspective_bias_of_a_sphere_matches_a_supersampled_silhouette():
    # A large sphere near the image corner: its silhouette's area centroid (supersampled
    # 8x8 per pixel) is sphere_image_center, not the projection of its centre.
    c = np.array([0.20, 0.15, 0.45])
    r = 0.02
    k = 8
    cam = PinholeCamera(800.0 * k, 800.0 * k, 320.0 * k, 240.0 * k, 640 * k, 480 * k)
    u0, v0 = (cam.project(c[None])[0][0] - 120 * k).astype(int)
    vv, uu = np.mgrid[v0:v0 + 240 * k, u0:u0 + 240 * k]
    d = np.stack([(uu + 0.5 - cam.cx) / cam.fx, (vv + 0.5 - cam.cy) / cam.fy,
                  np.ones(uu.shape)], -1)
    inside = (d @ c) ** 2 - np.sum(d * d, -1) * (c @ c - r**2) > 0
    centroid = np.array([uu[inside].mean() + 0.5, vv[inside].mean() + 0.5]) / k
    expected = sphere_image_center(CAM, c, r)
    projected = CAM.project(c[None])[0][0]
    bias = np.linalg.norm(expected - projected)
    assert bias > 0.5  # the bias is real (0.88 px: r = 2 cm at 0.45 m, radial 0.55)
    assert np.linalg.norm(centroid - expected) < 0.01 * bias
    # The bias points away from the principal point.
    assert np.dot(expected - projected, projected - [CAM.cx, CAM.cy]) > 0


def test_cone_axis_of_the_exact_sphere_conic_is_the_projected_centre():
    for c in ([0.1, -0.08, 0.4], [-0.2, 0.15, 0.5], [0.0, 0.0, 0.3]):
        C = pixel_conic(CAM, sphere_cone(np.array(c), 0.01))
        np.testing.assert_allclose(cone_axis_center(CAM, C), CAM.project(np.array([c]))[0][0],
                                   atol=1e-9)


def test_association_is_by_colour_not_by_position():
    p = grid_spheres()
    perm = np.array([3, 0, 7, 1, 6, 2, 5, 4])
    rgb, depth = ray_cast(p, COLORS[perm])  # sphere j wears the colour of mark perm[j]
    det = detect_marks(rgb, depth, CAM)
    uv = CAM.project(p)[0]
    np.testing.assert_allclose(det.uv[perm], uv, atol=0.3)


@pytest.mark.parametrize("with_depth", [True, False])  # False: colour only, no depth image
def test_missing_small_border_and_occluded_marks_are_not_visible(with_depth):
    p = grid_spheres()
    p[1, :2] += [0.0, -0.07]  # mark 1 above the image: missing
    p[2] = CAM.to_normalized(np.array([[639.0, 60.0]]))[0].tolist() + [1.0]  # cut by the border
    p[2, :2] *= 0.45
    p[2, 2] = 0.45
    p[5, 2] = 1.2  # far away: a blob of a few pixels
    p[5, :2] = CAM.to_normalized(np.array([[80.0, 420.0]]))[0] * 1.2
    # Mark 6 behind a grey plate covering its left half (nearer).
    u6, v6 = CAM.project(p[6:7])[0][0]
    plates = [(0.40, u6 - 20, u6, v6 - 20, v6 + 20)]
    rgb, depth = ray_cast(p, COLORS, plates=plates)
    det = detect_marks(rgb, depth if with_depth else None, CAM)
    assert det.reason[1] == Reason.MISSING
    assert det.reason[2] == Reason.BORDER
    assert det.reason[5] == Reason.TOO_SMALL
    assert det.reason[6] == Reason.OCCLUDED
    assert det.visible[[0, 3, 4, 7]].all()
    assert not det.visible[[1, 2, 5, 6]].any()
    assert np.all(det.uv[~det.visible] == 0.0) and np.all(np.isfinite(det.uv))


@pytest.mark.parametrize("with_depth", [True, False])
def test_a_mark_partly_behind_another_mark_is_occluded(with_depth):
    p = grid_spheres()
    # Mark 0 behind mark 3: same ray, 3 px off in the image, 5 cm farther.
    ray = CAM.to_normalized(np.array([[320.0, 240.0]]))[0]
    p[3] = [*(ray * 0.45), 0.45]
    far_ray = CAM.to_normalized(np.array([[323.0, 240.0]]))[0]
    p[0] = [*(far_ray * 0.50), 0.50]
    rgb, depth = ray_cast(p, COLORS)
    det = detect_marks(rgb, depth if with_depth else None, CAM)
    assert det.reason[0] == Reason.OCCLUDED
    assert det.visible[3]


def test_detection_survives_moderate_image_faults_and_lighting():
    p = grid_spheres(0.45, (2.3, -1.7))
    uv = CAM.project(p)[0]
    for colors, noise, blur in ((COLORS, 3.0, 0.0), (COLORS, 0.0, 0.8), (0.5 * COLORS, 2.0, 0.5)):
        rgb, depth = ray_cast(p, colors)
        img = apply_image_faults(rgb, noise, blur, np.random.default_rng(1))
        det = detect_marks(img, depth, CAM)
        assert det.visible.all(), det.reason
        assert np.max(np.linalg.norm(det.uv - uv, axis=1)) < 0.5


def test_image_faults_are_seeded_and_zero_is_the_identity():
    rgb, _ = ray_cast(grid_spheres(), COLORS)
    np.testing.assert_array_equal(apply_image_faults(rgb), rgb)
    a = apply_image_faults(rgb, 4.0, 0.0, np.random.default_rng(7))
    b = apply_image_faults(rgb, 4.0, 0.0, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert np.std(a.astype(float) - rgb) == pytest.approx(4.0, rel=0.1)
    blurred = apply_image_faults(rgb, 0.0, 1.5)
    assert blurred.max() < rgb.max()
    assert abs(blurred.astype(float).mean() - rgb.astype(float).mean()) < 0.05
    with pytest.raises(ValueError, match="noise_std"):
        apply_image_faults(rgb, -1.0)
    with pytest.raises(ValueError, match="seeded rng"):
        apply_image_faults(rgb, 1.0)


def test_bad_input_is_rejected_with_the_name():
    rgb, depth = ray_cast(grid_spheres(), COLORS)
    with pytest.raises(ValueError, match="uint8"):
        detect_marks(rgb.astype(float), depth, CAM)
    with pytest.raises(ValueError, match="camera is 640x480"):
        detect_marks(rgb[:100], depth[:100], CAM)
    with pytest.raises(ValueError, match="DetectorParams.hue_tolerance_deg"):
        DetectorParams(hue_tolerance_deg=40.0)
    with pytest.raises(ValueError, match="at most 8"):
        mark_colors(9)
