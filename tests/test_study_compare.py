"""`run.py compare`'s held-out tasks are never tasks the network was trained on, for any
evaluation seed and any checkpoint: each task's random generator (the PCG64 state that
draws it) is compared with every generator the checkpoint's training drew its tasks from."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

import run
from common.paths import PROJECT_ROOT
from common.seeds import EVAL_STREAM
from experiments import compare, evaluation
from experiments.training import patterns
from experiments.training.train import TrainConfig, check_config

CHECKPOINTS = [PROJECT_ROOT / "controllers/ann/default.pt",
               PROJECT_ROOT / "controllers/ann/ibvs_taught.pt"]


class _Stop(Exception):
    pass


def _state(rng: np.random.Generator) -> tuple[int, int]:
    s = rng.bit_generator.state["state"]
    return int(s["state"]), int(s["inc"])


def compare_jobs(monkeypatch, argv: list[str]) -> list:
    """The jobs `compare.main(argv)` submits, without running them (its batches are recorded
    and answered empty; it stops at the Drake case study, which follows every batch)."""
    jobs = []

    def record(batch, workers, desc, progress=True, fn=None):
        jobs.extend(batch)
        return [{} for _ in batch]

    def stop(*a, **k):
        raise _Stop

    with monkeypatch.context() as mp:
        mp.setattr(compare, "run_jobs", record)
        mp.setattr(compare, "summarize_tasks", lambda res: {"tasks": len(res)})
        mp.setattr(compare, "summarize_streams", lambda res, seed: {
            "streams": [], "pooled": {"tasks": len(res)}, "worst_stream": {}})
        mp.setattr(compare, "drake_case_study", stop)
        with pytest.raises(_Stop):
            compare.main(argv)
    return jobs


def held_out_states(monkeypatch, tmp_path, checkpoint, seed: int) -> set:
    """The generators of every random task `compare` evaluates (run through its main, the
    rollouts cut off where each task is drawn)."""
    jobs = compare_jobs(monkeypatch, [
        "--checkpoint", str(checkpoint), "--tasks", "40", "--sweep-tasks", "10", "--scales",
        "0.5", "1", "2", "3", "--seed", str(seed), "--quiet", "--out", str(tmp_path / "cmp")])
    drawn = []

    def capture(base, ranges, rng, *a, **k):
        drawn.append(_state(rng))
        raise _Stop

    with monkeypatch.context() as mp:
        mp.setattr(evaluation, "sample_task", capture)
        for job in jobs:
            if not job.case_study:
                with pytest.raises(_Stop):
                    evaluation.eval_job(job)
    assert len(drawn) == 3 * 40 + 3 * 10  # 3 held-out streams and three other scales
    assert all(j.seed == seed for j in jobs)
    return set(drawn)


def training_states(cfg: dict, prov: dict) -> set:
    """Every generator training drew tasks from: the streams the checkpoint records (the
    teacher's and the noisy teacher's), each with the config's task count."""
    seed = int(cfg["seed"])
    streams = compare.training_streams(prov)
    assert streams == set(prov["train_tasks"]["streams"]) == {0, 1}
    return {_state(patterns.task_rng(seed, s, i)) for s in streams
            for i in range(int(cfg["patterns"]))}


@pytest.mark.parametrize("checkpoint", CHECKPOINTS, ids=lambda p: p.name)
def test_held_out_tasks_are_disjoint_from_every_training_stream(monkeypatch, tmp_path,
                                                                checkpoint):
    prov = torch.load(checkpoint, weights_only=True)["provenance"]
    cfg = prov["config"]
    train = training_states(cfg, prov)
    assert len(train) == len(compare.training_streams(prov)) * int(cfg["patterns"])
    # the default seed, the training's own seed, the range ends
    for seed in sorted({12345, int(cfg["seed"]), 0, 1, 2**32 - 1}):
        held = held_out_states(monkeypatch, tmp_path, checkpoint, seed)
        assert len(held) == 150  # 150 distinct tasks
        assert not held & train, seed


def test_a_seed_beyond_one_word_is_refused_everywhere(capsys):
    """numpy splits an int >= 2^32 into 32-bit words and pads short entropy with zeros:
    training seed 12345 + 1000 * 2^32 would draw held-out task 0 of seed 12345 as its
    task (stream 0, index 0). Such seeds are refused, in training and in compare."""
    a = 12345
    same = np.random.default_rng([a + EVAL_STREAM * 2**32, 0, 0]).uniform(size=3)
    np.testing.assert_array_equal(same, np.random.default_rng([a, EVAL_STREAM, 0]).uniform(
        size=3))  # the premise: numpy's own behaviour
    for bad in (a + EVAL_STREAM * 2**32, -1):
        with pytest.raises(ValueError, match="task seed must be in"):
            patterns.task_rng(bad, 0, 0)
        with pytest.raises(ValueError, match=r"'seed' must be in \[0, 2\^32\)"):
            check_config(TrainConfig(seed=bad), "cfg.yaml")
        for cmd in ("compare", "train", "montecarlo"):  # refused as it is parsed, same words
            with pytest.raises(SystemExit) as ex:
                run.main([cmd, "--seed", str(bad)])
            assert ex.value.code == 2
            assert f"run.py {cmd}: error: argument --seed: must be in [0, 2^32), got {bad}" \
                in capsys.readouterr().err
    with pytest.raises(ValueError, match="task stream must be in"):
        patterns.task_rng(0, 2**32, 0)
    with pytest.raises(ValueError, match="task task index must be in"):
        patterns.task_rng(0, 0, -1)


def test_compare_refuses_a_checkpoint_trained_on_the_evaluation_stream(tmp_path, capsys):
    """The streams a checkpoint records as drawn (provenance.train_tasks) are checked."""
    path = tmp_path / "leaky.pt"
    for ck in CHECKPOINTS:
        d = copy.deepcopy(torch.load(ck, weights_only=True))
        d["provenance"]["train_tasks"]["streams"] = [0, EVAL_STREAM]
        torch.save(d, path)
        assert compare.main(["--checkpoint", str(path), "--out", str(tmp_path / "o")]) == 2
        assert f"was trained on stream {EVAL_STREAM}, the held-out stream" in \
            capsys.readouterr().err
        assert not (tmp_path / "o").exists()


def test_sweep_tasks_are_disjoint_across_scales_beyond_500_tasks(monkeypatch, tmp_path,
                                                                 capsys):
    """Each displacement scale draws its own tasks: with 600 tasks per stream and per scale,
    no generator repeats (before, scale x0.5's tasks started at index 500 of the first
    held-out stream and so re-drew its tasks 500-599, scaled). Scales that would share their
    tasks (closer than 1e-3) are refused."""
    jobs = compare_jobs(monkeypatch, [
        "--checkpoint", str(CHECKPOINTS[1]), "--tasks", "600", "--sweep-tasks", "600",
        "--scales", "0.5", "1", "1.5", "10", "--quiet", "--out", str(tmp_path / "cmp")])
    random = [j for j in jobs if not j.case_study]
    assert len(random) == 3 * 600 + 3 * 600
    states = {_state(patterns.task_rng(j.seed, j.stream, j.index)) for j in random}
    assert len(states) == len(random)
    assert max(j.index for j in random) < 2**32
    assert compare.main(["--scales", "0.5", "0.5004", "--quiet"]) == 2
    assert "differ by at least 0.001" in capsys.readouterr().err
