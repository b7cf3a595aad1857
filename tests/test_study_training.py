"""The training pipeline's split and shards, against their stated rules: a task (stream,
index) is in the validation fold iff its own draw U(0, 1) from default_rng([seed, 77,
stream, index]) is below val_fraction, so no task straddles the split (in any round, any
stream, any index); the pattern shards hold every rollout once and the data set is exactly
their union."""

from __future__ import annotations

import json

import numpy as np
import pytest

import run
from common.paths import PROJECT_ROOT
from experiments.training.factored import task_folds
from experiments.training.train import split_groups, training_arrays


def own_draw(seed: int, stream: int, task: int) -> float:
    return float(np.random.default_rng([seed, 77, stream, task]).uniform())


# rounds, streams and task indices of every kind the pipeline makes: the teacher's (0),
# the noisy teacher's (1), DAgger rounds of two forms (101, 102, 201), indices past 10^4
TASKS = [(0, 0, i) for i in range(12)] + [(0, 1, i) for i in range(12)] + \
        [(1, 101, i) for i in range(12)] + [(2, 102, i) for i in range(6)] + \
        [(1, 201, i) for i in range(6)] + [(0, 0, 12_345), (0, 1, 99_999)]


def _table(tasks, per_task=3, n_points=2):
    rows = [t for t in tasks for _ in range(per_task)]
    n = len(rows)
    r, s, t = (np.array(c, dtype=np.int64) for c in zip(*rows, strict=True))
    rng = np.random.default_rng(0)
    return {"round": r, "stream": s, "task": t, "all_visible": np.ones(n, bool),
            "dq_prev": rng.normal(size=(n, 6)), "s": rng.normal(size=(n, 2 * n_points)),
            "s_desired": rng.normal(size=(n, 2 * n_points)), "q": rng.normal(size=(n, 6)),
            "dq": rng.normal(size=(n, 6))}


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_every_task_is_in_the_fold_of_its_own_draw(seed):
    tab = _table(TASKS)
    data = training_arrays(tab, [["dq_prev", 6], ["e", 4], ["s", 4], ["q", 6]])
    val = split_groups(data["group"], 0.5, seed)
    want = np.array([own_draw(seed, s, t) < 0.5 for s, t in
                     zip(tab["stream"], tab["task"], strict=True)])
    np.testing.assert_array_equal(val, want)
    for key in set(zip(tab["stream"], tab["task"], strict=True)):  # never split inside a task
        m = (tab["stream"] == key[0]) & (tab["task"] == key[1])
        assert len(set(val[m])) == 1
    assert 0 < val.sum() < len(val)
    # the factored trainer's folds follow the same rule
    np.testing.assert_array_equal(task_folds(tab["stream"], tab["task"], 0.5, seed), want)


def test_a_task_keeps_its_fold_whatever_else_is_in_the_data():
    tab = _table(TASKS)
    layout = [["dq_prev", 6], ["e", 4], ["s", 4], ["q", 6]]
    full = split_groups(training_arrays(tab, layout)["group"], 0.3, 5)
    part = _table(TASKS[::3])
    sub = split_groups(training_arrays(part, layout)["group"], 0.3, 5)
    idx = {k: full[i] for i, k in enumerate(zip(tab["stream"], tab["task"], strict=True))}
    assert [idx[k] for k in zip(part["stream"], part["task"], strict=True)] == sub.tolist()


@pytest.fixture(scope="module")
def tiny_training(tmp_path_factory):
    """`run.py train` on a tiny config: 6 teacher tasks (3 noisy), 1 DAgger round of 3."""
    d = tmp_path_factory.mktemp("train")
    text = (PROJECT_ROOT / "scenarios/training/smoke.yaml").read_text()
    for a, b in (("patterns: 12", "patterns: 6"), ("steps: 60", "steps: 12"),
                 ("dagger_rounds: 2", "dagger_rounds: 1"),
                 ("dagger_patterns: 6", "dagger_patterns: 3"),
                 ("forms: [structured, direct]", "forms: [structured]"),
                 ("hidden: [128, 128]", "hidden: [8]"), ("  epochs: 3", "  epochs: 1"),
                 ("dagger_epochs: 2", "dagger_epochs: 1"),
                 ("val_fraction: 0.1", "val_fraction: 0.5"), ("workers: 2", "workers: 1"),
                 ("seed: 0", "seed: 2")):
        assert a in text
        text = text.replace(a, b)
    cfg = d / "tiny.yaml"
    cfg.write_text(text + "noise: 0.3\nnoise_fraction: 0.5\n")
    out = d / "out"
    assert run.main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


def test_the_shards_hold_every_rollout_once_and_the_data_set_is_their_union(tiny_training):
    out = tiny_training
    names = sorted(p.name for p in (out / "shards").glob("*.npz"))
    assert names == [f"stream{s:05d}_task{i:06d}.npz" for s in (0, 1, 101) for i in range(3)]
    with np.load(out / "dataset.npz", allow_pickle=False) as z:
        ds = {k: z[k] for k in z.files if k != "provenance"}
    used = np.zeros(len(ds["dq"]), bool)
    for s, i in ((s, i) for s in (0, 1, 101) for i in range(3)):
        with np.load(out / "shards" / f"stream{s:05d}_task{i:06d}.npz") as z:
            shard = {k: z[k] for k in ("dq", "q", "frame")}
        m = (ds["stream"] == s) & (ds["task"] == i)
        assert m.sum() == len(shard["dq"]) == 12  # steps: 12 frames per rollout
        assert set(ds["round"][m]) == {1 if s == 101 else 0}
        order = np.argsort(ds["frame"][m], kind="stable")
        np.testing.assert_array_equal(ds["dq"][m][order], shard["dq"])
        np.testing.assert_array_equal(ds["q"][m][order], shard["q"])
        assert not used[m].any()
        used |= m
    assert used.all()  # nothing in the data set that is not in a shard


def test_the_validation_counts_follow_each_tasks_own_draw(tiny_training):
    out = tiny_training
    summary = json.loads((out / "train.json").read_text())
    rounds = summary["forms"]["structured"]["rounds"]
    with np.load(out / "dataset.npz", allow_pickle=False) as z:
        ds = {k: z[k] for k in z.files if k != "provenance"}
    for r, st in enumerate(rounds):  # round r trains on rounds 0..r of the data
        m = ds["all_visible"].astype(bool) & (ds["round"] <= r)
        val = np.array([own_draw(2, s, t) < 0.5 for s, t in
                        zip(ds["stream"][m], ds["task"][m], strict=True)])
        assert 0 < val.sum() < len(val)
        assert (st["n_val"], st["n_train"]) == (int(val.sum()), int((~val).sum())), r
