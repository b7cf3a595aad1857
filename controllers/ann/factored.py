"""The factored neural servo: small networks for the inverse Jacobians (chapter Fig. 7).

In the chapter's Fig. 7 the epipolar block (feature extraction, F, the epipolar errors)
feeds the controller, and what the network replaces is the inverse Jacobians (L^+ and
J_C^-1). This module builds exactly that: the command is linear in the analytically computed
task error, and the networks learn only the smooth gain maps.

Learned (one four-layer MLP each, `GainNet`):

    joint   q (6)                         -> J_C(q)^-1 (6 x 6)   DLS inverse, as the teacher
    image   s (2N), 1/Z (N), mask (N)     -> L^+ diag(fx, fy)   (6 x 2N)  IBVS, visible subset
    trans   s (2N), 1/Z (N)               -> L_v^+ diag(fx, fy) (3 x 2N)  RIVES phase 2 (RIVES only)
    epi     Fn (9), x (2N)                -> L_e^+ (3 x N)   RIVES phases 1-2 (RIVES only);
                                             odd in Fn by construction (the law is invariant to
                                             F's sign: e and L_e both flip)

Analytic (as in the chapter's Fig. 7): feature extraction, the fundamental matrix Fn, the
feature error e = s - s* (normalized), the epipolar errors e_i = x_i^T Fn x_i, RIVES's phase
switch and memory (RivesLaw's own logic, which evaluates ||L_e^+ e|| for the switch test and,
in the rare spurious-equilibrium recovery, its own rotation), the gains, and the joint-limit
shaping (limit_joint_rates). The commands:

    IBVS, RIVES phase 3   V_C = -gain M_img e
    RIVES phase 1         V_C = (0, -gain M_epi e_epi)
    RIVES phase 2         V_C = -gain (beta M_tr e, M_epi e_epi)
    joint change          qdot = M_J(q) V_C, then limit_joint_rates

Missing marks (partial visibility): their entries of s, 1/Z and e are zeroed and the mask
input says which; `image` is trained with random mark drop-out on the analytic pinv of the
visible rows (pinv of L with zeroed rows = pinv of the visible subset, padded with zeros).

Training needs no DAgger: every label is an analytic function of the network's own input,
so the samples are states (from teacher rollouts, with jitter) and joint postures (cheap
uniform samples in the joint box).
"""


import copy
import dataclasses
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    finite_or_zero,
)
from controllers.joint_mapping import limit_joint_rates
from controllers.rives import (
    MEM,
    MIN_EPIPOLAR_POINTS,
    RivesLaw,
    normalized_fundamental,
    rotation_error,
)
from models.kinematics import PumaKinematics, damped_pinv, dls_damping
from models.puma560 import VELOCITY_LIMITS

ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "gelu": nn.GELU}
NET_NAMES = ("joint", "image", "trans", "epi")


# ----------------------------------------------------------------------------- inputs
def joint_inputs(q: np.ndarray) -> np.ndarray:
    """(B, 10): [sin q2..q6, cos q2..q6]. J_C expressed in the camera frame does not depend on
    q1 (a base rotation moves the whole arm rigidly; tested), and its entries are polynomials
    in the sines and cosines of the others."""
    q = np.atleast_2d(np.asarray(q, float))
    return np.concatenate([np.sin(q[:, 1:]), np.cos(q[:, 1:])], axis=1)


