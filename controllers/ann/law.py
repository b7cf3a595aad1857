"""`AnnLaw`: the neural servo (chapter Fig. 7) as a ServoLaw: gain networks in place of the
inverse Jacobians.

In the chapter's Fig. 7 the epipolar block (feature extraction, F, the epipolar errors)
feeds the controller, and what the network replaces is the inverse Jacobians (L^+ and
J_C^-1). This law is exactly that: the command is linear in the analytically computed task
error, and the networks (controllers.ann.network) learn only the smooth gain maps:

    joint   q (sin, cos of q2..q5)        -> J_C(q2..q5, q6 = 0)^-1 (6 x 6)   DLS inverse, as the
                                             teacher; the wrist roll q6 is the exact factor
                                             wrist_roll_map (older checkpoints: q2..q6 learned)
    image   s (2N), 1/Z (N), mask (N)     -> L^+ diag(fx, fy)   (6 x 2N)  IBVS, visible subset
    trans   s (2N), 1/Z (N)               -> L_v^+ diag(fx, fy) (3 x 2N)  RIVES phase 2
    xy      s (2N), 1/Z (N), mask (N)     -> L_xy^+ diag(fx, fy) (4 x 2N) partitioned IBVS
    point   x, y, Z of the reference mark -> L_v^-1 (3 x 3)     2 1/2-D

Any law can teach (controllers.ann.teachers): the networks are the maps its class declares
(`inverse_maps`), and the rest of the command is the teacher's own code, run once on its own
instance with the networks in place of its inverse maps:

Analytic (as in the chapter's Fig. 7): feature extraction, the fundamental matrix Fn, the
feature error e = s - s* (normalized), the epipolar errors, RIVES's phase switch and memory
(RivesLaw's own logic, run once), the gains, and the joint-limit shaping (limit_joint_rates).
What is analytic in each phase of the command:

    law / phase          camera twist V_C                     analytic                 learned
    IBVS                 -gain M_img e                        e                        M_img, M_J
    RIVES 1 (rotation)   (0, -gain e1)                        all of V_C: e1 = L_e^+ e, M_J only
                                                              the least-squares solve
                                                              of the epipolar rows
    RIVES 2 (transl.)    -gain (beta M_tr e, e1)              the rotation e1 (as 1)   M_tr, M_J
    RIVES 3 (IBVS)       -gain M_img e                        e                        M_img, M_J
    PBVS                 -gain (c*t_c in C, theta u)          all of V_C (PnP pose)    M_J only
    2 1/2-D              (-gain M_pt (e_t - L_w theta u),     theta u, e_t, L_w        M_pt, M_J
                          -gain theta u)
    partitioned          xy: -M_xy (gain e + L_z V_z),        V_z, e, L_z              M_xy, M_J
                         z: V_z = (v_z, w_z) of its features
    joint change         qdot = M_J(q2..q5) G(q6)^-1 V_C,     G(q6)^-1 (a frame change M_J
                         then limit_joint_rates               about the tool axis),
                                                              the shaping

So in RIVES phase 1 the command is exactly the analytic V_C = (0, -gain L_e^+ e) and only
the joint map M_J stands in for J_C^-1; e1 (a pseudo-inverse of the epipolar rows L_e,
controllers.epipolar_task.rotation_error) is also RivesLaw's switch test ||e1|| <
switch_threshold. The law never forms L or an inverse of J_C or L; it does form L_e^+ e, and
with newton_steps > 0 the forward J_C (one Newton refinement of M_J per step).

Missing marks (partial visibility): their entries of s, 1/Z and e are zeroed and the mask
input says which; `image` is trained with random mark drop-out on the analytic pinv of the
visible rows, so the law servoes on 3 or more visible marks (fewer: TARGET_LOST).

Out of distribution: diagnostics["ood_score"] is the largest excess of any network input
beyond its training box [min, max] (the checkpoint's ood_range), in units of that input's
training span (max - min): 0 inside the box. A frame whose score exceeds `ood_margin`
(default OOD_MARGIN = 5 % of the span) raises Fault.OUT_OF_DISTRIBUTION, and
`on_out_of_distribution` says what the law does then: "continue" (the network's command),
"teacher" (the analytic teacher law's command for that frame, from the same memory) or
"stop" (zero command and Fault.OUT_OF_DISTRIBUTION_STOP: the loops end the run with status
out_of_distribution). q1 is no network's input (J_C in the camera frame does not depend on
it), so it never leaves a box.

Training (experiments.training.train) needs no DAgger: every label is an analytic function
of the network's own input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from common.jit import njit
from controllers.ann.checkpoint import load_checkpoint
from controllers.ann.errors import CheckpointError
from controllers.ann.inputs import (
    WristRollMap,
    image_input,
    joint_input,
    matmul_6x6,
    roll_adjoint,
    trans_input,
)
from controllers.ann.network import GainNetworks, NumpyGain
from controllers.ann.ood import OOD_MARGIN, OOD_POLICIES, apply_ood_policy, box_excess
from controllers.ann.teacher_params import resolve_teacher_params
from controllers.ann.teachers import TEACHER_NETS, TEACHERS
from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    finite_or_zero,
    needs_pose_error,
    record_visibility,
)
from controllers.joint_mapping import limit_joint_rates
from controllers.rives import RivesLaw
from models.kinematics import PumaKinematics
from models.puma560 import VELOCITY_LIMITS
from vision.camera import PinholeCamera


class LearnedRivesLaw(RivesLaw):
    """RivesLaw with the gain networks in place of its inverse maps: the phase logic,
    memory, switch test and spurious-equilibrium recovery are RivesLaw's own and run once."""

    def __init__(self, law: AnnLaw, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._law = law

    def final_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        return self._law.ibvs_twist(obs, diag)

    def translation_gradient(self, obs, uv, uv_d, Z, diag) -> np.ndarray:
        return self._law.translation_gradient(obs, diag)

    def final_epipolar_valid(self, valid: bool, estimated_valid: bool) -> float:
        """Phase 3 is AnnLaw.ibvs_twist, which reports the estimate's own validity."""
        return float(estimated_valid)


MAX_NEWTON_STEPS = 3  # controller.ann.newton_steps's bound


class AnnLaw:
    """The gain networks in the loop (implements ServoLaw); see the module docstring.

    teacher "ibvs": no memory. teacher "rives": RivesLaw's phase memory and switch logic.
    teacher "pbvs", "ibvs2half", "partitioned": `teacher_law` is required, the analytic law of
    that name built for the task (simulation.build.make_law: PBVS's marks and desired pose,
    2 1/2-D's desired depths); its own twist runs with the networks in its inverse maps (and
    its memory: PBVS's previous pose). kinematics: joint limits, and the forward J_C for
    newton_steps > 0 (never L or an inverse).
    """

    name = "ann"

    def __init__(self, model: GainNetworks, meta: dict, camera: PinholeCamera,
                 kinematics: PumaKinematics,
                 period_s: float, num_points: int, ood_margin: float = OOD_MARGIN,
                 num_threads: int = 1, Z_desired: np.ndarray | None = None,
                 source: str = "<in memory>", scenario_params: dict | None = None,
                 on_out_of_distribution: str = "continue", teacher_law=None,
                 newton_steps: int = 0) -> None:
        # The scenario wins: its controller.<teacher> section, compared with the recorded one.
        tp, self.parameter_notes = resolve_teacher_params(meta, scenario_params, source)
        self.teacher_params = tp
        if int(meta["num_points"]) != int(num_points):
            raise CheckpointError(f"{source}: trained on {meta['num_points']} features, but the "
                                  f"task has {num_points}")
        if abs(float(meta["period_s"]) - float(period_s)) > 1e-9:
            raise CheckpointError(f"{source}: trained at a control period of "
                                  f"{meta['period_s']} s, the task runs at {period_s} s "
                                  f"(dq = qdot T would not match)")
        if not (np.isfinite(ood_margin) and ood_margin >= 0):
            raise ValueError(f"ood_margin must be finite and >= 0, got {ood_margin}")
        if on_out_of_distribution not in OOD_POLICIES:
            raise ValueError(f"on_out_of_distribution {on_out_of_distribution!r}: expected one "
                             f"of {list(OOD_POLICIES)}")
        if on_out_of_distribution == "teacher" and teacher_law is None:
            raise ValueError("on_out_of_distribution 'teacher' needs the analytic teacher law")
        self.model = model.eval()
        # One sample per frame: the numpy forward pass (the same float32 arithmetic).
        self.gains = {k: NumpyGain(n) if n.activation == "tanh" else
                      (lambda x, k=k: self.model.gain(k, x)[0]) for k, n in model.nets.items()}
        self.meta = meta
        self.teacher = meta["teacher"]
        self.camera, self.kin = camera, kinematics
        self.period_s = float(period_s)
        self.N = int(num_points)
        if not 0 <= int(newton_steps) <= MAX_NEWTON_STEPS:
            raise ValueError(f"newton_steps must be in [0, {MAX_NEWTON_STEPS}], got "
                             f"{newton_steps}")
        self.newton_steps = int(newton_steps)
        self.ood_margin = float(ood_margin)
        self.on_ood = on_out_of_distribution
        self.teacher_law = teacher_law
        torch.set_num_threads(int(num_threads))
        self.gain = float(tp.get("gain", 4.0))
        self.beta = float(tp.get("translation_gain", 1.5))
        if self.teacher not in TEACHERS:
            raise CheckpointError(f"{source}: teacher {self.teacher!r} is not one of "
                                  f"{TEACHERS}")
        missing = sorted(TEACHER_NETS[self.teacher] - set(model.nets))
        if missing:
            raise CheckpointError(f"{source}: a {self.teacher}-taught model needs the "
                                  f"network(s) {missing}")
        self.inner = None  # the analytic teacher whose twist runs with the networks' maps
        if self.teacher in ("pbvs", "ibvs2half", "partitioned"):
            if teacher_law is None or getattr(teacher_law, "name", None) != self.teacher:
                got = None if teacher_law is None else getattr(teacher_law, "name", "?")
                raise ValueError(f"{source}: a {self.teacher}-taught network runs its "
                                 f"teacher's own twist: pass the task's analytic "
                                 f"{self.teacher} law as teacher_law (got {got!r})")
            self.inner = teacher_law
        self.rives = None
        if self.teacher == "rives":
            if "trans" not in model.nets:
                raise CheckpointError(f"{source}: a RIVES-taught model needs the trans "
                                      f"network")
            kw = {k: tp[k] for k in ("variant", "switch_threshold", "translation_gain",
                                     "final_px") if k in tp}
            if kw.get("variant", "vision") != "vision":
                raise CheckpointError(f"{source}: only the vision-only RIVES variant is learned")
            self.rives = LearnedRivesLaw(self, camera, None, np.ones(self.N) if Z_desired is
                                         None else Z_desired, period_s, gain=self.gain, **kw)
        # joint network on q2..q5 (8 inputs): the wrist roll q6 is the exact factor
        # wrist_roll_map (X_FC from forward kinematics once); on q2..q6 (10): learned too
        self.roll_analytic = model.nets["joint"].n_in == 8
        if self.roll_analytic:
            q = np.zeros(6)
            self._X_FC = np.linalg.inv(kinematics.X_WF(q)) @ kinematics.X_WC(q)
            self._roll = WristRollMap(self._X_FC)
        rng = meta.get("ood_range", {})
        self._ood = {k: (np.asarray(v[0], float), np.asarray(v[1], float))
                     for k, v in rng.items()}

    @classmethod
    def from_checkpoint(cls, path: Path | str, camera: PinholeCamera,
                        kinematics: PumaKinematics, period_s: float, num_points: int,
                        ood_margin: float = OOD_MARGIN, num_threads: int = 1,
                        scenario_params: dict[str, dict] | None = None,
                        on_out_of_distribution: str = "continue",
                        teacher_law=None, **kw) -> AnnLaw:
        """The law of a checkpoint file (controllers.ann.checkpoint.load_checkpoint): an AnnLaw
        for the factored gain networks, a ChapterLaw (controllers.ann.chapter) for the
        chapter's network.

        scenario_params: the scenario's controller sections by teacher name ({"ibvs": {...},
        "rives": {...}}); the one of the checkpoint's teacher is resolved against its
        recorded parameters (controllers.ann.teacher_params). None: the recorded ones."""
        model, meta = load_checkpoint(path, num_points=num_points)
        params = None if scenario_params is None else scenario_params.get(meta["teacher"])
        return law_from_model(model, meta, camera, kinematics, period_s, num_points,
                              ood_margin=ood_margin, num_threads=num_threads,
                              source=f"checkpoint {path}", scenario_params=params,
                              on_out_of_distribution=on_out_of_distribution,
                              teacher_law=teacher_law, **kw)

    @property
    def needs_fundamental(self) -> bool:
        """The RIVES-taught law reads F (RivesLaw's phases); the others do not."""
        return self.rives is not None

    def reads_fundamental(self, memory: np.ndarray) -> bool:
        """Whether the next frame reads F: RivesLaw's phases 1-2 (its phase 3 only records
        it: complete_deferred_epipolar); every frame when an out-of-distribution frame may
        run the analytic teacher instead (on_out_of_distribution "teacher")."""
        if self.rives is None:
            return False
        return self.on_ood == "teacher" or self.rives.reads_fundamental(memory)

    def complete_deferred_epipolar(self, *logs: np.ndarray) -> None:
        """RivesLaw.complete_deferred_epipolar, for the RIVES-taught law (the others never
        defer F)."""
        if self.rives is not None:
            self.rives.complete_deferred_epipolar(*logs)

    @property
    def needs_pose_error(self) -> bool:
        """Only a PBVS teacher run on the ground-truth pose reads the simulator's pose error
        (its twist is the teacher's own); the learned RIVES law is the vision-only variant."""
        return self.inner is not None and needs_pose_error(self.inner)

    @property
    def phase_logic(self) -> str | None:
        """"rives" when the law runs RivesLaw's phases and memory (its runs get RIVES's
        phase metrics and figures), else None."""
        return None if self.rives is None else "rives"

    def _memory_owner(self):
        return self.rives if self.rives is not None else self.inner

    def memory_size(self) -> int:
        owner = self._memory_owner()
        return 0 if owner is None else owner.memory_size()

    def initial_memory(self) -> np.ndarray:
        owner = self._memory_owner()
        return np.zeros(0) if owner is None else owner.initial_memory()

    def _ood_score(self, name: str, x: np.ndarray) -> float:
        """box_excess of network `name`'s input x (0 inside its training box)."""
        if name not in self._ood:
            return 0.0
        return box_excess(x, *self._ood[name])

    def _gain(self, name: str, x: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """Network `name`'s map at input x, its OOD score recorded in diag."""
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score(name, x))
        return self.gains[name](x)

    def xy_map(self, obs: Observation, diag: np.ndarray) -> np.ndarray:
        """Partitioned IBVS's L_xy^+ on the visible marks' pixel rows (4, 2M), from the `xy`
        network (which maps normalized errors: its columns divided by fx, fy)."""
        m = np.asarray(obs.visible, bool)
        xy = self.camera.to_normalized_unchecked(obs.uv)
        x = image_input(xy, obs.Z, m, bool(np.all(m)))
        D = np.tile([self.camera.fx, self.camera.fy], self.N)
        return (self._gain("xy", x, diag) / D)[:, np.repeat(m, 2)]

    def point_map(self, x: float, y: float, Z: float, diag: np.ndarray) -> np.ndarray:
        """2 1/2-D's L_v^-1 (3, 3) of the reference mark at normalized (x, y), depth Z m, from
        the `point` network."""
        return self._gain("point", np.array([x, y, Z]), diag)

    def image_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """-gain M_img e on the visible marks (None below 3 marks: TARGET_LOST)."""
        m = np.asarray(obs.visible, bool)
        n_vis = int(np.count_nonzero(m))
        if n_vis < 3:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        norm = self.camera.to_normalized_unchecked
        xy, xyd = norm(obs.uv), norm(obs.uv_desired)
        full = n_vis == self.N
        x = image_input(xy, obs.Z, m, full)
        e = (xy - xyd).reshape(-1) if full else np.where(m[:, None], xy - xyd, 0.0).reshape(-1)
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("image", x))
        return -self.gain * (self.gains["image"](x) @ e)

    def ibvs_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """The IBVS law (and RIVES's phase 3): diagnostics as IbvsLaw.twist, then
        image_twist."""
        record_visibility(diag, obs)
        diag[DIAG_INDEX["epipolar_valid"]] = float(obs.epipolar_valid)
        return self.image_twist(obs, diag)

    def translation_gradient(self, obs: Observation, diag: np.ndarray) -> np.ndarray:
        """RIVES phase 2's L_v^+ e (3,) from the `trans` gain on all N marks."""
        norm = self.camera.to_normalized_unchecked
        xy, xyd = norm(obs.uv), norm(obs.uv_desired)
        xt = trans_input(xy, obs.Z)
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("trans", xt))
        return self.gains["trans"](xt) @ (xy - xyd).reshape(-1)

    def twist(self, obs: Observation, memory: np.ndarray, diag: np.ndarray):
        """(V_C (6,) or None, new memory): IBVS, or RIVES's own phase logic and memory with
        the networks in place of its inverse maps (LearnedRivesLaw); PBVS, 2 1/2-D and
        partitioned IBVS: the teacher's own twist with the networks' maps."""
        if self.rives is not None:
            return self.rives.camera_twist(obs, memory, diag)
        if self.teacher == "pbvs":  # V_C is all analytic: only J_C^-1 is learned
            return self.inner.twist(obs, memory, diag)
        if self.teacher == "ibvs2half":
            return self.inner.twist(obs, diag, point_map=lambda x, y, Z: self.point_map(
                x, y, Z, diag)), memory
        if self.teacher == "partitioned":
            return self.inner.twist(obs, diag, xy_map=lambda o: self.xy_map(o, diag)), memory
        return self.ibvs_twist(obs, diag), memory

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V, mem = self.twist(obs, memory, diag)
        if V is None:
            return Command(qdot=np.zeros(6), memory=mem, diagnostics=diag)
        q = obs.q
        xq = joint_input(q, self.roll_analytic)
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("joint", xq))
        cmd = apply_ood_policy(diag, self.on_ood, self.ood_margin, self.teacher_law, obs,
                               memory, stop_memory=mem)
        if cmd is not None:
            return cmd
        J = self.kin.J_C(q) if self.newton_steps else _NO_JACOBIAN
        roll = self._roll if self.roll_analytic else _NO_ROLL
        qdot = gain_joint_rates(self.gains["joint"](xq), roll.A_CF, roll.A_FC,
                                float(q[5]) if self.roll_analytic else 0.0,
                                np.asarray(V, dtype=float), J, self.newton_steps)
        qdot, clamped = limit_joint_rates(obs.q, qdot, self.kin.joint_limits, self.period_s,
                                          velocity_limits=VELOCITY_LIMITS)
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return Command(qdot=finite_or_zero(qdot, diag), memory=mem, diagnostics=diag)


