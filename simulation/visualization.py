"""Meshcat dressing: camera frustums, the desired camera pose and the camera trail."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    Cylinder,
    GeometryInstance,
    MakePhongIllustrationProperties,
    Meshcat,
    Rgba,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from common.net import is_loopback_host
from vision.camera import PinholeCamera

FRUSTUM_COLOR = np.array([0.1, 0.5, 1.0, 0.9])
DESIRED_COLOR = np.array([0.1, 0.85, 0.2, 0.9])
TRAIL_COLOR = Rgba(1.0, 0.4, 0.0, 1.0)


def frustum_segments(camera: PinholeCamera, depth_m: float) -> np.ndarray:
    """Edges (8, 2, 3) of the camera's viewing frustum in its frame C, out to depth_m."""
    corners_px = np.array(
        [[0, 0], [camera.width, 0], [camera.width, camera.height], [0, camera.height]], float
    )
    xy = camera.to_normalized(corners_px)
    corners = np.hstack([xy, np.ones((4, 1))]) * depth_m
    origin = np.zeros(3)
    rays = [(origin, c) for c in corners]
    rim = [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    return np.array(rays + rim)


def segment_cylinder(
    p0: np.ndarray, p1: np.ndarray, radius: float
) -> tuple[RigidTransform, Cylinder]:
    """A thin cylinder from p0 to p1 (both in the same frame) and its pose in that frame."""
    d = np.asarray(p1, float) - np.asarray(p0, float)
    length = float(np.linalg.norm(d))
    R = RotationMatrix.MakeFromOneVector(d / length, 2)
    return RigidTransform(R, 0.5 * (np.asarray(p0) + np.asarray(p1))), Cylinder(radius, length)


def add_camera_frustum(
    plant: MultibodyPlant, body, X_BC: np.ndarray, camera: PinholeCamera, depth_m: float = 0.12
) -> None:
    """Register the frustum as illustration geometry on the camera's body (before Finalize)."""
    X_BC = RigidTransform(X_BC)
    for i, (a, b) in enumerate(frustum_segments(camera, depth_m)):
        X_CG, shape = segment_cylinder(a, b, 0.0012)
        plant.RegisterVisualGeometry(body, X_BC @ X_CG, shape, f"frustum{i}", FRUSTUM_COLOR)


def add_desired_pose_marker(target, scene_graph, X_TCd: np.ndarray, camera: PinholeCamera) -> None:
    """Draw the desired camera pose as a green frustum attached to the target frame."""
    X_TCd = RigidTransform(X_TCd)
    for i, (a, b) in enumerate(frustum_segments(camera, 0.08)):
        X_CG, shape = segment_cylinder(a, b, 0.0012)
        target.register_visual(scene_graph, X_TCd @ X_CG, shape, f"desired{i}", DESIRED_COLOR)


def draw_trail(meshcat: Meshcat, p_WC: np.ndarray, path: str = "/camera_trail") -> None:
    """The camera's path (T, 3) m as a polyline."""
    if len(p_WC) >= 2:
        meshcat.SetLine(path, np.asarray(p_WC, float).T, 3.0, TRAIL_COLOR)



def frame_the_scene(meshcat: Meshcat, p_W_target: np.ndarray) -> None:
    """Point Meshcat's viewer at the arm and the target, from the front-left, above."""
    look_at = 0.5 * (np.asarray(p_W_target, float) + np.array([0.0, 0.0, 0.6]))
    meshcat.SetCameraPose(look_at + np.array([0.9, -1.6, 0.8]), look_at)


def add_pedestal(scene_graph: SceneGraph, source_id, p_W_top: np.ndarray) -> None:
    """A grey column from the floor up to p_W_top (anchored, illustration only)."""
    height = float(p_W_top[2])
    if height <= 0.02:
        return
    X_WG = RigidTransform(np.array([p_W_top[0], p_W_top[1], 0.5 * height]))
    geom = GeometryInstance(X_WG, Cylinder(0.05, height), "pedestal")
    geom.set_illustration_properties(MakePhongIllustrationProperties([0.55, 0.5, 0.45, 1.0]))
    scene_graph.RegisterAnchoredGeometry(source_id, geom)


ALL_INTERFACES = ("*", "0.0.0.0", "::")


def start_meshcat(host: str = "localhost", port: int | None = None) -> tuple[Meshcat, str]:
    """Start Meshcat listening on `host` (default: this machine only); (meshcat, note).

    Drake's StartMeshcat() listens on every interface ("*"); here that takes an explicit
    host. `note` is a warning to print when the view is reachable from the network ("").
    The meshcat's web_url() is the URL that works on this machine.
    """
    params, note = meshcat_params(host, port)
    return Meshcat(params), note


def meshcat_params(host: str = "localhost", port: int | None = None):
    """The MeshcatParams `start_meshcat` listens with, and its note (nothing is started)."""
    from pydrake.geometry import MeshcatParams

    if not host or any(c.isspace() for c in host):
        raise ValueError(f"--meshcat-host {host!r}: expected a host name or address")
    params = MeshcatParams(host=host, port=port)
    note = ""
    if host in ALL_INTERFACES:
        params.web_url_pattern = "http://localhost:{port}"
    if not is_loopback_host(host):  # 127.0.0.0/8 and ::1 too (common.net)
        note = (f"warning: the Meshcat live view listens on {host}, not only on this machine: "
                "anyone who can reach it can open the scene and its controls")
    return params, note
