"""Strict checkpoint loading: every tensor of the network is in the file with its shape and
dtype, nothing else is, and the form, teacher and input layout are the ones the code reads.
Each case is a shipped checkpoint changed in one place; each must be a CheckpointError that
names the file and the tensor or key (never weights left at their random initial values)."""

import copy
import re

import pytest
import torch

import run
from common.paths import PROJECT_ROOT as ROOT
from controllers.ann.checkpoint import CheckpointError, load_checkpoint

RIVES_TAUGHT = ROOT / "controllers" / "ann" / "default.pt"
IBVS_TAUGHT = ROOT / "controllers" / "ann" / "ibvs_taught.pt"
PARTITIONED_TAUGHT = ROOT / "controllers" / "ann" / "partitioned_taught.pt"


@pytest.fixture(scope="module")
def shipped():
    return {"rives": torch.load(RIVES_TAUGHT, weights_only=True),
            "ibvs": torch.load(IBVS_TAUGHT, weights_only=True),
            "partitioned": torch.load(PARTITIONED_TAUGHT, weights_only=True)}


def write(tmp_path, d, name="changed.pt"):
    path = tmp_path / name
    torch.save(d, path)
    return path


def refused(tmp_path, d, *patterns):
    """Load d from a file; it must raise CheckpointError naming the file and each pattern."""
    path = write(tmp_path, d)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path, num_points=8)
    msg = str(err.value)
    assert str(path) in msg, msg
    for p in patterns:
        assert re.search(p, msg), (p, msg)
    return msg


@pytest.mark.parametrize("teacher", ["rives", "ibvs", "partitioned"])
def test_an_unchanged_copy_loads_with_the_stored_weights(tmp_path, shipped, teacher):
    d = copy.deepcopy(shipped[teacher])
    model, meta = load_checkpoint(write(tmp_path, d), num_points=8)
    got = model.state_dict()
    stored = {k: t for k, t in d["state_dict"].items() if not k.endswith(".odd_sign")}
    assert set(got) == set(stored)  # the removed epi form's all-ones odd_sign is dropped
    for k, t in stored.items():
        assert torch.equal(got[k], t), k  # a copy of the stored tensor, bit for bit
    assert meta["teacher"] == teacher


