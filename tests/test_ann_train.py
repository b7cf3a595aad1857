"""Training from scratch (small): patterns, the fit, and the trained net in the loop."""

import dataclasses

import numpy as np
import pytest
from references import PlantReference, fd_interaction

from experiments.training.patterns import (
    TaskRanges,
    generate_patterns,
    load_dataset,
    sample_task,
    task_rng,
)
from experiments.training.train import (
    NetworkParams,
    OptimParams,
    TrainConfig,
    load_train_config,
    train_pipeline,
)
from simulation.scenario import load_scenario


def test_default_training_config_parses():
    from experiments.training.train import TRAINING_DIR

    cfg = load_train_config(TRAINING_DIR / "default.yaml")
    assert cfg.teacher in ("rives", "ibvs") and cfg.form in cfg.forms
    assert len(cfg.network.hidden) == 2  # the chapter's four layers


def test_bad_training_config_names_the_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("teacher: magic\n")
    with pytest.raises(ValueError, match="bad.yaml: 'teacher' must be rives or ibvs"):
        load_train_config(p)


def test_patterns_do_not_depend_on_worker_count():
    base = load_scenario("case_study")
    a = generate_patterns(base, "ibvs", TaskRanges(), 3, 8, seed=5, workers=1, progress=False)
    b = generate_patterns(base, "ibvs", TaskRanges(), 3, 8, seed=5, workers=2, progress=False)
    for k in ("dq", "s", "q", "dq_prev", "task"):
        np.testing.assert_array_equal(a[k], b[k])
    # the label is the teacher's qdot T, and dq_prev is the previous label
    assert np.allclose(a["dq_prev"][1:8], a["dq"][0:7])
    assert np.all(a["dq_prev"][0] == 0)


def test_train_small_network_and_servo_a_near_task(tmp_path):
    cfg = TrainConfig(
        scenario="case_study", teacher="ibvs", patterns=40, steps=80,
        ranges=TaskRanges(posture_range_rad=[0.05] * 6, target_xyz_range_m=[0.01] * 3,
                          target_rpy_range_deg=[3.0] * 3),
        dagger_rounds=1, dagger_patterns=10, forms=["structured"], form="structured",
        network=NetworkParams(hidden=[64, 64], structured_layout=["s", "q"]),
        optim=OptimParams(epochs=30, dagger_epochs=10, batch_size=256, lr=3e-3),
        seed=1, workers=1)
    summary = train_pipeline(cfg, tmp_path, workers=1, progress=False)
    for name in ("ann_structured.pt", "dataset.npz", "learning_curve.png", "train.json"):
        assert (tmp_path / name).is_file()
    table, prov = load_dataset(tmp_path / "dataset.npz")
    assert prov["teacher"] == "ibvs" and prov["seed"] == 1
    assert prov["layouts"]["structured"] == [["s", 16], ["q", 6]]
    assert set(np.unique(table["form"])) == {-1, 0}  # teacher patterns and DAgger patterns

    from controllers.ann.controller import AnnLaw
    from experiments.training.patterns import _kinematics
    from simulation.kinematic_loop import rollout

    kin = _kinematics()
    base = load_scenario("case_study")
    task, _ = sample_task(base, cfg.ranges, task_rng(99, 1000, 0), kin, displacement_scale=0.3)
    law = AnnLaw.from_checkpoint(summary["checkpoint"], task.camera, kin, task.period_s, 8)
    r = rollout(task, law, kin, steps=300)
    err = r.feature_error_px()
    assert err[0] > 10.0
    assert err[-1] < 2.0, f"final error {err[-1]:.2f} px (start {err[0]:.1f} px)"
    assert dataclasses.asdict(cfg)["teacher"] == "ibvs"


def test_teacher_jacobian_matches_the_analytic_ibvs_map_at_the_goal():
    """At e = 0 the IBVS command's local map is -lambda T J_C^-1 L^+ diag(fx, fy, ...)."""
    from experiments.training.patterns import make_teacher, teacher_jacobian
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task
    from simulation.kinematic_loop import rollout

    kin = PumaKinematics()
    base = load_scenario("case_study")
    task = resolve_task(base, kin)
    law = make_teacher(base, "ibvs", task, kin)
    obs = []
    rollout(task, law, kin, steps=1, q0=task.q_desired, on_frame=lambda k, o, c: obs.append(o))
    o = obs[0]
    assert o.feature_error_px() < 1e-6
    G = teacher_jacobian(law, o, law.initial_memory(), task.camera, task.period_s)
    cam = task.camera
    D = np.diag(np.tile([cam.fx, cam.fy], task.num_points))  # d(uv)/ds, px per unit
    # Independent references: the pixel interaction matrix L by finite differences of a
    # hand-written projection, and J_C from a MultibodyPlant of its own.
    ref = PlantReference().set(o.q)
    p_WM = (task.X_WT0[:3, :3] @ task.p_TM.T + task.X_WT0[:3, 3:4]).T
    L = fd_interaction(cam, ref.X_WC().GetAsMatrix4(), p_WM)
    G_ref = -law.gain * task.period_s * np.linalg.solve(ref.J_C(), np.linalg.pinv(L) @ D)
    np.testing.assert_allclose(G, G_ref, rtol=1e-5, atol=1e-6 * np.abs(G_ref).max())


def test_consistent_gain_maps_e_to_dq_with_the_smallest_change():
    from experiments.training.patterns import consistent_gain

    rng = np.random.default_rng(3)
    G, e, dq = rng.normal(size=(4, 6, 16)), rng.normal(size=(4, 16)), rng.normal(size=(4, 6))
    M = consistent_gain(G, e, dq)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", M, e), dq, atol=1e-12)
    # the correction is rank one along e: it leaves every direction orthogonal to e alone
    w = rng.normal(size=(4, 16))
    w -= (np.sum(w * e, 1) / np.sum(e * e, 1))[:, None] * e
    np.testing.assert_allclose(np.einsum("bij,bj->bi", M - G, w), 0.0, atol=1e-12)