def image_inputs(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(B, 4N): [s (2N, zero where hidden), 1/Z (N, zero where hidden), mask (N)]."""
    xy = np.asarray(xy, float).reshape(len(xy), -1, 2)
    m = np.asarray(visible, bool).reshape(len(xy), -1)
    Z = np.asarray(Z, float).reshape(m.shape)
    s = np.where(m[..., None], xy, 0.0).reshape(len(xy), -1)
    iz = np.where(m, 1.0 / np.where(m, Z, 1.0), 0.0)
    return np.concatenate([s, iz, m.astype(float)], axis=1)


def trans_inputs(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(B, 3N): [s (2N), 1/Z (N)] (all marks visible)."""
    xy = np.asarray(xy, float).reshape(len(xy), -1)
    return np.concatenate([xy, 1.0 / np.asarray(Z, float).reshape(len(xy), -1)], axis=1)


def epi_inputs(Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(B, 9 + 2N): [Fn (unit Frobenius norm, row-major), s (2N)]."""
    Fn = np.asarray(Fn, float).reshape(len(Fn), 9)
    return np.concatenate([Fn, np.asarray(xy, float).reshape(len(Fn), -1)], axis=1)


# ----------------------------------------------------------------------------- labels
def image_gain_labels(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray, fx: float,
                      fy: float, translation_only: bool = False) -> np.ndarray:
    """pinv(L_px) diag(fx, fy, ...) (B, 6 or 3, 2N): IBVS's map from the normalized error of
    the visible marks to the camera twist (L_px = the pixel interaction matrix at depths Z);
    translation_only: pinv of its translational block L_v (RIVES phase 2). Hidden marks get
    zero rows in L, hence zero columns in the result."""
    xy = np.asarray(xy, float).reshape(len(xy), -1, 2)
    B, N = xy.shape[:2]
    m = np.asarray(visible, bool).reshape(B, N)
    Zs = np.where(m, np.asarray(Z, float).reshape(B, N), 1.0)
    x, y, iz = xy[..., 0], xy[..., 1], 1.0 / Zs
    zero = np.zeros_like(x)
    ru = np.stack([-iz, zero, x * iz, x * y, -(1.0 + x * x), y], -1)
    rv = np.stack([zero, -iz, y * iz, 1.0 + y * y, -x * y, -x], -1)
    D = np.tile([fx, fy], N)
    L = np.stack([ru, rv], -2).reshape(B, 2 * N, 6) * D[None, :, None]
    L = L * np.repeat(m, 2, axis=1)[:, :, None]
    if translation_only:
        L = L[:, :, :3]
    return np.linalg.pinv(L) * D[None, None, :]


def epipolar_rows(Fn: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched controllers.rives.epipolar_errors / rotational_rows ("exact"):
    e (B, N), L_e (B, N, 3)."""
    Fn = np.asarray(Fn, float).reshape(-1, 3, 3)
    xy = np.asarray(xy, float).reshape(len(Fn), -1, 2)
    xh = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], -1)
    lines = np.einsum("bij,bnj->bni", Fn, xh)
    e = np.einsum("bni,bni->bn", xh, lines)
    x, y = xy[..., 0], xy[..., 1]
    Lw_u = np.stack([x * y, -(1.0 + x * x), y], -1)
    Lw_v = np.stack([1.0 + y * y, -x * y, -x], -1)
    L = lines[..., :1] * Lw_u + lines[..., 1:2] * Lw_v
    L = L + e[..., None] * np.stack([y, -x, np.zeros_like(x)], -1)
    return e, L


def epi_gain_labels(Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """pinv(L_e) (B, 3, N): RIVES's map from the epipolar errors to phi1 = L_e^+ e."""
    return np.linalg.pinv(epipolar_rows(Fn, xy)[1])


def joint_gain_labels(kin: PumaKinematics, q: np.ndarray, sigma_threshold: float,
                      max_damping: float) -> np.ndarray:
    """The teacher's DLS inverse of J_C(q) (B, 6, 6) (controllers.joint_mapping)."""
    out = np.empty((len(q), 6, 6))
    for i, qi in enumerate(np.asarray(q, float)):
        J = kin.J_C(qi)
        s = np.linalg.svd(J, compute_uv=False)
        out[i] = damped_pinv(J, dls_damping(float(s[-1]), sigma_threshold, max_damping))
    return out


# ----------------------------------------------------------------------------- networks
class GainNet(nn.Module):
    """MLP n_in -> hidden... -> rows*cols, a gain matrix M(x) = out_mean + out_scale * net(z).

    z = (x - in_mean) / in_std. odd_inputs (indices): M(x) is made odd in those inputs,
    M = (net(z) - net(z with those entries negated)) / 2 (their in_mean must be 0; out_mean
    is not used then).
    """

    def __init__(self, n_in: int, rows: int, cols: int, hidden=(128, 128),
                 activation: str = "tanh", odd_inputs: list[int] | None = None) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}: expected one of {list(ACTIVATIONS)}")
        self.n_in, self.rows, self.cols = int(n_in), int(rows), int(cols)
        self.hidden = [int(h) for h in hidden]
        self.activation = activation
        self.odd_inputs = [int(i) for i in (odd_inputs or [])]
        layers: list[nn.Module] = []
        w = self.n_in
        for h in self.hidden:
            layers += [nn.Linear(w, h), ACTIVATIONS[activation]()]
            w = h
        layers.append(nn.Linear(w, self.rows * self.cols))
        self.mlp = nn.Sequential(*layers)
        n_out = self.rows * self.cols
        self.register_buffer("in_mean", torch.zeros(self.n_in))
        self.register_buffer("in_std", torch.ones(self.n_in))
        self.register_buffer("out_mean", torch.zeros(n_out))
        self.register_buffer("out_scale", torch.ones(n_out))
        sign = torch.ones(self.n_in)
        sign[self.odd_inputs] = -1.0
        self.register_buffer("odd_sign", sign)

    def config(self) -> dict:
        return {"n_in": self.n_in, "rows": self.rows, "cols": self.cols,
                "hidden": list(self.hidden), "activation": self.activation,
                "odd_inputs": list(self.odd_inputs)}

    def normalized(self, z: torch.Tensor) -> torch.Tensor:
        """Output in training units (B, rows*cols)."""
        if self.odd_inputs:
            return 0.5 * (self.mlp(z) - self.mlp(z * self.odd_sign))
        return self.mlp(z)

    def zscore(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.in_mean) / self.in_std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """M(x) (B, rows, cols) in the label's units."""
        h = self.normalized(self.zscore(x))
        mean = 0.0 if self.odd_inputs else self.out_mean
        return (mean + self.out_scale * h).view(-1, self.rows, self.cols)

    def fit_normalization(self, x: np.ndarray, y: np.ndarray) -> None:
        mean, std = x.mean(0), x.std(0)
        std = np.where(std > 1e-8, std, 1.0)
        if self.odd_inputs:
            idx = self.odd_inputs
            mean[idx] = 0.0
            std[idx] = np.sqrt(np.mean(x[:, idx] ** 2, axis=0)) + 1e-12
        y = y.reshape(len(y), -1)
        om = np.zeros(y.shape[1]) if self.odd_inputs else y.mean(0)
        os_ = np.sqrt(np.mean((y - om) ** 2, axis=0))
        os_ = np.where(os_ > 1e-12, os_, 1.0)
        dt = self.in_mean.dtype
        for buf, val in ((self.in_mean, mean), (self.in_std, std), (self.out_mean, om),
                         (self.out_scale, os_)):
            buf.copy_(torch.as_tensor(val, dtype=dt))


