"""The gain networks of the neural servo (chapter Fig. 5: input, two hidden layers, output).

Each `GainNet` is a four-layer MLP that outputs a gain matrix M(x) (rows x cols) standing in
for one of the analytic inverse maps (controllers.ann.law): the command is M times an
analytically computed task error. `GainNetworks` holds the ones a teacher needs (joint, and
the teacher's own maps: controllers.ann.teachers). Input z-scores (`in_mean`, `in_std`) and
output scaling (`out_mean`, `out_scale`) are buffers, so they travel with the weights.
`NumpyGain` is one net's forward pass for one sample in numpy (the per-frame path).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "gelu": nn.GELU}
NET_NAMES = ("joint", "image", "trans", "xy", "point")  # controllers.ann.teachers
FORM = "factored"  # the checkpoints' name for this network form
CHAPTER_FORM = "chapter"  # the chapter's own network: one MLP (dq_prev, e, s, q) -> dq
FORMS = (FORM, CHAPTER_FORM)


class GainNet(nn.Module):
    """MLP n_in -> hidden... -> rows*cols, a gain matrix M(x) = out_mean + out_scale * net(z),
    z = (x - in_mean) / in_std."""

    def __init__(self, n_in: int, rows: int, cols: int, hidden=(128, 128),
                 activation: str = "tanh") -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}: expected one of {list(ACTIVATIONS)}")
        self.n_in, self.rows, self.cols = int(n_in), int(rows), int(cols)
        self.hidden = [int(h) for h in hidden]
        self.activation = activation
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

    def config(self) -> dict:
        return {"n_in": self.n_in, "rows": self.rows, "cols": self.cols,
                "hidden": list(self.hidden), "activation": self.activation}

    def normalized(self, z: torch.Tensor) -> torch.Tensor:
        """Output in training units (B, rows*cols)."""
        return self.mlp(z)

    def zscore(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.in_mean) / self.in_std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """M(x) (B, rows, cols) in the label's units."""
        h = self.normalized(self.zscore(x))
        return (self.out_mean + self.out_scale * h).view(-1, self.rows, self.cols)

    def fit_normalization(self, x: np.ndarray, y: np.ndarray) -> None:
        mean, std = x.mean(0), x.std(0)
        std = np.where(std > 1e-8, std, 1.0)
        y = y.reshape(len(y), -1)
        om = y.mean(0)
        os_ = np.sqrt(np.mean((y - om) ** 2, axis=0))
        os_ = np.where(os_ > 1e-12, os_, 1.0)
        dt = self.in_mean.dtype
        for buf, val in ((self.in_mean, mean), (self.in_std, std), (self.out_mean, om),
                         (self.out_scale, os_)):
            buf.copy_(torch.as_tensor(val, dtype=dt))


class GainNetworks(nn.Module):
    """The container of the gain networks (a ModuleDict, only those the teacher needs).

    form "factored": joint and the teacher's maps (controllers.ann.teachers); form "chapter":
    one net "dq",
    the chapter's map from (dq_prev, e, s, q) to dq (a 6 x 1 "gain", controllers.ann.chapter).
    """

    def __init__(self, configs: dict[str, dict], form: str = FORM) -> None:
        super().__init__()
        if form == CHAPTER_FORM:
            if set(configs) != {"dq"}:
                raise ValueError(f"chapter network {sorted(configs)}: expected one net 'dq'")
        elif form == FORM:
            unknown = set(configs) - set(NET_NAMES)
            if unknown or "joint" not in configs:
                raise ValueError(f"gain networks {sorted(configs)}: expected joint and the "
                                 f"teacher's maps among {list(NET_NAMES)}")
        else:
            raise ValueError(f"network form {form!r}: expected one of {list(FORMS)}")
        self.form = form
        self.nets = nn.ModuleDict({k: GainNet(**v) for k, v in configs.items()})

    def config(self) -> dict:
        return {"form": self.form, "nets": {k: n.config() for k, n in self.nets.items()}}

    def gain(self, name: str, x: np.ndarray) -> np.ndarray:
        """M(x) (B, rows, cols) of network `name` for inputs x (B, n_in), by torch."""
        net = self.nets[name]
        with torch.inference_mode():
            return net(torch.as_tensor(np.atleast_2d(x), dtype=net.in_mean.dtype)).numpy().astype(
                float)


def mean_gain_model(model: GainNetworks) -> GainNetworks:
    """A copy of `model` whose every net outputs its mean training label, whatever its input
    (the last layer zeroed, so M(x) = out_mean): the constant mean-gain baseline."""
    import copy

    m = copy.deepcopy(model)
    with torch.no_grad():
        for net in m.nets.values():
            last = [x for x in net.mlp if isinstance(x, nn.Linear)][-1]
            last.weight.zero_()
            last.bias.zero_()
    return m.eval()


class NumpyGain:
    """A GainNet's forward pass for one sample in numpy, in the net's own dtype (float32).

    A per-frame call through torch costs ~50 us of dispatch for a few microseconds of
    arithmetic; this is the same map without it (tanh layers; the input z-score folded into
    the first layer and the output scale and offset into the last, which changes float32
    rounding only). Built from an eval-mode net; the batch path stays torch
    (GainNetworks.gain).
    """

    def __init__(self, net: GainNet) -> None:
        if net.activation != "tanh":
            raise ValueError(f"NumpyGain: activation {net.activation!r}, only tanh")
        linear = [m for m in net.mlp if isinstance(m, nn.Linear)]
        self.layers = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy())
                       for m in linear]
        buf = {k: getattr(net, k).detach().cpu().numpy()
               for k in ("in_mean", "in_std", "out_mean", "out_scale")}
        self.shape = (net.rows, net.cols)
        self.dtype = buf["in_mean"].dtype
        W, b = self.layers[0]  # the input z-score folded into the first layer,
        W = W / buf["in_std"]
        self.layers[0] = (W, b - W @ buf["in_mean"])
        W, b = self.layers[-1]  # the output scale and offset into the last
        self.layers[-1] = (buf["out_scale"][:, None] * W,
                           buf["out_scale"] * b + buf["out_mean"])
        self._hidden = self.layers[:-1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """M(x) (rows, cols) as float, for one input x (n_in,)."""
        z = np.asarray(x, dtype=self.dtype)
        for W, b in self._hidden:  # (in place: the same arithmetic, fewer temporaries)
            z = np.dot(W, z)
            z += b
            np.tanh(z, out=z)
        W, b = self.layers[-1]
        z = np.dot(W, z)
        z += b
        return z.reshape(self.shape).astype(float)
