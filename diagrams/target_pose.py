"""`TargetPose`: the servo target (models.target) as SceneGraph geometry, static or moving.

The target is kinematic geometry (a SceneGraph source, not a plant body): its pose X_WT(t)
comes from a `TrajectorySource` over a PiecewisePolynomial of [p_WT (m), rpy_WT (rad)]
(models.target.target_offset, the motion the kinematic loop uses too). X_WT is computed from
the input (the last input's RigidTransform is reused while the input is unchanged) and cached
by Drake's output port; the system keeps no state of its own. A static target's pose can be
given at construction instead (`static_pose`): both outputs then depend on nothing, so Drake
computes them once per context, not at every frame.

`StaticTarget` is the same geometry for a target that never moves, anchored in SceneGraph at
X_WT (no system in the diagram: every system costs the simulator something at every plant
step, and a static target's X_WT is a constant its consumers take at construction).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    MakePhongIllustrationProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Context, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from models.target import MARK_COLORS, TARGET_COLOR, target_offset


def target_pose_trajectory(
    X_WT0: np.ndarray,
    kind: str,
    duration_s: float,
    velocity_mps: np.ndarray | None = None,
    radius_m: float = 0.0,
    period_s: float = 1.0,
    sample_hz: float = 200.0,
) -> PiecewisePolynomial:
    """Target motion as a PiecewisePolynomial of [p_WT (3) m, rpy_WT (3) rad].

    kind: "static", "linear" (p = p0 + v t) or "circular" (a circle of radius_m in the world
    x-y plane through p0, one turn per period_s). Orientation stays constant.
    """
    p0 = X_WT0[:3, 3]
    rpy0 = RollPitchYaw(X_WT0[:3, :3]).vector()
    n = max(2, int(np.ceil(duration_s * sample_hz)) + 1)
    t = np.linspace(0.0, max(duration_s, 1e-3), n)
    velocity = (0.0, 0.0, 0.0) if velocity_mps is None else velocity_mps
    p = p0[None] + target_offset(t, kind, velocity, radius_m, period_s)
    samples = np.hstack([p, np.repeat(rpy0[None], n, axis=0)]).T
    return PiecewisePolynomial.FirstOrderHold(t, samples)


def pose_from_vector(x: np.ndarray) -> RigidTransform:
    """[p (3) m, rpy (3) rad] -> RigidTransform."""
    return RigidTransform(RollPitchYaw(x[3:6]), x[:3])


class TargetPose(LeafSystem):
    """Turns the pose vector [p_WT, rpy_WT] into X_WT and the geometry's FramePoseVector.

    Input    pose_vector (6)
    Outputs  X_WT (abstract RigidTransform), geometry_pose (FramePoseVector for SceneGraph)
    """

    def __init__(self, scene_graph: SceneGraph, p_TM: np.ndarray, size_m: np.ndarray,
                 illustrate: bool = True, static_pose: np.ndarray | None = None) -> None:
        """illustrate=False registers no box and no marks (a rendered camera registers the
        geometry it renders, with the illustration role too: Meshcat draws what it sees).
        static_pose: [p_WT (3) m, rpy_WT (3) rad] of a target that does not move; the
        pose_vector input is then not read (leave it unconnected)."""
        super().__init__()
        self.set_name("target")
        self.source_id = scene_graph.RegisterSource("target")
        self.frame_id = scene_graph.RegisterFrame(self.source_id, GeometryFrame("target"))
        if illustrate:
            self._register_geometry(scene_graph, p_TM, size_m)
        self.pose_vector_port = self.DeclareVectorInputPort("pose_vector", 6)
        # Both depend on the pose vector alone (Drake still recomputes them as time advances:
        # a ConstantVectorSource's output depends on time too), so the last vector's
        # RigidTransform is kept and reused while the vector is unchanged (a pure memo).
        pose_vector = {self.input_port_ticket(self.pose_vector_port.get_index())}
        self._memo: tuple[bytes, RigidTransform] = (b"", RigidTransform())
        self._static = None
        if static_pose is not None:
            self._static = pose_from_vector(np.asarray(static_pose, dtype=float))
            pose_vector = {self.nothing_ticket()}
        self.X_WT_port = self.DeclareAbstractOutputPort(
            "X_WT", lambda: AbstractValue.Make(RigidTransform()), self._calc_X_WT,
            prerequisites_of_calc=pose_vector,
        )
        self.geometry_pose_port = self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: AbstractValue.Make(FramePoseVector()), self._calc_geometry,
            prerequisites_of_calc=pose_vector,
        )

    def _register_geometry(self, scene_graph: SceneGraph, p_TM: np.ndarray, size_m) -> None:
        register_target_visuals(self, scene_graph, p_TM, size_m)

    def register_visual(self, scene_graph: SceneGraph, X_TG: RigidTransform, shape, name, rgba):
        """Attach illustration geometry to the target frame (used for the desired-pose marker)."""
        scene_graph.RegisterGeometry(self.source_id, self.frame_id,
                                     _illustration(X_TG, shape, name, rgba))

    def _X_WT(self, context: Context) -> RigidTransform:
        if self._static is not None:
            return self._static
        x = self.pose_vector_port.Eval(context)
        key = x.tobytes()
        if key != self._memo[0]:
            self._memo = (key, pose_from_vector(x))
        return self._memo[1]

    def _calc_X_WT(self, context: Context, output) -> None:
        output.set_value(self._X_WT(context))

    def _calc_geometry(self, context: Context, output) -> None:
        poses = output.get_mutable_value()
        poses.clear()
        poses.set_value(self.frame_id, self._X_WT(context))


def _illustration(X_PG: RigidTransform, shape, name: str, rgba) -> GeometryInstance:
    """Illustration geometry "target::<name>" at X_PG in its parent frame P."""
    geom = GeometryInstance(X_PG, shape, f"target::{name}")
    geom.set_illustration_properties(MakePhongIllustrationProperties(np.asarray(rgba)))
    return geom


def register_target_visuals(target, scene_graph: SceneGraph, p_TM: np.ndarray, size_m) -> None:
    """The box and its marks (models.target's colours) through `target.register_visual`."""
    target.register_visual(scene_graph, RigidTransform(), Box(*size_m), "body", TARGET_COLOR)
    for i, p in enumerate(p_TM):
        color = MARK_COLORS[i % len(MARK_COLORS)]
        target.register_visual(scene_graph, RigidTransform(p), Sphere(0.008), f"mark{i}", color)


class StaticTarget:
    """A target that does not move: TargetPose's geometry anchored at X_WT, no system.

    pose_vector: [p_WT (3) m, rpy_WT (3) rad]; X_WT (4x4) the pose its consumers (the
    projector, the pose error) take at construction; the target_pose log is this constant.
    """

    def __init__(self, scene_graph: SceneGraph, p_TM: np.ndarray, size_m: np.ndarray,
                 pose_vector: np.ndarray, illustrate: bool = True) -> None:
        self.pose_vector = np.array(pose_vector, dtype=float).reshape(6)
        self._X_WT = pose_from_vector(self.pose_vector)
        self.X_WT = self._X_WT.GetAsMatrix4()
        self.source_id = scene_graph.RegisterSource("target")
        self.frame_id = scene_graph.world_frame_id()  # (anchored geometry: the world frame)
        if illustrate:
            register_target_visuals(self, scene_graph, p_TM, size_m)

    def register_visual(self, scene_graph: SceneGraph, X_TG: RigidTransform, shape, name, rgba):
        """Illustration geometry at X_TG in the target frame, anchored at X_WT X_TG."""
        scene_graph.RegisterAnchoredGeometry(
            self.source_id, _illustration(self._X_WT @ X_TG, shape, name, rgba))