class FactoredModel(nn.Module):
    """The container of the gain networks (a ModuleDict, only those the teacher needs)."""

    form = "factored"

    def __init__(self, configs: dict[str, dict]) -> None:
        super().__init__()
        unknown = set(configs) - set(NET_NAMES)
        if unknown or "joint" not in configs or "image" not in configs:
            raise ValueError(f"factored model: networks {sorted(configs)}, expected joint and "
                             f"image (and trans, epi for RIVES)")
        self.nets = nn.ModuleDict({k: GainNet(**v) for k, v in configs.items()})

    def config(self) -> dict:
        return {"form": "factored", "nets": {k: n.config() for k, n in self.nets.items()}}

    @property
    def in_mean(self) -> torch.Tensor:  # dtype probe, as AnnNetwork.in_mean
        return self.nets["joint"].in_mean

    def gain(self, name: str, x: np.ndarray) -> np.ndarray:
        net = self.nets[name]
        with torch.inference_mode():
            return net(torch.as_tensor(np.atleast_2d(x), dtype=net.in_mean.dtype)).numpy().astype(
                float)


# ----------------------------------------------------------------------------- the laws
class FactoredAnnLaw:
    """The factored network in the loop (implements ServoLaw); see the module docstring.

    teacher "ibvs": no memory. teacher "rives": RivesLaw's phase memory and switch logic.
    kinematics: joint limits only (the law never forms J_C or L).
    """

    name = "ann"

    def __init__(self, model: FactoredModel, meta: dict, camera, kinematics: PumaKinematics,
                 period_s: float, num_points: int, ood_threshold: float = 6.0,
                 num_threads: int = 1, Z_desired: np.ndarray | None = None,
                 source: str = "<in memory>") -> None:
        from controllers.ann.checkpoint import CheckpointError

        if int(meta["num_points"]) != int(num_points):
            raise CheckpointError(f"{source}: trained on {meta['num_points']} features, but the "
                                  f"task has {num_points}")
        if abs(float(meta["period_s"]) - float(period_s)) > 1e-9:
            raise CheckpointError(f"{source}: trained at a control period of "
                                  f"{meta['period_s']} s, the task runs at {period_s} s")
        if not (np.isfinite(ood_threshold) and ood_threshold > 0):
            raise ValueError(f"ood_threshold must be > 0, got {ood_threshold}")
        self.model = model.eval()
        self.meta = meta
        self.form = "factored"
        self.layout = meta.get("input_layout")
        self.teacher = meta["teacher"]
        self.camera, self.kin = camera, kinematics
        self.period_s = float(period_s)
        self.N = int(num_points)
        self.ood_threshold = float(ood_threshold)
        torch.set_num_threads(int(num_threads))
        tp = meta.get("teacher_params", {})
        self.gain = float(tp.get("gain", 4.0))
        self.beta = float(tp.get("translation_gain", 1.5))
        self.depth_scale = float(tp.get("depth_scale", 1.0))
        self.rives = None
        if self.teacher == "rives":
            if "trans" not in model.nets:
                raise CheckpointError(f"{source}: a RIVES-taught factored model needs the trans "
                                      f"network")
            kw = {k: tp[k] for k in ("variant", "switch_threshold", "translation_gain",
                                     "final_px") if k in tp}
            if kw.get("variant", "vision") != "vision":
                raise CheckpointError(f"{source}: only the vision-only RIVES variant is learned")
            self.rives = RivesLaw(camera, None, np.ones(self.N) if Z_desired is None
                                  else Z_desired, period_s, gain=self.gain,
                                  depth_scale=self.depth_scale, **kw)
        rng = meta.get("ood_range", {})
        self._ood = {k: (np.asarray(v[0], float), np.asarray(v[1], float),
                         np.asarray(v[2], float), np.asarray(v[3], float))
                     for k, v in rng.items()}

    def memory_size(self) -> int:
        return 0 if self.rives is None else self.rives.memory_size()

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0) if self.rives is None else self.rives.initial_memory()

    def _ood_score(self, name: str, x: np.ndarray) -> float:
        if name not in self._ood:
            return 0.0
        lo, hi, mean, std = self._ood[name]
        z = np.abs((x - mean) / std)
        return float(np.max(np.where((x < lo) | (x > hi), z, 0.0)))

    def image_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """-gain M_img e on the visible marks (None below 3 marks: TARGET_LOST)."""
        m = np.asarray(obs.visible, bool)
        if np.count_nonzero(m) < 3:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        xy = self.camera.to_normalized(obs.uv)
        xyd = self.camera.to_normalized(obs.uv_desired)
        x = image_inputs(xy[None], self.depth_scale * obs.Z[None], m[None])
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("image", x[0]))
        e = np.where(m[:, None], xy - xyd, 0.0).reshape(-1)
        return -self.gain * (self.model.gain("image", x)[0] @ e)

    def _epi_phi(self, Fn: np.ndarray, xy: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """The rotational task error e1 = L_e^+ e (3,): analytic (the epipolar block's output,
        controllers.rives.rotation_error, as the teacher computes it) unless the checkpoint
        has the learned `epi` gain (a measured trial: docs/ann.md)."""
        if "epi" not in self.model.nets:
            return rotation_error(Fn, xy, self.rives.rows)[0]
        x = epi_inputs(Fn[None], xy[None])
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("epi", x[0]))
        e_epi, _ = epipolar_rows(Fn[None], xy[None])
        return self.model.gain("epi", x)[0] @ e_epi[0]

    def twist(self, obs: Observation, memory: np.ndarray, diag: np.ndarray):
        if self.rives is None:
            n_vis = int(np.count_nonzero(obs.visible))
            diag[DIAG_INDEX["n_visible"]] = n_vis
            diag[DIAG_INDEX["feature_error_px"]] = obs.feature_error_px()
            diag[DIAG_INDEX["epipolar_valid"]] = float(obs.epipolar_valid)
            if n_vis < self.N:
                add_fault(diag, Fault.FEW_VISIBLE)
            return self.image_twist(obs, diag), memory
        # RIVES: its own phase logic and memory (the analytic twist it returns is discarded,
        # except in the spurious-equilibrium recovery, which is a rotation from Fn's pose).
        recovering = memory[MEM["recovering"]] > 0.5
        V_ref, mem = self.rives.camera_twist(obs, memory, diag)
        if V_ref is None:
            return None, mem
        phase = int(round(diag[DIAG_INDEX["phase"]]))
        spurious = bool(int(diag[DIAG_INDEX["faults"]]) & Fault.SPURIOUS_EQUILIBRIUM)
        if recovering or spurious:
            return V_ref, mem
        if phase == 3:
            return self.image_twist(obs, diag), mem
        m = np.asarray(obs.visible, bool)
        if np.count_nonzero(m) < MIN_EPIPOLAR_POINTS:  # cannot happen in phases 1-2
            return self.image_twist(obs, diag), mem
        Fn, _ = normalized_fundamental(obs.F, obs.epipolar_valid, obs.uv, obs.uv_desired, m,
                                       self.camera)
        xy = self.camera.to_normalized(obs.uv)
        phi1 = self._epi_phi(Fn, xy, diag)
        if phase == 1:
            return np.concatenate([np.zeros(3), -self.gain * phi1]), mem
        xyd = self.camera.to_normalized(obs.uv_desired)
        xt = trans_inputs(xy[None], self.depth_scale * obs.Z[None])
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("trans", xt[0]))
        grad_v = self.model.gain("trans", xt)[0] @ (xy - xyd).reshape(-1)
        return -self.gain * np.concatenate([self.beta * grad_v, phi1]), mem

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V, mem = self.twist(obs, memory, diag)
        if V is None:
            return Command(qdot=np.zeros(6), memory=mem, diagnostics=diag)
        xq = joint_inputs(obs.q)
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("joint", xq[0]))
        if not diag[DIAG_INDEX["ood_score"]] <= self.ood_threshold:
            add_fault(diag, Fault.OUT_OF_DISTRIBUTION)
        qdot = self.model.gain("joint", xq)[0] @ V
        qdot, clamped = limit_joint_rates(obs.q, qdot, self.kin.joint_limits, self.period_s,
                                          velocity_limits=VELOCITY_LIMITS)
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return Command(qdot=finite_or_zero(qdot, diag), memory=mem, diagnostics=diag)


