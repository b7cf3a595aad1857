"""Checkpoint files of the neural servo: round trip and every error case with its message."""

import io

import pytest
import torch

from controllers.ann.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from controllers.ann.network import GainNetworks


def tiny(n_points=8, teacher="ibvs"):
    """Gain networks of the right shapes for n_points marks (tiny hidden layers)."""
    torch.manual_seed(0)
    n = n_points
    nets = {"joint": {"n_in": 10, "rows": 6, "cols": 6, "hidden": [8, 8]},
            "image": {"n_in": 4 * n, "rows": 6, "cols": 2 * n, "hidden": [8, 8]}}
    if teacher == "rives":
        nets["trans"] = {"n_in": 3 * n, "rows": 3, "cols": 2 * n, "hidden": [8, 8]}
    model = GainNetworks(nets)
    meta = {"num_points": n_points, "teacher": teacher, "period_s": 0.02,
            "provenance": {"seed": 0}}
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
    for name, net in model.nets.items():
        x = torch.randn(5, net.n_in)
        with torch.no_grad():
            assert torch.equal(loaded.nets[name](x), net(x)), name
    assert meta["teacher"] == "ibvs" and meta["form"] == "factored"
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


def test_networks_that_do_not_fit_the_features(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    nets = dict(d["network"]["nets"])
    nets["image"] = dict(nets["image"], n_in=31)
    rewrite(path, network={"form": "factored", "nets": nets})
    with pytest.raises(CheckpointError, match=r"network 'image' has \(inputs, rows, cols\) "
                       r"\(31, 6, 16\), \(32, 6, 16\) for 8 features"):
        load_checkpoint(path)


def test_a_rives_taught_checkpoint_needs_the_trans_network(saved):
    path, _ = saved
    rewrite(path, teacher="rives")
    with pytest.raises(CheckpointError, match=r"teacher 'rives' needs the networks \['image', "
                       r"'joint', 'trans'\]"):
        load_checkpoint(path)


def test_weights_that_do_not_fit_the_description(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    nets = dict(d["network"]["nets"])
    nets["joint"] = dict(nets["joint"], hidden=[9, 8])
    rewrite(path, network={"form": "factored", "nets": nets})
    with pytest.raises(CheckpointError, match=r"'nets.joint.mlp.0.weight' has shape \(8, 10\)"):
        load_checkpoint(path)


def test_non_finite_weights(saved):
    path, _ = saved
    d = torch.load(path, weights_only=True)
    sd = dict(d["state_dict"])
    sd["nets.image.mlp.0.weight"] = torch.full_like(sd["nets.image.mlp.0.weight"], float("nan"))
    rewrite(path, state_dict=sd)
    with pytest.raises(CheckpointError, match="'nets.image.mlp.0.weight' has non-finite"):
        load_checkpoint(path)


def test_not_a_checkpoint_dict(tmp_path):
    p = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, p)
    with pytest.raises(CheckpointError, match="not a neural-servo checkpoint"):
        load_checkpoint(p)


def test_older_checkpoints_odd_sign_must_be_all_ones(saved):
    """Checkpoints written with the removed epi network's odd symmetry carry an all-ones
    odd_sign buffer per network (the shipped ones do): accepted; anything else is refused."""
    path, _ = saved
    d = torch.load(path, weights_only=True)
    sd = dict(d["state_dict"], **{"nets.joint.odd_sign": torch.ones(10)})
    rewrite(path, state_dict=sd)
    load_checkpoint(path)
    sd["nets.joint.odd_sign"] = -torch.ones(10)
    rewrite(path, state_dict=sd)
    with pytest.raises(CheckpointError, match="'nets.joint.odd_sign' is not all ones"):
        load_checkpoint(path)
