"""`AnnLaw`: the learned visual servo (chapter Fig. 7) as a ServoLaw.

The network replaces the analytic inverse Jacobians: its command comes from the image
features, the previous joint change and the joint positions alone (no interaction matrix,
no J_C). Joint- and velocity-limit shaping (controllers.joint_mapping.limit_joint_rates) is
applied afterwards, as for every law.

Frames with a mark out of view end the run with TARGET_LOST (the network's input needs all N
marks). Inputs far outside the training data raise Fault.OUT_OF_DISTRIBUTION: the score
(diagnostics["ood_score"]) is the largest |z-score| among the inputs outside the training
range [input_min, input_max], flagged above `ood_threshold`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from controllers.ann.checkpoint import CheckpointError, load_checkpoint
from controllers.ann.inputs import build_inputs
from controllers.ann.network import AnnNetwork
from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    finite_or_zero,
    record_visibility,
)
from controllers.joint_mapping import limit_joint_rates
from models.kinematics import PumaKinematics
from models.puma560 import VELOCITY_LIMITS
from vision.camera import PinholeCamera


class AnnLaw:
    """The network in the loop. `model` and `meta` come from a checkpoint (or training).

    camera: the intrinsics the controller believes (for normalized coordinates).
    kinematics: used for the joint limits only.
    num_threads: torch intra-op threads (set process-wide; 1 is fastest for one sample).
    """

    name = "ann"

    def __init__(
        self,
        model: AnnNetwork,
        meta: dict,
        camera: PinholeCamera,
        kinematics: PumaKinematics,
        period_s: float,
        num_points: int,
        ood_threshold: float = 6.0,
        num_threads: int = 1,
        source: str = "<in memory>",
    ) -> None:
        if int(meta["num_points"]) != int(num_points):
            raise CheckpointError(f"{source}: trained on {meta['num_points']} features, but the "
                                  f"task has {num_points}")
        if abs(float(meta["period_s"]) - float(period_s)) > 1e-9:
            raise CheckpointError(f"{source}: trained at a control period of "
                                  f"{meta['period_s']} s, the task runs at {period_s} s "
                                  f"(dq = qdot T would not match)")
        if not (np.isfinite(ood_threshold) and ood_threshold > 0):
            raise ValueError(f"ood_threshold must be > 0, got {ood_threshold}")
        self.model = model.eval()
        self.meta = meta
        self.layout = meta["input_layout"]
        self.form = model.form
        self.teacher = meta.get("teacher", "?")
        self.camera = camera
        self.kin = kinematics
        self.period_s = float(period_s)
        self.N = int(num_points)
        self.ood_threshold = float(ood_threshold)
        self.dtype = model.in_mean.dtype
        torch.set_num_threads(int(num_threads))
        self._in_mean = model.in_mean.detach().cpu().numpy().astype(float)
        self._in_std = model.in_std.detach().cpu().numpy().astype(float)
        n_in = len(self._in_mean)
        lo, hi = meta.get("input_min"), meta.get("input_max")
        self._in_min = (np.full(n_in, -np.inf) if lo is None
                        else np.asarray(lo, dtype=float).reshape(n_in))
        self._in_max = (np.full(n_in, np.inf) if hi is None
                        else np.asarray(hi, dtype=float).reshape(n_in))

    @classmethod
    def from_checkpoint(
        cls,
        path: Path | str,
        camera: PinholeCamera,
        kinematics: PumaKinematics,
        period_s: float,
        num_points: int,
        ood_threshold: float = 6.0,
        num_threads: int = 1,
    ) -> AnnLaw:
        model, meta = load_checkpoint(path, num_points=num_points)
        if meta["form"] == "factored":
            return make_ann_law(model, meta, camera, kinematics, period_s, num_points,
                                ood_threshold, num_threads, source=f"checkpoint {path}")
        return cls(model, meta, camera, kinematics, period_s, num_points, ood_threshold,
                   num_threads, source=f"checkpoint {path}")

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    # ------------------------------------------------------------------ batch interface
    def inputs(self, dq_prev, s, s_desired, q) -> np.ndarray:
        """Network inputs (B, n_in) in the checkpoint's layout."""
        return build_inputs(self.layout, dq_prev, s, s_desired, q)

    def ood_scores(self, x: np.ndarray) -> np.ndarray:
        """Per row (B,): max |z-score| over the inputs that lie outside the training range.

        Inputs inside [input_min, input_max] of the training data count 0, so the heavy tails
        of the training distribution itself (the large first joint changes of a run) are not
        flagged; an input outside it scores its z-score (training mean and std).
        """
        x = np.atleast_2d(x)
        z = np.abs((x - self._in_mean) / self._in_std)
        outside = (x < self._in_min) | (x > self._in_max)
        return np.max(np.where(outside, z, 0.0), axis=1)

    def predict_dq(self, x: np.ndarray, e: np.ndarray) -> np.ndarray:
        """dq (B, 6) rad for inputs x (B, n_in) and errors e = s - s* (B, 2N), no shaping."""
        with torch.inference_mode():
            xt = torch.as_tensor(np.atleast_2d(x), dtype=self.dtype)
            et = torch.as_tensor(np.atleast_2d(e), dtype=self.dtype)
            return self.model(xt, et).numpy().astype(float)

    # ------------------------------------------------------------------ the law
    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        n_vis = record_visibility(diag, obs)
        diag[DIAG_INDEX["epipolar_valid"]] = float(obs.epipolar_valid)
        if n_vis < self.N:
            add_fault(diag, Fault.TARGET_LOST)  # the network's input needs every mark
            return Command(qdot=np.zeros(6), memory=memory, diagnostics=diag)
        s = self.camera.to_normalized(obs.uv).reshape(1, -1)
        s_d = self.camera.to_normalized(obs.uv_desired).reshape(1, -1)
        x = self.inputs(obs.qdot_prev * self.period_s, s, s_d, obs.q)
        ood = float(self.ood_scores(x)[0])
        diag[DIAG_INDEX["ood_score"]] = ood
        if not ood <= self.ood_threshold:
            add_fault(diag, Fault.OUT_OF_DISTRIBUTION)
        dq = self.predict_dq(x, s - s_d)[0]
        qdot, clamped = limit_joint_rates(obs.q, dq / self.period_s, self.kin.joint_limits,
                                          self.period_s, velocity_limits=VELOCITY_LIMITS)
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return Command(qdot=finite_or_zero(qdot, diag), memory=memory, diagnostics=diag)


def make_ann_law(model, meta: dict, camera: PinholeCamera, kinematics: PumaKinematics,
                 period_s: float, num_points: int, ood_threshold: float = 6.0,
                 num_threads: int = 1, source: str = "<in memory>"):
    """The law for a loaded checkpoint of any form: AnnLaw (direct / structured) or
    controllers.ann.factored.FactoredAnnLaw (factored)."""
    if meta["form"] == "factored":
        from controllers.ann.factored import FactoredAnnLaw

        return FactoredAnnLaw(model, meta, camera, kinematics, period_s, num_points,
                              ood_threshold, num_threads, source=source)
    return AnnLaw(model, meta, camera, kinematics, period_s, num_points, ood_threshold,
                  num_threads, source=source)