# ----------------------------------------------------------------------------- training
@dataclass
class FactoredParams:
    """Sizes and schedules of the factored form (TrainConfig.factored)."""

    hidden: list[int] = field(default_factory=lambda: [128, 128])
    joint_hidden: list[int] = field(default_factory=lambda: [128, 128])
    activation: str = "tanh"
    joint_samples: int = 200_000  # uniform postures in the joint box (cheap labels)
    joint_box_scale: float = 3.0  # box = posture range + this x displacement (around q*_case)
    state_jitter_px: float = 0.5  # pixel jitter of the augmented state copies
    augment: int = 2  # jittered copies of every recorded state
    dropout_fraction: float = 0.3  # image net: share of samples with 1-2 marks hidden
    learn_epipolar: bool = False  # RIVES: also learn L_e^+ (the `epi` net; see docs/ann.md)
    fn_jitter: float = 0.0  # epi net: noise on the unit-norm Fn of the augmented copies
    epochs: int = 60
    joint_epochs: int = 40
    batch_size: int = 512
    lr: float = 3e-3
    lr_min: float = 1e-5


def record_states(task, law, kin, steps: int, camera, skip_epipolar: bool):
    """Teacher rollout; per-frame states: q, uv, Z, visible, F, epipolar_valid, phase, dq."""
    from experiments.kinematic_loop import rollout

    rows: dict[str, list] = {k: [] for k in ("q", "xy", "Z", "visible", "Fn", "has_Fn",
                                             "phase", "dq", "frame")}
    T = task.period_s

    def on_frame(k, obs, cmd):
        c = getattr(cmd, "clean", None) or cmd
        m = np.asarray(obs.visible, bool)
        Fn = None
        if not skip_epipolar:
            Fn, _ = normalized_fundamental(obs.F, obs.epipolar_valid, obs.uv, obs.uv_desired,
                                           m, camera)
        rows["q"].append(obs.q.copy())
        rows["xy"].append(camera.to_normalized(obs.uv).reshape(-1))
        rows["Z"].append(np.asarray(obs.Z, float).copy())
        rows["visible"].append(m.copy())
        rows["Fn"].append(np.zeros(9) if Fn is None else Fn.reshape(-1))
        rows["has_Fn"].append(Fn is not None)
        rows["phase"].append(c.diagnostics[DIAG_INDEX["phase"]])
        rows["dq"].append(c.qdot * T)
        rows["frame"].append(k)

    with _no_epipolar(skip_epipolar):
        rollout(task, law, kin, steps=steps, on_frame=on_frame)
    return {k: np.array(v) for k, v in rows.items()}


