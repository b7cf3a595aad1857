"""The training pipeline's split and shards, against their stated rules: a task (stream,
index) is in the validation fold iff its own draw U(0, 1) from default_rng([seed, 77,
stream, index]) is below val_fraction, so no task straddles the split (any stream, any
index); the state shards hold every rollout once, and the fitted networks' sample counts are
the ones the rule and the shards give."""

from __future__ import annotations

import json

import numpy as np
import pytest

import run
from common.paths import PROJECT_ROOT
from experiments.training.fit import task_folds


def own_draw(seed: int, stream: int, task: int) -> float:
    return float(np.random.default_rng([seed, 77, stream, task]).uniform())


# streams and task indices of every kind: the teacher's (0), the noisy teacher's (1), other
# stream ids, indices past 10^4
TASKS = [(0, i) for i in range(12)] + [(1, i) for i in range(12)] + \
        [(101, i) for i in range(12)] + [(0, 12_345), (1, 99_999)]


def _columns(tasks, per_task=3):
    rows = [t for t in tasks for _ in range(per_task)]
    s, t = (np.array(c, dtype=np.int64) for c in zip(*rows, strict=True))
    return s, t


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_every_task_is_in_the_fold_of_its_own_draw(seed):
    stream, task = _columns(TASKS)
    val = task_folds(stream, task, 0.5, seed)
    want = np.array([own_draw(seed, s, t) < 0.5 for s, t in zip(stream, task, strict=True)])
    np.testing.assert_array_equal(val, want)
    for key in set(zip(stream, task, strict=True)):  # never split inside a task
        m = (stream == key[0]) & (task == key[1])
        assert len(set(val[m])) == 1
    assert 0 < val.sum() < len(val)


def test_a_task_keeps_its_fold_whatever_else_is_in_the_data():
    stream, task = _columns(TASKS)
    full = task_folds(stream, task, 0.3, 5)
    ps, pt = _columns(TASKS[::3])
    sub = task_folds(ps, pt, 0.3, 5)
    idx = {k: full[i] for i, k in enumerate(zip(stream, task, strict=True))}
    assert [idx[k] for k in zip(ps, pt, strict=True)] == sub.tolist()


@pytest.fixture(scope="module")
def tiny_training(tmp_path_factory):
    """`run.py train` on a tiny config: 6 RIVES teacher tasks (3 with DART noise)."""
    d = tmp_path_factory.mktemp("train")
    text = (PROJECT_ROOT / "scenarios/training/smoke.yaml").read_text()
    for a, b in (("patterns: 12", "patterns: 6"), ("steps: 60", "steps: 12"),
                 ("hidden: [32, 32]", "hidden: [8]"), ("joint_samples: 2000",
                                                       "joint_samples: 200"),
                 ("  epochs: 3", "  epochs: 1"), ("joint_epochs: 3", "joint_epochs: 1"),
                 ("val_fraction: 0.2", "val_fraction: 0.5"), ("workers: 2", "workers: 1"),
                 ("seed: 0", "seed: 2")):
        assert a in text
        text = text.replace(a, b)
    cfg = d / "tiny.yaml"
    cfg.write_text(text + "noise: 0.3\nnoise_fraction: 0.5\n")
    out = d / "out"
    assert run.main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


def _shards(out):
    res = {}
    for s, i in ((s, i) for s in (0, 1) for i in range(3)):
        with np.load(out / "shards" / f"stream{s:05d}_task{i:06d}.npz") as z:
            res[s, i] = {k: z[k] for k in z.files}
    return res


def test_the_shards_hold_every_rollout_once(tiny_training):
    out = tiny_training
    names = sorted(p.name for p in (out / "shards").glob("*.npz"))
    assert names == [f"stream{s:05d}_task{i:06d}.npz" for s in (0, 1) for i in range(3)]
    for (s, i), shard in _shards(out).items():
        assert len(shard["dq"]) == 12  # steps: 12 frames per rollout
        assert set(shard["stream"]) == {s} and set(shard["task"]) == {i}
        np.testing.assert_array_equal(shard["frame"], np.arange(12))


def test_the_validation_counts_follow_each_tasks_own_draw(tiny_training):
    """The trans network's samples are the shards' all-visible phase-1 and phase-2 states,
    each with 2 jittered copies (augment: 2); its validation ones are those of the tasks
    whose own draw is below 0.5."""
    out = tiny_training
    summary = json.loads((out / "train.json").read_text())
    n_val = n_train = 0
    for (s, i), shard in _shards(out).items():
        used = shard["visible"].all(axis=1) & ((np.abs(shard["phase"] - 2) < 0.5)
                                               | (shard["phase"] < 1.5))
        if own_draw(2, s, i) < 0.5:
            n_val += 3 * int(used.sum())
        else:
            n_train += 3 * int(used.sum())
    trans = summary["nets"]["trans"]
    assert 0 < n_val and 0 < n_train
    assert (trans["n_val"], trans["n_train"]) == (n_val, n_train)
