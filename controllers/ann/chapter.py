"""`ChapterLaw`: the chapter's own network in the loop (Sec. 4-5, Figs. 5-6, Eq. 38).

One four-layer tanh MLP (input, two hidden layers, output; controllers.ann.network.GainNet
with a 6 x 1 output) maps what the chapter's Fig. 6 feeds it to the joint change:

    input   dq_prev (6, rad: the previous joint change qdot_prev T), e = s - s* (2N), s (2N),
            q (6, rad)                                   -> chapter_inputs, (B, 4N + 12)
    output  dq (6, rad), the joint change of this frame (qdot = dq / T)

It is trained by Eq. 38 (the mean squared error of dq over the patterns, in z-scored units)
on the RIVES teacher's rollouts (experiments.training.train, `form: chapter`). Nothing else
is in the command: no task error is multiplied in, RIVES's phases are not run (the network
is meant to have learned them), and the joint-limit shaping (limit_joint_rates) is the only
analytic step after it. It needs every mark (a hidden one is TARGET_LOST), and flags inputs
beyond its training box as AnnLaw does (controllers.ann.law.box_excess).
"""

from __future__ import annotations

import numpy as np

from controllers.ann.errors import CheckpointError
from controllers.ann.network import CHAPTER_FORM, GainNetworks, NumpyGain
from controllers.ann.ood import OOD_MARGIN, OOD_POLICIES, apply_ood_policy, box_excess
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


def chapter_inputs(dq_prev: np.ndarray, xy: np.ndarray, xy_desired: np.ndarray,
                   q: np.ndarray) -> np.ndarray:
    """(B, 4N + 12): [dq_prev (6) rad, e = xy - xy_desired (2N), xy (2N), q (6) rad], xy
    normalized image coordinates of camera C stacked per mark (x1, y1, x2, ...)."""
    B = len(np.atleast_2d(q))
    xy = np.asarray(xy, float).reshape(B, -1)
    xyd = np.asarray(xy_desired, float).reshape(B, -1)
    return np.concatenate([np.asarray(dq_prev, float).reshape(B, 6), xy - xyd, xy,
                           np.asarray(q, float).reshape(B, 6)], axis=1)


class ChapterLaw:
    """The chapter's network as a ServoLaw (no memory); see the module docstring."""

    name = "ann"
    phase_logic = None
    needs_fundamental = False  # it never reads F (controllers.base.needs_fundamental)
    needs_pose_error = False  # nor the ground-truth pose error

    def __init__(self, model: GainNetworks, meta: dict, camera: PinholeCamera,
                 kinematics: PumaKinematics, period_s: float, num_points: int,
                 ood_margin: float = OOD_MARGIN, source: str = "<in memory>",
                 on_out_of_distribution: str = "continue", teacher_law=None) -> None:
        if model.form != CHAPTER_FORM:
            raise CheckpointError(f"{source}: form {model.form!r} is not the chapter network")
        if int(meta["num_points"]) != int(num_points):
            raise CheckpointError(f"{source}: trained on {meta['num_points']} features, but the "
                                  f"task has {num_points}")
        if abs(float(meta["period_s"]) - float(period_s)) > 1e-9:
            raise CheckpointError(f"{source}: trained at a control period of "
                                  f"{meta['period_s']} s, the task runs at {period_s} s")
        if on_out_of_distribution not in OOD_POLICIES:
            raise ValueError(f"on_out_of_distribution {on_out_of_distribution!r}: expected one "
                             f"of {list(OOD_POLICIES)}")
        if on_out_of_distribution == "teacher" and teacher_law is None:
            raise ValueError("on_out_of_distribution 'teacher' needs the analytic teacher law")
        self.model = model.eval()
        self.net = NumpyGain(model.nets["dq"])
        self.meta, self.teacher = meta, meta["teacher"]
        self.camera, self.kin = camera, kinematics
        self.period_s, self.N = float(period_s), int(num_points)
        self.ood_margin = float(ood_margin)
        self.on_ood, self.teacher_law = on_out_of_distribution, teacher_law
        lo, hi = meta["ood_range"]["dq"][:2]
        self._box = (np.asarray(lo, float), np.asarray(hi, float))

    def memory_size(self) -> int:
        return 0 if self.teacher_law is None else self.teacher_law.memory_size()

    def initial_memory(self) -> np.ndarray:
        return np.zeros(self.memory_size()) if self.teacher_law is None else \
            self.teacher_law.initial_memory()

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        record_visibility(diag, obs)
        if not np.all(obs.visible):
            add_fault(diag, Fault.TARGET_LOST)
            return Command(qdot=np.zeros(6), memory=memory, diagnostics=diag)
        norm = self.camera.to_normalized_unchecked
        x = chapter_inputs(obs.qdot_prev * self.period_s, norm(obs.uv), norm(obs.uv_desired),
                           obs.q)[0]
        diag[DIAG_INDEX["ood_score"]] = box_excess(x, *self._box)
        cmd = apply_ood_policy(diag, self.on_ood, self.ood_margin, self.teacher_law, obs,
                               memory, stop_memory=memory)
        if cmd is not None:
            return cmd
        qdot = self.net(x)[:, 0] / self.period_s
        qdot, clamped = limit_joint_rates(obs.q, qdot, self.kin.joint_limits, self.period_s,
                                          velocity_limits=VELOCITY_LIMITS)
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return Command(qdot=finite_or_zero(qdot, diag), memory=memory, diagnostics=diag)