@contextmanager
def _no_epipolar(skip: bool):
    """Skip the loop's F estimate (IBVS never reads it: ~40 % of a rollout's time)."""
    import experiments.kinematic_loop as kl

    if not skip:
        yield
        return
    saved = kl.estimate_epipolar
    kl.estimate_epipolar = lambda uv, uvd, vis: (None, None, None, np.zeros(1))
    try:
        yield
    finally:
        kl.estimate_epipolar = saved


@dataclass
class StateJob:
    base: object
    teacher: str
    ranges: object
    seed: int
    stream: int
    index: int
    steps: int
    noise: float = 0.0


def run_state_job(job: StateJob) -> dict:
    from controllers.ann.patterns import (
        PerturbedLaw,
        _kinematics,
        make_teacher,
        sample_task,
        task_rng,
    )

    kin = _kinematics()
    task, info = sample_task(job.base, job.ranges, task_rng(job.seed, job.stream, job.index),
                             kin)
    law = make_teacher(job.base, job.teacher, task, kin)
    if job.noise > 0:
        law = PerturbedLaw(law, job.noise, task_rng(job.seed, job.stream + 50_000, job.index))
    out = record_states(task, law, kin, job.steps, task.camera, job.teacher == "ibvs")
    out["task"] = np.full(len(out["q"]), job.index, np.int64)
    out["stream"] = np.full(len(out["q"]), job.stream, np.int64)
    return out


