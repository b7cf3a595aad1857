"""Independent references for the tests: a MultibodyPlant of the PUMA of its own (Drake's
frame poses and Jacobians, not models.kinematics), a pinhole projection written out by hand,
and interaction matrices by finite differences of that projection (not vision.interaction).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.spatial.transform import Rotation

from models.kinematics import RevoluteChain
from models.puma560 import add_puma560


class PlantReference:
    """A MultibodyPlant of the PUMA of its own: its state, camera pose and camera Jacobian
    straight from Drake (CalcRelativeTransform / CalcJacobianSpatialVelocity)."""

    def __init__(self) -> None:
        self.plant = MultibodyPlant(0.0)
        self.model = add_puma560(self.plant)
        self.plant.Finalize()
        self.ctx = self.plant.CreateDefaultContext()
        self.camera = self.plant.GetFrameByName("camera")
        self.link6 = self.plant.GetBodyByName("link6", self.model)

    def set(self, q) -> PlantReference:
        self.plant.SetPositions(self.ctx, self.model, np.asarray(q, float))
        return self

    def state(self) -> np.ndarray:
        """The arm's state [q; v] (12,) as the plant's state output gives it."""
        return self.plant.GetPositionsAndVelocities(self.ctx, self.model)

    def camera_chain(self) -> RevoluteChain:
        """The plant's chain to the camera frame (what the diagram's systems are given)."""
        return RevoluteChain.of_plant(self.plant, self.camera)

    def X_WC(self) -> RigidTransform:
        return self.plant.CalcRelativeTransform(self.ctx, self.plant.world_frame(), self.camera)

    def J_C(self) -> np.ndarray:
        """qdot -> [v_WC; w_WC] expressed in C (Drake gives [w; v]: reordered)."""
        J = self.plant.CalcJacobianSpatialVelocity(
            self.ctx, JacobianWrtVariable.kV, self.camera, np.zeros(3),
            self.plant.world_frame(), self.camera)
        return np.vstack([J[3:], J[:3]])


def chain_at(X_WE) -> RevoluteChain:
    """A RevoluteChain whose pose at q = 0 is X_WE (4x4, or a RigidTransform) exactly:
    T[0] = X_WE, the other links identities, every axis z (a camera pose given by hand)."""
    X = X_WE.GetAsMatrix4() if isinstance(X_WE, RigidTransform) else np.asarray(X_WE, float)
    T = np.stack([X] + [np.eye(4)] * 6)
    return RevoluteChain(T, np.tile([0.0, 0.0, 1.0], (6, 1)))


STATE_AT_ZERO = np.zeros(12)  # [q; v] = 0: chain_at's pose


def project_by_hand(cam, X_WC: np.ndarray, p_WM: np.ndarray):
    """Pinhole projection written out: p_C = R_WC^T (p_W - p_WC), u = fx X/Z + cx."""
    p_C = (X_WC[:3, :3].T @ (p_WM - X_WC[:3, 3]).T).T
    Z = p_C[:, 2]
    uv = np.column_stack([cam.fx * p_C[:, 0] / Z + cam.cx, cam.fy * p_C[:, 1] / Z + cam.cy])
    return uv, Z


def twist_exp(X: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """X moved by the body twist xi = (v, w) (first order is enough for a derivative)."""
    D = RigidTransform(RotationMatrix(Rotation.from_rotvec(xi[3:]).as_matrix()), xi[:3])
    return X @ D.GetAsMatrix4()


def fd_interaction(cam, X_WC, p_WM, h=1e-6) -> np.ndarray:
    """d(uv)/d(V_C) (2N, 6) by central differences of the hand projection (static marks)."""
    cols = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        up = project_by_hand(cam, twist_exp(X_WC, d), p_WM)[0]
        dn = project_by_hand(cam, twist_exp(X_WC, -d), p_WM)[0]
        cols.append((up - dn).reshape(-1) / (2 * h))
    return np.column_stack(cols)


def random_target_pose(seed: int, turn_rad: float, shift_m: float,
                       depth_m: tuple[float, float]) -> np.ndarray:
    """A seeded random X_CT (4, 4): turned by a rotation vector uniform in +-turn_rad per
    axis, the target shifted uniformly +-shift_m in x and y and depth_m[0]..[1] m ahead."""
    rng = np.random.default_rng(seed)
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rng.uniform(-turn_rad, turn_rad, 3)).as_matrix()
    X[:3, 3] = [rng.uniform(-shift_m, shift_m), rng.uniform(-shift_m, shift_m),
                rng.uniform(*depth_m)]
    return X
