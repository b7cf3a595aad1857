"""One-file checkpoints of the neural servo: weights, normalization, ranges and provenance.

A checkpoint is ``torch.save`` of a plain dict (tensors, dicts, lists, strings, numbers), so
``torch.load(..., weights_only=True)`` reads it:

    format          "puma-ibvs-ann"
    format_version  FORMAT_VERSION
    form            "factored" (controllers.ann.network.FORM: gain networks)
    network         GainNetworks.config(): {"form", "nets": {name: GainNet.config()}}
    state_dict      weights and the normalization buffers (in_mean, in_std, out_mean, out_scale)
    num_points      N, the number of image features the networks were trained on
    teacher         "rives" | "ibvs";  teacher_params: its gains (controller.<teacher>)
    period_s        control period T of the teacher's rollouts (dq = qdot T)
    ood_range       per network: [min, max, mean, std] of its training inputs
    provenance      seed, ranges, code version, config, timings, ...
    metrics         per network: best epoch, validation loss and relative error

Checkpoints written before this layout carry two entries this code ignores: `input_layout`
(a placeholder `[["factored", 0]]`) and, per network, `odd_inputs: []` with its all-ones
`odd_sign` buffer (the removed `epi` network's odd symmetry; anything else is refused).
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import torch

from controllers.ann.errors import CheckpointError
from controllers.ann.network import FORM, GainNetworks

FORMAT = "puma-ibvs-ann"
FORMAT_VERSION = 1
REQUIRED = ("format", "format_version", "network", "state_dict", "num_points", "teacher",
            "form", "period_s", "provenance")


def save_checkpoint(path: Path | str, model: GainNetworks, meta: dict) -> Path:
    """Write `meta` (num_points, teacher, period_s, ...) and the weights atomically; returns
    the path. Refuses to write what would not load back (validate, weights_only=True)."""
    from common.io import atomic_write

    d = dict(meta)
    d.update(format=FORMAT, format_version=FORMAT_VERSION, network=model.config(), form=FORM,
             state_dict={k: v.detach().cpu().clone() for k, v in model.state_dict().items()})
    validate(d, "<in memory>")
    buf = io.BytesIO()
    torch.save(d, buf)
    try:
        torch.load(io.BytesIO(buf.getvalue()), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"checkpoint for {path} would not load with weights_only=True "
                              f"(non-plain content in the metadata?): {e}") from e
    return atomic_write(path, lambda p: p.write_bytes(buf.getvalue()))


def validate(d: object, source: str, num_points: int | None = None) -> None:
    """Check a loaded checkpoint dict; CheckpointError naming `source` and the mismatch."""
    if not isinstance(d, dict):
        raise CheckpointError(f"{source}: not a neural-servo checkpoint (top level is "
                              f"{type(d).__name__}, expected a dict)")
    if d.get("format") != FORMAT:
        raise CheckpointError(f"{source}: not a neural-servo checkpoint (format "
                              f"{d.get('format')!r}, expected {FORMAT!r})")
    if d.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{source}: format version {d.get('format_version')!r}, this code "
                              f"reads version {FORMAT_VERSION}; retrain with `run.py train`")
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise CheckpointError(f"{source}: missing entries {missing}")
    n = d["num_points"]
    if not isinstance(n, int) or n < 1:
        raise CheckpointError(f"{source}: num_points must be a positive int, got {n!r}")
    if num_points is not None and n != num_points:
        raise CheckpointError(f"{source}: trained on {n} features, but the task has "
                              f"{num_points}")
    if not (isinstance(d["period_s"], float) and d["period_s"] > 0):
        raise CheckpointError(f"{source}: period_s must be a positive float, got "
                              f"{d['period_s']!r}")
    if d["form"] != FORM:
        raise CheckpointError(f"{source}: form {d['form']!r}: this code reads only the "
                              f"{FORM!r} gain networks; retrain with `run.py train`")
    net = d["network"]
    if not (isinstance(net, dict) and net.get("form") == FORM
            and isinstance(net.get("nets"), dict)):
        raise CheckpointError(f"{source}: network description without 'nets' ({net!r})")
    names = set(net["nets"])
    need = {"joint", "image"} | ({"trans"} if d["teacher"] == "rives" else set())
    if not need <= names:
        raise CheckpointError(f"{source}: teacher {d['teacher']!r} needs the networks "
                              f"{sorted(need)}, has {sorted(names)}")
    want = {"joint": (10, 6, 6), "image": (4 * n, 6, 2 * n), "trans": (3 * n, 3, 2 * n)}
    for k, c in net["nets"].items():
        if k not in want or not isinstance(c, dict):
            raise CheckpointError(f"{source}: unknown network {k!r}")
        got = (c.get("n_in"), c.get("rows"), c.get("cols"))
        if got != want[k]:
            raise CheckpointError(f"{source}: network {k!r} has (inputs, rows, cols) {got}, "
                                  f"{want[k]} for {n} features")
        if c.get("odd_inputs", []) != []:
            raise CheckpointError(f"{source}: network {k!r} has odd inputs "
                                  f"{c['odd_inputs']!r} (the removed epi form)")


def model_from_state(d: dict, source: str = "<in memory>") -> tuple[GainNetworks, dict]:
    """Build the networks from a checkpoint dict (validated here); returns (model in eval
    mode, meta = every entry but the weights)."""
    validate(d, source)
    sd = dict(d["state_dict"])
    for k in [k for k in sd if k.endswith(".odd_sign")]:  # older checkpoints: all ones
        t = sd.pop(k)
        if not (isinstance(t, torch.Tensor) and bool(torch.all(t == 1))):
            raise CheckpointError(f"{source}: tensor {k!r} is not all ones (the removed epi "
                                  f"form)")
    try:
        configs = {k: {f: c[f] for f in ("n_in", "rows", "cols", "hidden", "activation")}
                   for k, c in d["network"]["nets"].items()}
        model = GainNetworks(configs)
        dtype = next(iter(sd.values())).dtype if sd else torch.float32
        model = model.to(dtype)
        model.load_state_dict(sd, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source}: weights do not fit the gain networks: {e}") from e
    for name, t in model.state_dict().items():
        if not torch.all(torch.isfinite(t)):
            raise CheckpointError(f"{source}: tensor {name!r} has non-finite values")
    model.eval()
    return model, {k: v for k, v in d.items() if k != "state_dict"}


def load_checkpoint(path: Path | str,
                    num_points: int | None = None) -> tuple[GainNetworks, dict]:
    """Read and check a checkpoint file; returns (model in eval mode, meta dict)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist (train one with "
                              f"`python run.py train`)")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "unsupported global" not in str(e).lower():  # not an object: a corrupt file
            raise CheckpointError(f"checkpoint {path} cannot be read (truncated or corrupt?): "
                                  f"{type(e).__name__}: {e}") from e
        raise CheckpointError(f"checkpoint {path} refused: it carries pickled Python objects, "
                              "and only plain tensors and containers are loaded "
                              f"(torch.load weights_only=True): {e}") from e
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
        raise CheckpointError(f"checkpoint {path} cannot be read (truncated or corrupt?): "
                              f"{type(e).__name__}: {e}") from e
    validate(d, f"checkpoint {path}", num_points)
    return model_from_state(d, f"checkpoint {path}")
