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

Training (experiments.training.factored) needs no DAgger: every label is an analytic function
of the network's own input, so the samples are states (from teacher rollouts, with jitter)
and joint postures (cheap uniform samples in the joint box).
"""



import numpy as np
import torch
from torch import nn

from controllers.ann.errors import CheckpointError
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
from controllers.rives import RivesLaw
from models.kinematics import PumaKinematics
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


# ----------------------------------------------------------------------------- epipolar rows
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


class NumpyGain:
    """A GainNet's forward pass for one sample in numpy, in the net's own dtype (float32).

    A per-frame call through torch costs ~50 us of dispatch for a few microseconds of
    arithmetic; this is the same map without it (tanh layers; the odd part; for a net without
    odd inputs the input z-score is folded into the first layer and the output scale and
    offset into the last, which changes float32 rounding only). Built from an eval-mode net;
    the batch path stays torch (model.gain).
    """

    def __init__(self, net: GainNet) -> None:
        if net.activation != "tanh":
            raise ValueError(f"NumpyGain: activation {net.activation!r}, only tanh")
        linear = [m for m in net.mlp if isinstance(m, nn.Linear)]
        as_np = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy())
                 for m in linear]
        self.layers = as_np
        buf = {k: getattr(net, k).detach().cpu().numpy()
               for k in ("in_mean", "in_std", "out_mean", "out_scale", "odd_sign")}
        self.in_mean, self.in_std = buf["in_mean"], buf["in_std"]
        self.out_mean = np.zeros_like(buf["out_mean"]) if net.odd_inputs else buf["out_mean"]
        self.out_scale, self.odd_sign = buf["out_scale"], buf["odd_sign"]
        self.odd = bool(net.odd_inputs)
        self.shape = (net.rows, net.cols)
        self.dtype = self.in_mean.dtype
        if not self.odd:  # fold the input z-score into the first layer, the output scale
            W, b = self.layers[0]  # and offset into the last (one affine map each)
            W = W / self.in_std
            self.layers[0] = (W, b - W @ self.in_mean)
            W, b = self.layers[-1]
            self.layers[-1] = (self.out_scale[:, None] * W, self.out_scale * b + self.out_mean)

    def _mlp(self, z: np.ndarray) -> np.ndarray:
        for i, (W, b) in enumerate(self.layers):
            z = W @ z + b
            if i < len(self.layers) - 1:
                z = np.tanh(z)
        return z

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """M(x) (rows, cols) as float, for one input x (n_in,)."""
        x = np.asarray(x, dtype=self.dtype)
        if not self.odd:
            return self._mlp(x).reshape(self.shape).astype(float)
        z = (x - self.in_mean) / self.in_std
        h = 0.5 * (self._mlp(z) - self._mlp(z * self.odd_sign))
        return (self.out_mean + self.out_scale * h).reshape(self.shape).astype(float)


# ----------------------------------------------------------------------------- the laws
class LearnedRivesLaw(RivesLaw):
    """RivesLaw with the factored networks in place of its inverse maps: the phase logic,
    memory, switch test and spurious-equilibrium recovery are RivesLaw's own and run once."""

    def __init__(self, law: "FactoredAnnLaw", *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._law = law

    def final_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        return self._law.ibvs_twist(obs, diag)

    def rotation_task(self, obs, Fn, xy, phi1, diag) -> np.ndarray:
        return self._law.rotation_task(obs, Fn, phi1, diag)

    def translation_gradient(self, obs, uv, uv_d, Z, diag) -> np.ndarray:
        return self._law.translation_gradient(obs, diag)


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
        if int(meta["num_points"]) != int(num_points):
            raise CheckpointError(f"{source}: trained on {meta['num_points']} features, but the "
                                  f"task has {num_points}")
        if abs(float(meta["period_s"]) - float(period_s)) > 1e-9:
            raise CheckpointError(f"{source}: trained at a control period of "
                                  f"{meta['period_s']} s, the task runs at {period_s} s")
        if not (np.isfinite(ood_threshold) and ood_threshold > 0):
            raise ValueError(f"ood_threshold must be > 0, got {ood_threshold}")
        self.model = model.eval()
        # One sample per frame: the numpy forward pass (the same float32 arithmetic).
        self._gain = {k: NumpyGain(n) if n.activation == "tanh" else
                      (lambda x, k=k: self.model.gain(k, x)[0]) for k, n in model.nets.items()}
        self.meta = meta
        self.form = "factored"
        self.layout = meta.get("input_layout")
        self.teacher = meta["teacher"]
        self.camera, self.kin = camera, kinematics
        self._ones = np.ones(int(num_points))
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
            self.rives = LearnedRivesLaw(self, camera, None, np.ones(self.N) if Z_desired is
                                         None else Z_desired, period_s, gain=self.gain,
                                         depth_scale=self.depth_scale, **kw)
        rng = meta.get("ood_range", {})
        self._ood = {k: (np.asarray(v[0], float), np.asarray(v[1], float),
                         np.asarray(v[2], float), np.asarray(v[3], float))
                     for k, v in rng.items()}

    @property
    def phase_logic(self) -> str | None:
        """"rives" when the law runs RivesLaw's phases and memory (its runs get RIVES's
        phase metrics and figures), else None."""
        return None if self.rives is None else "rives"

    def memory_size(self) -> int:
        return 0 if self.rives is None else self.rives.memory_size()

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0) if self.rives is None else self.rives.initial_memory()

    def _ood_score(self, name: str, x: np.ndarray) -> float:
        """Largest |z-score| of the inputs x outside the training box (0 inside it)."""
        if name not in self._ood:
            return 0.0
        lo, hi, mean, std = self._ood[name]
        out = (x < lo) | (x > hi)
        if not out.any():
            return 0.0
        return float(np.max(np.abs((x[out] - mean[out]) / std[out])))

    def image_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """-gain M_img e on the visible marks (None below 3 marks: TARGET_LOST)."""
        m = np.asarray(obs.visible, bool)
        n_vis = int(np.count_nonzero(m))
        if n_vis < 3:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        norm = self.camera.to_normalized_unchecked
        xy, xyd = norm(obs.uv), norm(obs.uv_desired)
        if n_vis == self.N:  # image_inputs for one sample with every mark visible
            x = np.concatenate((xy.reshape(-1), 1.0 / (self.depth_scale * obs.Z), self._ones))
            e = (xy - xyd).reshape(-1)
        else:
            x = image_inputs(xy[None], self.depth_scale * obs.Z[None], m[None])[0]
            e = np.where(m[:, None], xy - xyd, 0.0).reshape(-1)
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("image", x))
        return -self.gain * (self._gain["image"](x) @ e)

    def ibvs_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """The IBVS law (and RIVES's phase 3): diagnostics as IbvsLaw.twist, then
        image_twist."""
        record_visibility(diag, obs)
        diag[DIAG_INDEX["epipolar_valid"]] = float(obs.epipolar_valid)
        return self.image_twist(obs, diag)

    def rotation_task(self, obs: Observation, Fn: np.ndarray, phi1: np.ndarray,
                      diag: np.ndarray) -> np.ndarray:
        """The rotational task e1 = L_e^+ e (3,): the analytic phi1 (the epipolar block's
        output, as the teacher computes it) unless the checkpoint has the learned `epi`
        gain (a measured trial: docs/ann.md)."""
        if "epi" not in self.model.nets:
            return phi1
        xy = self.camera.to_normalized_unchecked(obs.uv)
        x = epi_inputs(Fn[None], xy[None])
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("epi", x[0]))
        e_epi, _ = epipolar_rows(Fn[None], xy[None])
        return self._gain["epi"](x[0]) @ e_epi[0]

    def translation_gradient(self, obs: Observation, diag: np.ndarray) -> np.ndarray:
        """RIVES phase 2's L_v^+ e (3,) from the `trans` gain on all N marks."""
        norm = self.camera.to_normalized_unchecked
        xy, xyd = norm(obs.uv), norm(obs.uv_desired)
        xt = np.concatenate((xy.reshape(-1), 1.0 / (self.depth_scale * obs.Z)))  # trans_inputs
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("trans", xt))
        return self._gain["trans"](xt) @ (xy - xyd).reshape(-1)

    def twist(self, obs: Observation, memory: np.ndarray, diag: np.ndarray):
        """(V_C (6,) or None, new memory): IBVS, or RIVES's own phase logic and memory with
        the networks in place of its inverse maps (LearnedRivesLaw)."""
        if self.rives is None:
            return self.ibvs_twist(obs, diag), memory
        return self.rives.camera_twist(obs, memory, diag)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V, mem = self.twist(obs, memory, diag)
        if V is None:
            return Command(qdot=np.zeros(6), memory=mem, diagnostics=diag)
        q = obs.q
        xq = np.concatenate((np.sin(q[1:]), np.cos(q[1:])))  # joint_inputs, one sample
        diag[DIAG_INDEX["ood_score"]] = max(diag[DIAG_INDEX["ood_score"]],
                                            self._ood_score("joint", xq))
        if not diag[DIAG_INDEX["ood_score"]] <= self.ood_threshold:
            add_fault(diag, Fault.OUT_OF_DISTRIBUTION)
        qdot = self._gain["joint"](xq) @ V
        qdot, clamped = limit_joint_rates(obs.q, qdot, self.kin.joint_limits, self.period_s,
                                          velocity_limits=VELOCITY_LIMITS)
        if clamped:
            add_fault(diag, Fault.JOINT_LIMIT)
        return Command(qdot=finite_or_zero(qdot, diag), memory=mem, diagnostics=diag)
