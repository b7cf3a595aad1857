"""One-file checkpoints of the neural servo: weights, normalization, ranges and provenance.

A checkpoint is ``torch.save`` of a plain dict (tensors, dicts, lists, strings, numbers), so
``torch.load(..., weights_only=True)`` reads it:

    format          "puma-ibvs-ann"
    format_version  FORMAT_VERSION
    form            "factored" (controllers.ann.network.FORM: gain networks) or "chapter"
                    (CHAPTER_FORM: the chapter's one network, controllers.ann.chapter)
    network         GainNetworks.config(): {"form", "nets": {name: GainNet.config()}}
    state_dict      weights and the normalization buffers (in_mean, in_std, out_mean, out_scale)
    num_points      N, the number of image features the networks were trained on
    teacher         one of controllers.ann.teachers.TEACHERS (rives, ibvs, pbvs, ibvs2half,
                    partitioned); teacher_params: its gains (controller.<teacher>)
    period_s        control period T of the teacher's rollouts (dq = qdot T)
    ood_range       per network: [min, max, mean, std] of its training inputs
    provenance      seed, ranges, code version, config, timings, ...
    metrics         per network: best epoch, validation loss and relative error

Loading is strict: every tensor of the networks is in the file with its shape and one
floating dtype and nothing else is, the teacher's networks are there and no other, and the
training ranges fit the networks; anything else is a CheckpointError naming the file and the
key. Checkpoints written before this layout carry two entries of the code that wrote them:
`input_layout` (the placeholder `[["factored", 0]]`) and, per network, `odd_inputs: []` with
an all-ones `odd_sign` buffer (the removed `epi` network's odd symmetry); they are accepted
as exactly that and dropped, anything else there is refused.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import torch

from controllers.ann.errors import CheckpointError
from controllers.ann.network import CHAPTER_FORM, FORM, FORMS, GainNetworks
from controllers.ann.teachers import JOINT_SHAPES, TEACHER_NETS, TEACHERS, net_shape

FORMAT = "puma-ibvs-ann"
FORMAT_VERSION = 1
REQUIRED = ("format", "format_version", "network", "state_dict", "num_points", "teacher",
            "form", "period_s", "provenance")
LEGACY_LAYOUT = [["factored", 0]]  # the input_layout entry of older checkpoints


def save_checkpoint(path: Path | str, model: GainNetworks, meta: dict) -> Path:
    """Write `meta` (num_points, teacher, period_s, ...) and the weights atomically; returns
    the path. Refuses to write what would not load back (validate, weights_only=True)."""
    from common.io import atomic_write

    d = dict(meta)
    d.update(format=FORMAT, format_version=FORMAT_VERSION, network=model.config(),
             form=model.form,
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
    if d["teacher"] not in TEACHERS:
        raise CheckpointError(f"{source}: teacher {d['teacher']!r} is not one of "
                              f"{TEACHERS}")
    if not isinstance(d["state_dict"], dict):
        raise CheckpointError(f"{source}: state_dict must be a dict of tensors, got "
                              f"{type(d['state_dict']).__name__}")
    if d["form"] not in FORMS:
        raise CheckpointError(f"{source}: form {d['form']!r}: this code reads only the "
                              f"{FORM!r} gain networks and the {CHAPTER_FORM!r} network; "
                              f"retrain with `run.py train`")
    if "input_layout" in d and _plain_layout(d["input_layout"]) != LEGACY_LAYOUT:
        raise CheckpointError(f"{source}: wrong input layout {d['input_layout']!r} (the gain "
                              f"networks build their own inputs; expected {LEGACY_LAYOUT} "
                              f"or none)")
    net = d["network"]
    if not (isinstance(net, dict) and net.get("form") == d["form"]
            and isinstance(net.get("nets"), dict)):
        raise CheckpointError(f"{source}: network description without 'nets' ({net!r})")
    if d["form"] == CHAPTER_FORM:
        c = net["nets"].get("dq")
        want_in = 6 + 4 * n + 6  # dq_prev, e, s, q (controllers.ann.chapter.chapter_inputs)
        got = None if not isinstance(c, dict) else (c.get("n_in"), c.get("rows"),
                                                     c.get("cols"))
        if set(net["nets"]) != {"dq"} or got != (want_in, 6, 1):
            raise CheckpointError(f"{source}: the chapter network must be one net 'dq' with "
                                  f"(inputs, rows, cols) {(want_in, 6, 1)}, got {got}")
        return
    names = set(net["nets"])
    need = TEACHER_NETS[d["teacher"]]
    if not need <= names:
        raise CheckpointError(f"{source}: teacher {d['teacher']!r} needs the networks "
                              f"{sorted(need)}, has {sorted(names)} (missing "
                              f"{sorted(need - names)})")
    if names - need:
        raise CheckpointError(f"{source}: teacher {d['teacher']!r} has the network(s) "
                              f"{sorted(names - need)} it does not use (a mislabelled "
                              f"teacher?)")
    for k, c in net["nets"].items():
        if not isinstance(c, dict):
            raise CheckpointError(f"{source}: network {k!r} is described by {c!r}")
        got = (c.get("n_in"), c.get("rows"), c.get("cols"))
        want = net_shape(k, n)
        if got != want and not (k == "joint" and got in JOINT_SHAPES):  # q6 learned (older)
            raise CheckpointError(f"{source}: network {k!r} has (inputs, rows, cols) {got}, "
                                  f"{want} for {n} features")
        if c.get("odd_inputs", []) != []:
            raise CheckpointError(f"{source}: network {k!r} has odd inputs "
                                  f"{c['odd_inputs']!r} (the removed epi form)")
    _validate_ood_range(d.get("ood_range", {}), net["nets"], source)


def _plain_layout(layout: object) -> object:
    """A layout as [[name, size], ...] lists (tuples as lists) for comparison; else as is."""
    if isinstance(layout, list | tuple) and all(isinstance(b, list | tuple) for b in layout):
        return [list(b) for b in layout]
    return layout


def _validate_ood_range(rng: object, nets: dict, source: str) -> None:
    """ood_range: {network: [min, max, mean, std]}, each of the network's input width."""
    if not isinstance(rng, dict):
        raise CheckpointError(f"{source}: ood_range must be a dict, got {type(rng).__name__}")
    for k, v in rng.items():
        if k not in nets:
            raise CheckpointError(f"{source}: ood_range for {k!r}, which is not one of the "
                                  f"networks {sorted(nets)}")
        width = nets[k].get("n_in")
        try:
            a = torch.as_tensor(v, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as e:
            raise CheckpointError(f"{source}: ood_range[{k!r}] is not numeric: {e}") from e
        if tuple(a.shape) != (4, width):
            raise CheckpointError(f"{source}: ood_range[{k!r}] has shape {tuple(a.shape)}, "
                                  f"expected (4, {width}) (min, max, mean, std of its inputs)")
        if not (torch.all(torch.isfinite(a)) and torch.all(a[3] > 0)):
            raise CheckpointError(f"{source}: ood_range[{k!r}] has non-finite values or a "
                                  f"std <= 0")


def check_state_dict(sd: dict, expected: dict, source: str) -> None:
    """The stored tensors are exactly the networks': the same names, each a tensor of the
    network's shape, all of one floating dtype (so nothing loads with a default or random
    weight, or silently cast)."""
    missing = sorted(set(expected) - set(sd))
    extra = sorted(set(sd) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{source}: the weights do not match the gain networks: missing "
                              f"tensors {missing}, unexpected tensors {extra}")
    dtypes = set()
    for k, want in expected.items():
        t = sd[k]
        if not isinstance(t, torch.Tensor):
            raise CheckpointError(f"{source}: state_dict entry {k!r} is a "
                                  f"{type(t).__name__}, not a tensor")
        if tuple(t.shape) != tuple(want.shape):
            raise CheckpointError(f"{source}: tensor {k!r} has shape {tuple(t.shape)}; the "
                                  f"networks' description needs {tuple(want.shape)}")
        if not t.dtype.is_floating_point:
            raise CheckpointError(f"{source}: tensor {k!r} has dtype {t.dtype}, not a floating "
                                  f"point type")
        dtypes.add(t.dtype)
    if len(dtypes) > 1:
        raise CheckpointError(f"{source}: the tensors mix dtypes {sorted(map(str, dtypes))}")


def model_from_state(d: dict, source: str = "<in memory>") -> tuple[GainNetworks, dict]:
    """Build the networks from a checkpoint dict (validated here); returns (model in eval
    mode, meta = every entry but the weights)."""
    validate(d, source)
    sd = dict(d["state_dict"])
    for k in [k for k in sd if k.endswith(".odd_sign")]:  # older checkpoints: all ones
        t = sd.pop(k)
        if not isinstance(t, torch.Tensor):
            raise CheckpointError(f"{source}: state_dict entry {k!r} is a "
                                  f"{type(t).__name__}, not a tensor")
        if not t.dtype.is_floating_point:
            raise CheckpointError(f"{source}: tensor {k!r} has dtype {t.dtype}, not a floating "
                                  f"point type")
        if not bool(torch.all(t == 1)):
            raise CheckpointError(f"{source}: tensor {k!r} is not all ones (the removed epi "
                                  f"form)")
    try:
        configs = {k: {f: c[f] for f in ("n_in", "rows", "cols", "hidden", "activation")}
                   for k, c in d["network"]["nets"].items()}
        model = GainNetworks(configs, d["form"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source}: weights do not fit the gain networks: {e}") from e
    check_state_dict(sd, model.state_dict(), source)
    try:
        model = model.to(next(iter(sd.values())).dtype)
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
