"""One-file checkpoints of the neural servo: weights, normalization, layout and provenance.

A checkpoint is ``torch.save`` of a plain dict (tensors, dicts, lists, strings, numbers), so
``torch.load(..., weights_only=True)`` reads it:

    format          "puma-ibvs-ann"
    format_version  FORMAT_VERSION
    network         AnnNetwork.config(): n_in, n_err, form, hidden, activation
    state_dict      weights and the normalization buffers (in_mean, in_std, out_mean, out_scale)
    input_layout    [[block, size], ...] (controllers.ann.inputs.INPUT_BLOCKS)
    num_points      N, the number of image features the network was trained on
    teacher         "rives" | "ibvs";  form: "direct" | "structured"
    period_s        control period T of the patterns (dq = qdot T)
    input_min/max   per-input range of the training data
    provenance      seed, ranges, code version, config, timings, ...
    metrics         validation loss etc.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import torch

from controllers.ann.errors import CheckpointError
from controllers.ann.inputs import check_layout, layout_width
from controllers.ann.network import FORMS, AnnNetwork

FORMAT = "puma-ibvs-ann"
FORMAT_VERSION = 1
REQUIRED = ("format", "format_version", "network", "state_dict", "input_layout", "num_points",
            "teacher", "form", "period_s", "provenance")
TEACHERS = ("rives", "ibvs")
FACTORED_LAYOUT = [["factored", 0]]  # the factored form computes each network's own inputs
FACTORED_NETS = {"ibvs": ({"joint", "image"}, set()),  # teacher: (required, optional)
                 "rives": ({"joint", "image", "trans"}, {"epi"})}


def checkpoint_dict(model: AnnNetwork, meta: dict) -> dict:
    """The dict that is saved: `meta` (layout, num_points, teacher, ...) plus the weights."""
    d = dict(meta)
    d.update(format=FORMAT, format_version=FORMAT_VERSION, network=model.config(),
             form=model.form,
             state_dict={k: v.detach().cpu().clone() for k, v in model.state_dict().items()})
    return d


def save_checkpoint(path: Path | str, model: AnnNetwork, meta: dict) -> Path:
    """Write the checkpoint atomically; returns the path."""
    from common.io import atomic_write

    d = checkpoint_dict(model, meta)
    validate(d, "<in memory>")  # never write a file that would not load

    buf = io.BytesIO()
    torch.save(d, buf)
    try:  # what is written must load with weights_only=True
        torch.load(io.BytesIO(buf.getvalue()), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"checkpoint for {path} would not load with weights_only=True "
                              f"(non-plain content in the metadata?): {e}") from e

    def write(p: Path) -> None:
        p.write_bytes(buf.getvalue())

    return atomic_write(path, write)


def save_factored_checkpoint(path: Path | str, model, meta: dict) -> Path:
    """Write a factored-form checkpoint (controllers.ann.factored.FactoredModel) atomically."""
    from common.io import atomic_write

    d = dict(meta)
    d.update(format=FORMAT, format_version=FORMAT_VERSION, network=model.config(),
             form="factored",
             state_dict={k: v.detach().cpu().clone() for k, v in model.state_dict().items()})
    validate(d, "<in memory>")
    buf = io.BytesIO()
    torch.save(d, buf)
    try:
        torch.load(io.BytesIO(buf.getvalue()), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"checkpoint for {path} would not load with weights_only=True: "
                              f"{e}") from e
    return atomic_write(path, lambda p: p.write_bytes(buf.getvalue()))


def _validate_factored(d: dict, source: str) -> None:
    net = d["network"]
    if not (isinstance(net, dict) and net.get("form") == "factored"
            and isinstance(net.get("nets"), dict)):
        raise CheckpointError(f"{source}: factored form without a 'nets' description ({net!r})")
    names = set(net["nets"])
    need, optional = FACTORED_NETS[d["teacher"]]
    if not need <= names:
        raise CheckpointError(f"{source}: factored form for teacher {d['teacher']!r} needs the "
                              f"networks {sorted(need)}, has {sorted(names)} (missing "
                              f"{sorted(need - names)})")
    if names - need - optional:
        raise CheckpointError(f"{source}: factored form for teacher {d['teacher']!r} has the "
                              f"network(s) {sorted(names - need - optional)} it does not use "
                              f"(a mislabelled teacher?)")
    if _plain_layout(d["input_layout"]) != FACTORED_LAYOUT:
        raise CheckpointError(f"{source}: wrong input layout {d['input_layout']!r} for the "
                              f"factored form (expected {FACTORED_LAYOUT})")
    n = d["num_points"]
    want = {"joint": (10, 6, 6), "image": (4 * n, 6, 2 * n), "trans": (3 * n, 3, 2 * n),
            "epi": (9 + 2 * n, 3, n)}
    for k, c in net["nets"].items():
        if k not in want or not isinstance(c, dict):
            raise CheckpointError(f"{source}: unknown network {k!r} in the factored form")
        got = (c.get("n_in"), c.get("rows"), c.get("cols"))
        if got != want[k]:
            raise CheckpointError(f"{source}: network {k!r} has (inputs, rows, cols) {got}, "
                                  f"{want[k]} for {n} features")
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


def validate(d: object, source: str, num_points: int | None = None,
             input_layout: list | None = None) -> None:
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
        raise CheckpointError(f"{source}: teacher {d['teacher']!r} is not one of {TEACHERS}")
    if not isinstance(d["state_dict"], dict):
        raise CheckpointError(f"{source}: state_dict must be a dict of tensors, got "
                              f"{type(d['state_dict']).__name__}")
    if d["form"] == "factored":
        _validate_factored(d, source)
        if input_layout is not None and _plain_layout(input_layout) != FACTORED_LAYOUT:
            raise CheckpointError(f"{source}: input layout {FACTORED_LAYOUT} (factored form) "
                                  f"differs from the expected {_plain_layout(input_layout)}")
        return
    try:
        layout = check_layout(d["input_layout"], n, source)
    except ValueError as e:
        raise CheckpointError(f"wrong input layout: {e}") from e
    if input_layout is not None and [list(x) for x in input_layout] != layout:
        raise CheckpointError(f"{source}: input layout {layout} differs from the expected "
                              f"{[list(x) for x in input_layout]}")
    net = d["network"]
    if d["form"] not in FORMS:
        raise CheckpointError(f"{source}: form {d['form']!r} is not one of "
                              f"{(*FORMS, 'factored')}")
    if not isinstance(net, dict) or net.get("form") != d["form"]:
        raise CheckpointError(f"{source}: form {d['form']!r}, but the network is described as "
                              f"form {net.get('form') if isinstance(net, dict) else net!r}")
    if net.get("n_in") != layout_width(layout):
        raise CheckpointError(f"{source}: network has {net.get('n_in')} inputs, the input "
                              f"layout {layout} has {layout_width(layout)}")
    if net.get("n_err") != 2 * n:
        raise CheckpointError(f"{source}: network error size {net.get('n_err')} does not match "
                              f"2 x {n} features")


def model_from_state(d: dict, source: str = "<in memory>") -> tuple[AnnNetwork, dict]:
    """Build the network from a (validated) checkpoint dict; returns (model, meta)."""
    validate(d, source)
    net = d["network"]
    if d["form"] == "factored":
        return _factored_from_state(d, source)
    try:
        model = AnnNetwork(net["n_in"], net["n_err"], net["form"], net["hidden"],
                           net["activation"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source}: weights do not fit the network {net}: {e}") from e
    return _loaded(model, d, source, f"the network {net}")


def check_state_dict(sd: object, expected: dict, source: str, what: str) -> None:
    """The stored tensors are exactly the network's: the same names, each a tensor of the
    network's shape, all of one floating dtype. CheckpointError naming `source` and the
    tensors, so that nothing loads with a default or random weight."""
    if not isinstance(sd, dict):
        raise CheckpointError(f"{source}: state_dict must be a dict of tensors, got "
                              f"{type(sd).__name__}")
    missing = sorted(set(expected) - set(sd))
    extra = sorted(set(sd) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{source}: the weights do not match {what}: missing tensors "
                              f"{missing}, unexpected tensors {extra}")
    dtypes = set()
    for k, want in expected.items():
        t = sd[k]
        if not isinstance(t, torch.Tensor):
            raise CheckpointError(f"{source}: state_dict entry {k!r} is a "
                                  f"{type(t).__name__}, not a tensor")
        if tuple(t.shape) != tuple(want.shape):
            raise CheckpointError(f"{source}: tensor {k!r} has shape {tuple(t.shape)}, "
                                  f"{what} needs {tuple(want.shape)}")
        if not t.dtype.is_floating_point:
            raise CheckpointError(f"{source}: tensor {k!r} has dtype {t.dtype}, not a floating "
                                  f"point type")
        dtypes.add(t.dtype)
    if len(dtypes) > 1:
        raise CheckpointError(f"{source}: the tensors mix dtypes {sorted(map(str, dtypes))}")


def _loaded(model: torch.nn.Module, d: dict, source: str, what: str):
    """Load d's state_dict into model (strict, in the stored dtype), check every tensor is
    finite; (model, meta)."""
    check_state_dict(d["state_dict"], model.state_dict(), source, what)
    dtype = next(iter(d["state_dict"].values())).dtype
    try:
        model = model.to(dtype)
        model.load_state_dict(d["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source}: weights do not fit {what}: {e}") from e
    for name, t in model.state_dict().items():
        if not torch.all(torch.isfinite(t)):
            raise CheckpointError(f"{source}: tensor {name!r} has non-finite values")
    model.eval()
    return model, {k: v for k, v in d.items() if k != "state_dict"}


def _factored_from_state(d: dict, source: str):
    from controllers.ann.factored import FactoredModel

    try:
        model = FactoredModel(d["network"]["nets"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source}: weights do not fit the factored networks: {e}") from e
    return _loaded(model, d, source, "the factored networks")


def load_checkpoint(path: Path | str, num_points: int | None = None,
                    input_layout: list | None = None) -> tuple[AnnNetwork, dict]:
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
    validate(d, f"checkpoint {path}", num_points, input_layout)
    return model_from_state(d, f"checkpoint {path}")


def state_for_workers(model: AnnNetwork, meta: dict) -> dict:
    """A picklable checkpoint dict (for DAgger rollouts in worker processes)."""
    return checkpoint_dict(model, meta)
