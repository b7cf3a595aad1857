"""Checkpoint files of the neural servo: round trip and every error case with its message."""

import io

import numpy as np
import pytest
import torch

from controllers.ann.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from controllers.ann.inputs import make_layout
from controllers.ann.network import AnnNetwork


def tiny(form="structured", n_points=8):
    torch.manual_seed(0)
    layout = make_layout(["dq_prev", "e_dir", "s", "q"], n_points)
    n_in = sum(s for _, s in layout)
    model = AnnNetwork(n_in, 2 * n_points, form, [8, 8], "tanh")
    meta = {"input_layout": layout, "num_points": n_points, "teacher": "ibvs",
            "period_s": 0.02, "provenance": {"seed": 0}}
    return model, meta


@pytest.fixture
def saved(tmp_path):
    model, meta = tiny()
    path = save_checkpoint(tmp_path / "net.pt", model, meta)
    return path, model


def rewrite(path, **changes):
    d = torch.load(path, weights_only=True)
    d.update(changes)
    buf = io.BytesIO()
    torch.save(d, buf)
    path.write_bytes(buf.getvalue())


def test_round_trip_gives_the_same_outputs(saved):
    path, model = saved
    loaded, meta = load_checkpoint(path, num_points=8)
    x = torch.randn(5, model.n_in)
    e = torch.randn(5, 16)
    with torch.no_grad():
        assert torch.equal(loaded(x, e), model(x, e))
    assert meta["teacher"] == "ibvs" and meta["form"] == "structured"
    assert meta["format_version"] == FORMAT_VERSION
    # plain content only: loads with weights_only=True
    assert isinstance(torch.load(path, weights_only=True), dict)


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match=r"nope\.pt does not exist"):
        load_checkpoint(tmp_path / "nope.pt")


def test_truncated_file(saved):
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"net\.pt cannot be read \(truncated or corrupt"):
        load_checkpoint(path)


def test_garbage_file(tmp_path):
    p = tmp_path / "junk.pt"
    p.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk.pt cannot be read"):
        load_checkpoint(p)


def test_wrong_format_version(saved):
    path, _ = saved
    rewrite(path, format_version=FORMAT_VERSION + 1)
    with pytest.raises(CheckpointError, match=f"net.pt: format version {FORMAT_VERSION + 1}"):
        load_checkpoint(path)


def test_wrong_feature_count(saved):
    path, _ = saved
    with pytest.raises(CheckpointError, match="trained on 8 features, but the task has 4"):
        load_checkpoint(path, num_points=4)


def test_wrong_layout_unknown_block(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    rewrite(path, input_layout=[["depth", 8]] + d["input_layout"][1:])
    with pytest.raises(CheckpointError, match="wrong input layout.*'depth' is unknown"):
        load_checkpoint(path)


def test_wrong_layout_block_size(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    lay = [list(b) for b in d["input_layout"]]
    lay[1][1] = 12
    rewrite(path, input_layout=lay)
    with pytest.raises(CheckpointError, match="'e_dir' has size 12, but 16 for 8 features"):
        load_checkpoint(path)


def test_layout_differs_from_expected(saved):
    path, _ = saved
    want = make_layout(["dq_prev", "e", "s", "q"], 8)
    with pytest.raises(CheckpointError, match="differs from the expected"):
        load_checkpoint(path, input_layout=want)


def test_layout_inconsistent_with_weights(saved):
    path, _ = saved
    rewrite(path, input_layout=make_layout(["e_dir", "s", "q"], 8))
    with pytest.raises(CheckpointError, match="network has 44 inputs, the input layout"):
        load_checkpoint(path)


def test_non_finite_weights(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    sd = dict(d["state_dict"])
    sd["mlp.0.weight"] = torch.full_like(sd["mlp.0.weight"], float("nan"))
    rewrite(path, state_dict=sd)
    with pytest.raises(CheckpointError, match="'mlp.0.weight' has non-finite values"):
        load_checkpoint(path)


def test_not_a_checkpoint_dict(tmp_path):
    p = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, p)
    with pytest.raises(CheckpointError, match="not a neural-servo checkpoint"):
        load_checkpoint(p)


def test_structured_output_is_exactly_zero_at_zero_error():
    model, _ = tiny("structured")
    x = torch.randn(4, model.n_in)
    with torch.no_grad():
        dq = model(x, torch.zeros(4, 16))
        assert torch.equal(dq, torch.zeros(4, 6))
        # and linear in e: dq(2e) = 2 dq(e) (the gain matrix depends on x only)
        e = torch.randn(4, 16)
        np.testing.assert_allclose(model(x, 2 * e).numpy(), 2 * model(x, e).numpy(), rtol=1e-5)
    direct, _ = tiny("direct")
    with torch.no_grad():  # the direct form has no such structure (the test can fail)
        assert not torch.equal(direct(x), torch.zeros(4, 6))
