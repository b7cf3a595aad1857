"""Training from scratch (small): the teacher's states, the fit, and the trained law in the
loop."""

import dataclasses

import numpy as np
import pytest

from experiments.training.patterns import (
    StateJob,
    TaskRanges,
    run_jobs,
    run_state_job,
    sample_task,
    task_rng,
)
from experiments.training.train import (
    NetworkParams,
    TrainConfig,
    load_train_config,
    train_pipeline,
)
from simulation.scenario import load_scenario


def test_shipped_training_configs_parse():
    from experiments.training.train import TRAINING_DIR

    paths = sorted(TRAINING_DIR.glob("*.yaml"))  # every shipped config, new ones too
    assert {p.stem for p in paths} >= {"default", "ibvs", "smoke", "chapter", "partitioned"}
    for path in paths:
        cfg = load_train_config(path)
        assert cfg.teacher in ("rives", "ibvs", "pbvs", "ibvs2half", "partitioned"), path
        assert len(cfg.networks.hidden) == 2, path  # the chapter's four layers


def test_bad_training_config_names_the_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("teacher: magic\n")
    with pytest.raises(ValueError, match="bad.yaml: teacher 'magic' is not one of"):
        load_train_config(p)
    p.write_text("dagger_rounds: 2\n")  # a removed key is refused, not ignored
    with pytest.raises(ValueError, match="bad.yaml: does not match TrainConfig"):
        load_train_config(p)
    p.write_text("patterns: 1000001\n")
    with pytest.raises(ValueError, match=r"'patterns' must be in \[2, 10\^6\]"):
        load_train_config(p)


def test_states_do_not_depend_on_worker_count():
    base = load_scenario("case_study")
    jobs = [StateJob(base, "ibvs", TaskRanges(), 5, 0, i, 8) for i in range(3)]
    a = run_jobs(jobs, 1, "states", False, run_state_job)
    b = run_jobs(jobs, 2, "states", False, run_state_job)
    for ra, rb in zip(a, b, strict=True):
        for k in ("dq", "xy", "q", "Z", "task"):
            np.testing.assert_array_equal(ra[k], rb[k])
    # the recorded dq is the step the kinematic loop took: q_{k+1} = q_k + dq_k
    np.testing.assert_allclose(a[0]["q"][1:], a[0]["q"][:-1] + a[0]["dq"][:-1], atol=1e-15)
    assert np.all(a[0]["task"] == 0) and np.all(a[2]["task"] == 2)


def test_train_small_networks_and_servo_a_near_task(tmp_path):
    cfg = TrainConfig(
        scenario="case_study", teacher="ibvs", patterns=40, steps=60,
        ranges=TaskRanges(posture_range_rad=[0.05] * 6, target_xyz_range_m=[0.01] * 3,
                          target_rpy_range_deg=[3.0] * 3),
        networks=NetworkParams(hidden=[64, 64], joint_hidden=[64, 64], joint_samples=20_000,
                               epochs=30, joint_epochs=30, batch_size=256),
        seed=1, workers=1)
    summary = train_pipeline(cfg, tmp_path, workers=1, progress=False)
    for name in ("ann.pt", "learning_curve.png", "train.json"):
        assert (tmp_path / name).is_file()
    assert len(list((tmp_path / "shards").glob("*.npz"))) == 40  # one per task: resumable
    assert set(summary["nets"]) == {"joint", "image"}

    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.law import AnnLaw
    from experiments.training.patterns import kinematics
    from simulation.kinematic_loop import rollout

    _, meta = load_checkpoint(summary["checkpoint"])
    prov = meta["provenance"]
    assert meta["teacher"] == "ibvs" and prov["seed"] == 1
    assert prov["config"] == dataclasses.asdict(cfg) | {"ranges": dataclasses.asdict(cfg.ranges),
                                                        "networks": dataclasses.asdict(
                                                            cfg.networks)}
    kin = kinematics()
    base = load_scenario("case_study")
    task, _ = sample_task(base, cfg.ranges, task_rng(99, 1000, 0), kin, displacement_scale=0.3)
    law = AnnLaw.from_checkpoint(summary["checkpoint"], task.camera, kin, task.period_s, 8)
    r = rollout(task, law, kin, steps=300)
    err = r.feature_error_px()
    assert err[0] > 10.0
    assert err[-1] < 2.0, f"final error {err[-1]:.2f} px (start {err[0]:.1f} px)"
