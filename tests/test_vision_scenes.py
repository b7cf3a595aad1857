"""Hypothesis strategies for the vision tests (random cameras, two-view scenes), and tests
checking that the generated scenes have the properties the other tests rely on.

Imported by the other tests/test_vision_*.py files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vision import PinholeCamera, invert_pose, make_pose, transform_points

# Derandomized by the "ci" profile (conftest.py); at most 25 examples (fewer in "mutation").
SETTINGS = settings(max_examples=min(25, settings.default.max_examples))


@st.composite
def cameras(draw: st.DrawFn) -> PinholeCamera:
    """Random intrinsics: fx in [300, 1500] px, aspect in [0.8, 1.25], off-centre centre."""
    width = draw(st.integers(320, 1600))
    height = draw(st.integers(240, 1200))
    fx = draw(st.floats(300.0, 1500.0))
    fy = fx * draw(st.floats(0.8, 1.25))
    cx = width * draw(st.floats(0.4, 0.6))
    cy = height * draw(st.floats(0.4, 0.6))
    return PinholeCamera(fx, fy, cx, cy, width, height)


def look_at(p_WC: np.ndarray, target: np.ndarray, up: np.ndarray, roll: float) -> np.ndarray:
    """X_WC of a Drake camera (X right, Y down, Z forward) at p_WC looking at target."""
    z = target - p_WC
    z = z / np.linalg.norm(z)
    x = np.cross(up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    c, s = np.cos(roll), np.sin(roll)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_pose(R @ Rz, p_WC)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Scene:
    """Two cameras (view 1, view 2) and non-coplanar world points in front of both."""

    cam1: PinholeCamera
    cam2: PinholeCamera
    X_WC1: np.ndarray
    X_WC2: np.ndarray
    p_WP: np.ndarray

    def image(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        cam, X = (self.cam1, self.X_WC1) if k == 1 else (self.cam2, self.X_WC2)
        return cam.project(transform_points(invert_pose(X), self.p_WP))


def make_scene(
    rng: np.random.Generator,
    cam1: PinholeCamera,
    cam2: PinholeCamera,
    n: int,
    *,
    min_baseline: float = 0.3,
) -> Scene:
    """Cameras 2-5 m from the origin looking at it, baseline >= min_baseline, n points in a
    0.8 m box around the origin (non-coplanar: smallest/largest spread ratio > 0.1)."""
    target = 0.1 * rng.normal(size=3)
    while True:
        c1 = rng.uniform(2.0, 5.0) * _unit(rng)
        c2 = rng.uniform(2.0, 5.0) * _unit(rng)
        if np.linalg.norm(c1 - c2) < min_baseline:
            continue
        # Keep both cameras on the same side so the points are seen from front.
        if np.dot(c1, c2) < 0.2 * np.linalg.norm(c1) * np.linalg.norm(c2):
            continue
        break
    X1 = look_at(c1, target, _unit(rng), rng.uniform(-np.pi, np.pi))
    X2 = look_at(c2, target, _unit(rng), rng.uniform(-np.pi, np.pi))
    while True:
        p = target + rng.uniform(-0.4, 0.4, size=(n, 3))
        s = np.linalg.svd(p - p.mean(0), compute_uv=False)
        if n < 4 or s[2] > 0.1 * s[0]:  # fewer than 4 points are always coplanar
            break
    return Scene(cam1, cam2, X1, X2, p)


@st.composite
def scenes(draw: st.DrawFn, n_min: int = 8, n_max: int = 40, same_camera: bool = False) -> Scene:
    """A random two-view scene (see :func:`make_scene`); non-coplanar when n >= 4."""
    cam1 = draw(cameras())
    cam2 = cam1 if same_camera else draw(cameras())
    n = draw(st.integers(n_min, n_max))
    seed = draw(st.integers(0, 2**32 - 1))
    return make_scene(np.random.default_rng(seed), cam1, cam2, n)


@SETTINGS
@given(scenes())
def test_scene_points_in_front_of_both_cameras_and_not_coplanar(scene: Scene) -> None:
    for k in (1, 2):
        _, Z = scene.image(k)
        assert np.all(Z > 1.0)
    s = np.linalg.svd(scene.p_WP - scene.p_WP.mean(0), compute_uv=False)
    assert len(scene.p_WP) >= 8 and s[2] > 0.1 * s[0]
    assert np.linalg.norm(scene.X_WC1[:3, 3] - scene.X_WC2[:3, 3]) >= 0.3


@SETTINGS
@given(scenes())
def test_scene_cameras_look_at_the_points(scene: Scene) -> None:
    for k, cam in ((1, scene.cam1), (2, scene.cam2)):
        uv, _ = scene.image(k)
        centre = np.array([cam.cx, cam.cy])
        # Points within 0.8 m of the target seen from >= 2 m: inside a ~25 deg half-angle cone.
        assert np.all(np.linalg.norm(cam.to_normalized(uv), axis=1) < 0.6), centre
