"""`CameraPoseError`: ground-truth 6-D error between the camera and its desired pose.

Inputs   robot_state (12: the arm's [q (rad); v (rad/s)]), X_WT (target pose, abstract; not
         read, and left unconnected, when a static target's X_WT is given at construction)
Output   camera_pose_error (6): [p_CdC expressed in C (m), theta*u of R_CdC (rad)],
         sampled at the camera rate together with the camera's frame.

The desired camera pose moves with the target: X_WCd = X_WT X_TCd. This is what the
chapter's Fig. 12 plots ("six-dimensional movement approaching zero"). Only ground-truth
law variants (rives/egt) may read it; vision-only laws never do.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from diagrams.ports import camera_pose_from_state, check_port_value
from models.kinematics import RevoluteChain
from vision.transforms import camera_pose_error_unchecked


class CameraPoseError(LeafSystem):
    def __init__(
        self, camera_chain: RevoluteChain, X_TCd: np.ndarray, period_s: float,
        X_WT: np.ndarray | None = None,
    ):
        """camera_chain: the arm's chain world -> camera frame C (RevoluteChain.of_plant);
        X_TCd (4x4): the desired camera pose in the target frame; X_WT (4x4): a static
        target's pose (the X_WT input is then not read)."""
        super().__init__()
        self.set_name("camera_pose_error")
        self.camera_chain = camera_chain
        self.X_TCd = np.asarray(X_TCd, dtype=float)
        self._static_X_WT = None if X_WT is None else np.array(X_WT, dtype=float)
        self.robot_state_port = self.DeclareVectorInputPort("robot_state", 12)
        self.target_pose_port = self.DeclareAbstractInputPort(
            "X_WT", AbstractValue.Make(RigidTransform())
        )
        self._state = self.DeclareDiscreteState(6)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.error_port = self.DeclareStateOutputPort("camera_pose_error", self._state)

    def X_WC(self, context: Context) -> np.ndarray:
        """Camera pose in world (4x4) at the arm's joint positions (not checked)."""
        return camera_pose_from_state(self.robot_state_port, context, self.camera_chain)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        X_WT = self._static_X_WT
        if X_WT is None:
            X_WT = check_port_value(self, self.target_pose_port, context,
                                    self.target_pose_port.Eval(context).GetAsMatrix4())
        x = check_port_value(self, self.robot_state_port, context,
                             self.robot_state_port.Eval(context))
        X_WC = self.camera_chain.pose(x[:6])  # (X_WC of the state just checked)
        discrete_state.set_value(self._state,
                                 camera_pose_error_unchecked(X_WC, X_WT @ self.X_TCd))
