"""The trainer's teacher states on the executor: shards written as tasks finish, reused on a
rerun (resume), recomputed when the job changed; the same states in memory, from shards, on
Ray."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.training import patterns
from experiments.training.patterns import StateJob, TaskRanges, run_jobs
from experiments.training.shards import run_sharded
from experiments.training.train import JOB_CPU_KEYS


def _table(base, shard_dir=None, workers=1, steps=8):
    jobs = [StateJob(base, "ibvs", TaskRanges(), 5, 0, i, steps) for i in range(4)]
    fn = patterns.run_state_job  # looked up at call time (the test below counts its calls)
    res = (run_jobs(jobs, workers, "states", False, fn) if shard_dir is None
           else run_sharded(fn, jobs, shard_dir, workers, "states", False))
    return {k: np.concatenate([r[k] for r in res]) for k in res[0]}


def _same(a: dict, b: dict) -> None:
    """The same states; the jobs' CPU-time reports (cpu_s, cpu_pid: measurements of the
    process that ran them, not states) differ from run to run."""
    assert a.keys() == b.keys()
    for k in a:
        if k in JOB_CPU_KEYS:
            continue
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


def test_shards_resume_and_give_the_in_memory_table(case_study, tmp_path, monkeypatch):
    ref = _table(case_study)
    shards = tmp_path / "shards"
    _same(_table(case_study, shards, workers=2), ref)
    files = sorted(shards.glob("*.npz"))
    assert [f.name for f in files] == [f"stream00000_task{i:06d}.npz" for i in range(4)]
    files[2].unlink()
    files[1].write_bytes(files[1].read_bytes()[:100])  # a torn shard: recomputed
    ran = []
    real = patterns.run_state_job

    def counting(job):
        ran.append(job.index)
        return real(job)

    monkeypatch.setattr(patterns, "run_state_job", counting)
    _same(_table(case_study, shards), ref)
    assert sorted(ran) == [1, 2]  # only the missing and the damaged shard
    ran.clear()
    longer = _table(case_study, shards, steps=9)  # another job: every shard is redone
    assert sorted(ran) == [0, 1, 2, 3] and len(longer["dq"]) > len(ref["dq"])


@pytest.mark.xdist_group("ray")
def test_patterns_on_ray_are_the_local_ones(case_study, ray_local):
    from experiments import parallel

    ref = _table(case_study)
    parallel.use_backend("ray")
    try:
        _same(_table(case_study, workers=2), ref)
    finally:
        parallel.use_backend("local")