_NO_JACOBIAN = np.zeros((6, 6))  # (newton_steps 0: not read)
_NO_JACOBIAN.setflags(write=False)
_NO_ROLL = WristRollMap(np.eye(4))  # the identity at q6 = 0: a learned wrist roll


@njit
def gain_joint_rates(M: np.ndarray, A_CF: np.ndarray, A_FC: np.ndarray, q6: float,
                     V: np.ndarray, J: np.ndarray, newton_steps: int) -> np.ndarray:
    """The network's joint change: with N = M G (the joint net's map M (6, 6) times the
    wrist roll factor G = roll_adjoint(A_CF, A_FC, q6), G^-1 of controllers.ann.inputs'
    WristRollMap; A_CF = A_FC = I, q6 = 0 for a network that learned the roll), qdot = N V,
    then `newton_steps` times qdot <- qdot + N (V - J qdot) with the forward camera Jacobian
    J (6, 6) (no inverse); V (6,) the camera twist, qdot (6,) rad/s."""
    N = matmul_6x6(M, roll_adjoint(A_CF, A_FC, q6))
    qdot = np.empty(6)
    for r in range(6):
        acc = 0.0
        for k in range(6):
            acc += N[r, k] * V[k]
        qdot[r] = acc
    res = np.empty(6)
    for _ in range(newton_steps):
        for r in range(6):
            acc = V[r]
            for k in range(6):
                acc -= J[r, k] * qdot[k]
            res[r] = acc
        for r in range(6):
            acc = qdot[r]
            for k in range(6):
                acc += N[r, k] * res[k]
            qdot[r] = acc
    return qdot


def law_from_model(model: GainNetworks, meta: dict, camera: PinholeCamera,
                   kinematics: PumaKinematics, period_s: float, num_points: int,
                   num_threads: int = 1, **kw):
    """AnnLaw (form factored) or ChapterLaw (form chapter) of loaded networks; kw: ood_margin,
    source, on_out_of_distribution, teacher_law, newton_steps (AnnLaw only)."""
    from controllers.ann.network import CHAPTER_FORM

    if model.form == CHAPTER_FORM:
        from controllers.ann.chapter import ChapterLaw

        kw.pop("scenario_params", None)  # the chapter's network has no teacher gains to apply
        kw.pop("newton_steps", None)
        return ChapterLaw(model, meta, camera, kinematics, period_s, num_points, **kw)
    return AnnLaw(model, meta, camera, kinematics, period_s, num_points,
                  num_threads=num_threads, **kw)