def task_folds(stream: np.ndarray, task: np.ndarray, val_fraction: float,
               seed: int) -> np.ndarray:
    """Validation mask: task (stream, index) is in the validation fold iff its own seeded
    draw is below val_fraction. The fold is a property of the task, so a task keeps its fold
    in every round and in every data set it appears in."""
    keys = np.unique(np.stack([stream, task], 1), axis=0)
    val = {(int(s), int(t)) for s, t in keys
           if np.random.default_rng([int(seed), 77, int(s), int(t)]).uniform() < val_fraction}
    return np.array([(int(s), int(t)) in val for s, t in zip(stream, task, strict=True)],
                    dtype=bool)


def fit_gain(net: GainNet, x: np.ndarray, y: np.ndarray, val: np.ndarray, p: FactoredParams,
             epochs: int, seed: int, label: str, threads: int = 2,
             weight: np.ndarray | None = None) -> dict:
    """Adam + cosine decay on the normalized MSE of the gain entries; best val epoch kept."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    net.fit_normalization(x[~val], y[~val])
    dt = net.in_mean.dtype
    mean = 0.0 if net.odd_inputs else net.out_mean
    with torch.no_grad():
        zt = net.zscore(torch.as_tensor(x[~val], dtype=dt))
        yt = (torch.as_tensor(y[~val].reshape(int((~val).sum()), -1), dtype=dt) - mean) \
            / net.out_scale
        zv = net.zscore(torch.as_tensor(x[val], dtype=dt))
        yv = (torch.as_tensor(y[val].reshape(int(val.sum()), -1), dtype=dt) - mean) \
            / net.out_scale
    opt = torch.optim.Adam(net.parameters(), lr=p.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=p.lr_min)
    gen = torch.Generator().manual_seed(seed)
    n = len(yt)
    best = (float("inf"), None, -1)
    hist = {"train": [], "val": []}
    for epoch in range(epochs):
        net.train()
        perm = torch.randperm(n, generator=gen)
        tot = 0.0
        for i in range(0, n, p.batch_size):
            idx = perm[i:i + p.batch_size]
            loss = torch.mean((net.normalized(zt[idx]) - yt[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            v = float(torch.mean((net.normalized(zv) - yv) ** 2)) if len(yv) else tot / n
        hist["train"].append(tot / n)
        hist["val"].append(v)
        if v < best[0]:
            best = (v, copy.deepcopy(net.state_dict()), epoch)
    net.load_state_dict(best[1])
    net.eval()
    with torch.no_grad():
        pv = net(torch.as_tensor(x[val], dtype=dt)).numpy()
    rel = float(np.sqrt(np.mean((pv - y[val]) ** 2) / np.mean(y[val] ** 2))) if val.any() else 0
    hist.update(best_epoch=best[2], best_val=best[0], n_train=int(n), n_val=int(val.sum()),
                val_rel_rmse=rel, label=label)
    return hist


@dataclass
class FitJob:
    """One gain network to fit (picklable: run on a worker process, one torch thread)."""

    name: str
    config: dict
    x: np.ndarray
    y: np.ndarray
    val: np.ndarray
    params: FactoredParams
    epochs: int
    seed: int
    dtype: str = "float32"


def run_fit_job(job: FitJob) -> tuple[str, dict, dict, dict]:
    dtype = torch.float64 if job.dtype == "float64" else torch.float32
    torch.manual_seed(job.seed)  # the initial weights too (a worker's RNG is not seeded)
    net = GainNet(**job.config).to(dtype)
    hist = fit_gain(net, job.x, job.y, job.val, job.params, job.epochs, job.seed, job.name,
                    threads=1)
    return job.name, job.config, {k: v.detach().clone() for k, v in net.state_dict().items()}, hist


def _joint_box(base, ranges, scale: float, kin: PumaKinematics) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.asarray(base.task.desired_q, float)
    half = np.asarray(ranges.posture_range_rad) + scale * np.asarray(ranges.displacement_rad)
    lim = kin.joint_limits
    return np.maximum(q0 - half, lim[:, 0] + 0.05), np.minimum(q0 + half, lim[:, 1] - 0.05)


def train_factored(cfg, out_dir: Path, workers: int, progress: bool = True) -> dict:
    """Generate teacher states, fit the gain networks, write out_dir/ann_factored.pt.

    Returns the summary entry of the form (as train_pipeline's summary["forms"][form]).
    """
    from controllers.ann.checkpoint import save_factored_checkpoint
    from controllers.ann.patterns import _kinematics, code_version, run_jobs
    from controllers.ann.train import config_as_dict
    from experiments.scenario import load_scenario

    p: FactoredParams = cfg.factored
    base = load_scenario(cfg.scenario)
    kin = _kinematics()
    dtype = torch.float64 if cfg.optim.dtype == "float64" else torch.float32
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    n_noisy = int(round(cfg.noise_fraction * cfg.patterns)) if cfg.noise > 0 else 0
    jobs = [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, 0, i, cfg.steps)
            for i in range(cfg.patterns - n_noisy)]
    jobs += [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, 1, i, cfg.steps, cfg.noise)
             for i in range(n_noisy)]
    res = run_jobs(jobs, workers, f"states ({cfg.teacher})", progress, run_state_job)
    S = {k: np.concatenate([r[k] for r in res]) for k in res[0]}
    gen_time = time.perf_counter() - t0
    rng = np.random.default_rng([cfg.seed, 4242])
    cam = _camera_of(base)
    fx, fy = cam.fx, cam.fy
    N = S["visible"].shape[1]
    period_s = 1.0 / base.camera.rate_hz
    val_state = task_folds(S["stream"], S["task"], cfg.optim.val_fraction, cfg.seed)

    def jitter(xy):
        return xy + rng.normal(0, p.state_jitter_px / fx, xy.shape)

    t1 = time.perf_counter()
    nets: dict[str, GainNet] = {}
    hists: dict[str, dict] = {}
    fits: list[FitJob] = []
    ood: dict[str, list] = {}
    # --- joint: postures from the states (with jitter) and uniform in the joint box
    lo, hi = _joint_box(base, cfg.ranges, p.joint_box_scale, kin)
    q_box = rng.uniform(lo, hi, (p.joint_samples, 6))
    q_st = S["q"][::2] + rng.normal(0, 0.02, S["q"][::2].shape)
    qs = np.concatenate([q_box, q_st])
    law_ibvs = make_law_params(base)
    y = joint_gain_labels(kin, qs, law_ibvs["sigma_threshold"], law_ibvs["max_damping"])
    val = rng.uniform(size=len(qs)) < cfg.optim.val_fraction
    xq = joint_inputs(qs)
    net = GainNet(xq.shape[1], 6, 6, p.joint_hidden, p.activation)
    fits.append(FitJob("joint", net.config(), xq, y, val, p, p.joint_epochs, cfg.seed))
    ood["joint"] = _range(xq)
    # --- image: all recorded states + jittered copies, random drop-out of 1-2 marks
    xy = np.repeat(S["xy"], 1 + p.augment, axis=0)
    Z = np.repeat(S["Z"], 1 + p.augment, axis=0)
    vis = np.repeat(S["visible"], 1 + p.augment, axis=0)
    valr = np.repeat(val_state, 1 + p.augment)
    copy_idx = np.tile(np.arange(1 + p.augment), len(S["q"]))
    xy = np.where((copy_idx > 0)[:, None], jitter(xy), xy)
    drop = (rng.uniform(size=len(xy)) < p.dropout_fraction) & (copy_idx > 0)
    vis = vis.copy()
    for i in np.nonzero(drop)[0]:
        k = rng.integers(1, 3)
        vis[i, rng.choice(N, size=k, replace=False)] = False
    ok = vis.sum(1) >= 4
    xy, Z, vis, valr = xy[ok], Z[ok], vis[ok], valr[ok]
    x_img = image_inputs(xy.reshape(len(xy), N, 2), cfg_depth(base) * Z, vis)
    y_img = image_gain_labels(xy, cfg_depth(base) * Z, vis, fx, fy)
    net = GainNet(x_img.shape[1], 6, 2 * N, p.hidden, p.activation)
    fits.append(FitJob("image", net.config(), x_img, y_img, valr, p, p.epochs, cfg.seed + 1))
    ood["image"] = _range(x_img)
    if cfg.teacher == "rives" and p.learn_epipolar:
        full = np.all(S["visible"], axis=1) & S["has_Fn"].astype(bool) & (S["phase"] < 2.5)
        idx = np.nonzero(full)[0]
        rep = np.repeat(idx, 1 + p.augment)
        cidx = np.tile(np.arange(1 + p.augment), len(idx))
        xy_e = np.where((cidx > 0)[:, None], jitter(S["xy"][rep]), S["xy"][rep])
        Fn = S["Fn"][rep].copy()
        # F jitter: a small random perturbation, renormalized (the label is exact for any Fn)
        Fn = np.where((cidx > 0)[:, None], Fn + rng.normal(0, p.fn_jitter, Fn.shape), Fn)
        Fn /= np.linalg.norm(Fn, axis=1, keepdims=True)
        sign = np.where(rng.uniform(size=len(Fn)) < 0.5, -1.0, 1.0)
        Fn *= sign[:, None]
        vr = val_state[rep]
        x_e = epi_inputs(Fn, xy_e)
        y_e = epi_gain_labels(Fn, xy_e)
        net = GainNet(x_e.shape[1], 3, N, p.hidden, p.activation, odd_inputs=list(range(9)))
        fits.append(FitJob("epi", net.config(), x_e, y_e, vr, p, p.epochs, cfg.seed + 2))
        ood["epi"] = _range(x_e)
    if cfg.teacher == "rives":
        # trans: phase-2 states (all marks), jittered
        m2 = np.all(S["visible"], axis=1) & (np.abs(S["phase"] - 2) < 0.5)
        m2 |= np.all(S["visible"], axis=1) & (S["phase"] < 1.5)  # coverage around phase 2
        idx = np.nonzero(m2)[0]
        rep = np.repeat(idx, 1 + p.augment)
        cidx = np.tile(np.arange(1 + p.augment), len(idx))
        xy_t = np.where((cidx > 0)[:, None], jitter(S["xy"][rep]), S["xy"][rep])
        Zt = cfg_depth(base) * S["Z"][rep]
        x_t = trans_inputs(xy_t, Zt)
        y_t = image_gain_labels(xy_t, Zt, np.ones((len(xy_t), N), bool), fx, fy, True)
        net = GainNet(x_t.shape[1], 3, 2 * N, p.hidden, p.activation)
        fits.append(FitJob("trans", net.config(), x_t, y_t, val_state[rep], p, p.epochs,
                           cfg.seed + 3))
        ood["trans"] = _range(x_t)
    label_time = time.perf_counter() - t1
    dt_name = "float64" if dtype == torch.float64 else "float32"
    for f in fits:
        f.dtype = dt_name
    results = run_jobs(fits, min(workers, len(fits)), "fit gain networks", progress,
                       run_fit_job)
    for name, cfg_net, sd, hist in results:
        net = GainNet(**cfg_net).to(dtype)
        net.load_state_dict(sd)
        nets[name], hists[name] = net, hist
    train_time = time.perf_counter() - t1
    cpu_time = _cpu_seconds() - cpu0
    model = FactoredModel({k: n.config() for k, n in nets.items()}).to(dtype)
    for k, n in nets.items():
        model.nets[k].load_state_dict(n.state_dict())
    model.eval()
    teacher_params = dataclasses.asdict(getattr(base.controller, cfg.teacher))
    meta = {
        "input_layout": [["factored", 0]],
        "num_points": int(N), "teacher": cfg.teacher, "teacher_params": teacher_params,
        "period_s": float(period_s), "ood_range": ood,
        "provenance": {
            "code_version": code_version(), "config": config_as_dict(cfg),
            "seed": int(cfg.seed), "scenario": cfg.scenario,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "torch": str(torch.__version__),
            "generation_time_s": gen_time, "train_time_s": train_time,
            "out_dir": str(out_dir), "n_states": int(len(S["q"])),
            "label_time_s": label_time, "workers": int(workers),
            "cpu_time_s": cpu_time, "load_average": list(os.getloadavg()),
            "train_tasks": {"streams": [0, 1], "counts": [cfg.patterns - n_noisy, n_noisy]},
        },
        "metrics": {k: {kk: h[kk] for kk in ("best_epoch", "best_val", "n_train", "n_val",
                                              "val_rel_rmse")} for k, h in hists.items()},
    }
    path = save_factored_checkpoint(Path(out_dir) / "ann_factored.pt", model, meta)
    return {"checkpoint": str(path), "layout": meta["input_layout"], "n_in": 0,
            "generation_time_s": gen_time, "dagger_generation_time_s": 0.0,
            "train_time_s": train_time, "pipeline_time_s": gen_time + train_time,
            "n_patterns": int(len(S["q"])), "histories": hists,
            "rounds": [{"best_epoch": hists["image"]["best_epoch"],
                        "best_val": hists["image"]["best_val"],
                        "n_train": hists["image"]["n_train"], "n_val": hists["image"]["n_val"],
                        "val_dq_rmse_rad": float("nan"), "train_dq_rmse_rad": float("nan")}],
            "nets": meta["metrics"], "cpu_time_s": cpu_time,
            "load_average": list(os.getloadavg())}


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its reaped children (the worker pools)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _range(x: np.ndarray) -> list:
    std = x.std(0)
    return [x.min(0).tolist(), x.max(0).tolist(), x.mean(0).tolist(),
            np.where(std > 1e-8, std, 1.0).tolist()]


def _camera_of(base):
    from experiments.build import resolve_task

    return resolve_task(base, PumaKinematics()).camera


def cfg_depth(base) -> float:
    """The teacher's depth scale (1 + faults.depth_error of the training scenario)."""
    return 1.0 + float(base.faults.depth_error)


def make_law_params(base) -> dict:
    """The teacher's DLS parameters, as experiments.build.make_law passes them."""
    return {"sigma_threshold": float(base.controller.sigma_threshold),
            "max_damping": float(base.controller.max_damping)}