def test_a_missing_tensor_is_named(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    del d["state_dict"]["nets.trans.mlp.2.bias"]
    refused(tmp_path, d, r"missing tensors \['nets\.trans\.mlp\.2\.bias'\]",
            r"unexpected tensors \[\]")


def test_a_missing_buffer_is_named(tmp_path, shipped):
    """The normalization buffers are weights too: without in_std the net would divide by 1."""
    d = copy.deepcopy(shipped["ibvs"])
    del d["state_dict"]["nets.image.in_std"]
    refused(tmp_path, d, r"missing tensors \['nets\.image\.in_std'\]")


def test_a_network_described_but_without_its_tensors_is_refused(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    d["state_dict"] = {k: v for k, v in d["state_dict"].items() if not k.startswith("nets.trans.")}
    msg = refused(tmp_path, d, r"missing tensors \[.*'nets\.trans\.mlp\.0\.weight'")
    # every tensor of the trans net, 10 in all (4 normalization buffers, 3 layers' weights
    # and biases; the file's all-ones odd_sign of the removed epi form is not one of them)
    assert msg.count("nets.trans.") == 10


def test_a_network_the_teacher_needs_missing_entirely_is_refused(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    del d["network"]["nets"]["trans"]
    del d["ood_range"]["trans"]
    d["state_dict"] = {k: v for k, v in d["state_dict"].items() if not k.startswith("nets.trans.")}
    refused(tmp_path, d, r"teacher 'rives' needs the networks", r"missing \['trans'\]")


def test_an_extra_tensor_is_named(tmp_path, shipped):
    d = copy.deepcopy(shipped["ibvs"])
    d["state_dict"]["nets.image.mlp.6.weight"] = torch.zeros(96, 96)
    refused(tmp_path, d, r"missing tensors \[\]",
            r"unexpected tensors \['nets\.image\.mlp\.6\.weight'\]")


def test_a_network_the_teacher_does_not_use_is_refused(tmp_path, shipped):
    """A RIVES-taught file relabelled as IBVS-taught: its trans net would be dead weight."""
    d = copy.deepcopy(shipped["rives"])
    d["teacher"] = "ibvs"
    refused(tmp_path, d, r"teacher 'ibvs' has the network\(s\) \['trans'\] it does not use")


def test_a_mis_shaped_tensor_is_named_with_both_shapes(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    d["state_dict"]["nets.joint.mlp.2.weight"] = d["state_dict"]["nets.joint.mlp.2.weight"][:, :255]
    refused(tmp_path, d, r"tensor 'nets\.joint\.mlp\.2\.weight' has shape \(256, 255\)",
            r"needs \(256, 256\)")


def test_a_description_that_does_not_fit_the_tensors_is_refused(tmp_path, shipped):
    d = copy.deepcopy(shipped["ibvs"])
    d["network"]["nets"]["image"]["hidden"] = [64, 64]
    refused(tmp_path, d, r"tensor 'nets\.image\.mlp\.0\.weight' has shape \(128, 32\)",
            r"needs \(64, 32\)")


def test_a_tensor_of_another_dtype_is_refused(tmp_path, shipped):
    """load_state_dict would cast it silently; the file is then not what was trained."""
    d = copy.deepcopy(shipped["ibvs"])
    d["state_dict"]["nets.joint.mlp.0.bias"] = d["state_dict"]["nets.joint.mlp.0.bias"].double()
    refused(tmp_path, d, r"mix dtypes \['torch\.float32', 'torch\.float64'\]")


def test_an_integer_tensor_is_refused(tmp_path, shipped):
    d = copy.deepcopy(shipped["ibvs"])
    d["state_dict"]["nets.joint.odd_sign"] = torch.ones(10, dtype=torch.int64)
    refused(tmp_path, d, r"tensor 'nets\.joint\.odd_sign' has dtype torch\.int64")


def test_a_non_tensor_entry_is_named(tmp_path, shipped):
    d = copy.deepcopy(shipped["ibvs"])
    d["state_dict"]["nets.image.in_mean"] = [0.0] * 32
    refused(tmp_path, d, r"entry 'nets\.image\.in_mean' is a list, not a tensor")


@pytest.mark.parametrize("form", ["direct", "structured", "lookup"])
def test_a_wrong_form_is_refused(tmp_path, shipped, form):
    """The removed direct / structured forms, and anything else, are named and refused."""
    d = copy.deepcopy(shipped["rives"])
    d["form"] = form
    refused(tmp_path, d, f"form '{form}': this code reads only the 'factored' gain networks")


def test_a_factored_form_with_another_network_description_is_refused(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    d["network"] = {"form": "structured", "n_in": 44, "n_err": 16}
    refused(tmp_path, d, r"network description without 'nets'")


@pytest.mark.parametrize("layout", [[["dq_prev", 6], ["e", 16], ["s", 16], ["q", 6]],
                                    [["factored", 1]], []])
def test_a_wrong_legacy_input_layout_is_refused(tmp_path, shipped, layout):
    """Older files carry input_layout [["factored", 0]]; a file may omit it, not change it."""
    d = copy.deepcopy(shipped["ibvs"])
    d["input_layout"] = layout
    refused(tmp_path, d, r"wrong input layout", r"expected \[\['factored', 0\]\] or none")
    del d["input_layout"]
    load_checkpoint(write(tmp_path, d), num_points=8)


@pytest.mark.parametrize("teacher", ["ann", "visp", "IBVS"])
def test_an_unknown_teacher_is_refused(tmp_path, shipped, teacher):
    d = copy.deepcopy(shipped["ibvs"])
    d["teacher"] = teacher
    refused(tmp_path, d, rf"teacher '{teacher}' is not one of \('rives', 'ibvs', 'pbvs', "
            r"'ibvs2half', 'partitioned'\)")


@pytest.mark.parametrize("teacher, extra", [("pbvs", "image"), ("partitioned", "image"),
                                            ("ibvs2half", "image")])
def test_networks_relabelled_with_another_teacher_are_refused(tmp_path, shipped, teacher,
                                                              extra):
    """The IBVS-taught networks (joint, image) under a teacher that declares other maps: the
    maps must be the teacher's (controllers.ann.teachers)."""
    d = copy.deepcopy(shipped["ibvs"])
    d["teacher"] = teacher
    pattern = (rf"teacher '{teacher}' has the network\(s\) \['{extra}'\] it does not use"
               if teacher == "pbvs" else rf"teacher '{teacher}' needs the networks")
    refused(tmp_path, d, pattern)


def test_a_mis_shaped_training_range_is_named(tmp_path, shipped):
    d = copy.deepcopy(shipped["rives"])
    d["ood_range"]["trans"] = [row[:-1] for row in d["ood_range"]["trans"]]
    refused(tmp_path, d, r"ood_range\['trans'\] has shape \(4, 23\), expected \(4, 24\)")
    d = copy.deepcopy(shipped["rives"])
    d["ood_range"]["epi"] = d["ood_range"]["trans"]
    refused(tmp_path, d, r"ood_range for 'epi', which is not one of the networks")
    d = copy.deepcopy(shipped["rives"])
    d["network"]["nets"]["epi"] = {"n_in": 25, "rows": 3, "cols": 8, "hidden": [8]}
    refused(tmp_path, d, r"teacher 'rives' has the network\(s\) \['epi'\] it does not use")
    d = copy.deepcopy(shipped["ibvs"])
    d["ood_range"]["joint"][3][4] = 0.0  # a zero std: the OOD score would divide by it
    refused(tmp_path, d, r"ood_range\['joint'\] has non-finite values or a std <= 0")


def test_the_command_line_refuses_a_checkpoint_without_a_network(tmp_path, shipped, capsys):
    d = copy.deepcopy(shipped["rives"])
    del d["state_dict"]["nets.image.mlp.4.weight"]
    path = write(tmp_path, d, "no_image_out.pt")
    rc = run.main(["ann", "--no-meshcat", "--out", str(tmp_path / "out"),
                   "--set", f"controller.ann.checkpoint={path}", "--set", "duration_s=0.1"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(path) in err and "nets.image.mlp.4.weight" in err and "Traceback" not in err


def test_the_partitioned_taught_checkpoint_holds_exactly_its_maps(tmp_path, shipped):
    """joint and xy (L_xy^+: 4 x 16 for 8 marks); an image network added, or xy dropped, is
    refused by name."""
    d = shipped["partitioned"]
    assert d["teacher"] == "partitioned"
    assert {k: (c["n_in"], c["rows"], c["cols"]) for k, c in d["network"]["nets"].items()} == {
        "joint": (8, 6, 6), "xy": (32, 4, 16)}
    e = copy.deepcopy(d)
    e["network"]["nets"]["image"] = copy.deepcopy(shipped["ibvs"]["network"]["nets"]["image"])
    refused(tmp_path, e, r"teacher 'partitioned' has the network\(s\) \['image'\] it does not use")
    e = copy.deepcopy(d)
    del e["network"]["nets"]["xy"]
    refused(tmp_path, e, r"teacher 'partitioned' needs the networks \['joint', 'xy'\]",
            r"missing \['xy'\]")
