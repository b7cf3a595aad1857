"""The 8 real gaps of experiments/ that seed 7's mutation sample showed (docs/mutation.md):
a nested new `compare --out`, the command named in compare's stop record, a kinematic
trial's damping, the phase table's labels, the fingerprint of a value JSON cannot write, the
first jittered copy of a training state, the recorded desired features' layout, and a
batch for the cluster backend with no jobs. Each test fails on its mutant (planted by hand)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from common.paths import PROJECT_ROOT
from simulation.scenario import load_scenario


class _Stop(Exception):
    """Raised by a recorder where the command would start its jobs."""


def _compare_until_the_jobs(tmp_path, monkeypatch, out) -> None:
    """compare.main up to its first batch (the case study), where a recorder stops it."""
    from experiments import compare

    def recorder(*a, **k):
        raise _Stop

    monkeypatch.setattr(compare, "run_jobs", recorder)
    with pytest.raises(_Stop):
        compare.main(["--no-drake", "--quiet", "--out", str(out)])


# ----------------------------------------------------------------------------- compare.main
def test_compare_makes_a_new_nested_output_folder(tmp_path, monkeypatch):
    """--out a/b/c where none of a, b, c exists: made with its parents (the probe of
    out_dir_arg removes what it made, so compare makes them itself)."""
    out = tmp_path / "new" / "nested" / "cmp"
    _compare_until_the_jobs(tmp_path, monkeypatch, out)
    assert out.is_dir()


def test_an_interrupted_compare_records_the_command_and_its_checkpoint(tmp_path,
                                                                       monkeypatch):
    """The stop record run.py writes when SIGINT stops compare: compare.json names the
    command, the status and the checkpoint."""
    from experiments import cli

    out = tmp_path / "cmp"
    try:
        _compare_until_the_jobs(tmp_path, monkeypatch, out)
        path = cli.write_stop_record("interrupted")
    finally:
        cli._STOP_RECORD.clear()
    assert path == out / "compare.json"
    rec = json.loads(path.read_text())
    assert rec["command"] == "compare" and rec["status"] == "interrupted"
    assert rec["checkpoint"] == str(PROJECT_ROOT / "controllers/ann/default.pt")


# ----------------------------------------------------------------------------- montecarlo
def test_a_kinematic_trial_reports_the_largest_damping_of_its_rollout(kin, monkeypatch):
    """Through the wrist singularity the law damps its inverse (docs: 0 < damping <= the
    controller's max_damping 0.05): the trial's max_damping is the largest the rollout
    logged, not 0."""
    from controllers.base import DIAG_INDEX
    from experiments.montecarlo import judge
    from simulation.build import make_law, resolve_task

    s = load_scenario("wrist_singularity", ["duration_s=3.0"])
    task = resolve_task(s, kin)
    seen = {}
    real = judge._rollout

    def recording(task, law, k):
        seen["r"] = real(task, law, k)
        return seen["r"]

    monkeypatch.setattr(judge, "_rollout", recording)
    row = judge._run_kinematic(task, make_law(s, task, kin), kin)
    damping = seen["r"].diagnostics[:, DIAG_INDEX["damping"]]
    assert 0 < damping.max() <= float(s.controller.max_damping)
    assert row["max_damping"] == float(damping.max())


# ----------------------------------------------------------------------------- report_ann
def test_the_phase_table_leaves_a_frame_without_a_finite_phase_out():
    """Phases are small integers (1, 2, 3; 0 counts as 3); a frame whose phase is not a
    number belongs to no phase: it is NaN in every row of the table, and no other label
    appears (before: a NaN phase became label -2^63, with a cast warning)."""
    import warnings

    from experiments.report_ann import phase_error_table

    dq_t = np.zeros((4, 6))
    dq_n = np.zeros((4, 6))
    dq_n[:, 0] = [1e-3, 2e-3, 3e-3, 4e-3]
    r = {"dq_net": dq_n, "dq_teacher": dq_t, "phase_teacher": np.array([1.0, np.nan, 2.0, 0.0])}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no cast of NaN to an integer
        t = phase_error_table([r], n_iter=4)
    assert sorted(t) == [1, 2, 3] and all(type(k) is int for k in t)
    nan = np.nan
    np.testing.assert_array_equal(t[1], [[1e-3, nan, nan, nan]])
    np.testing.assert_array_equal(t[2], [[nan, nan, 3e-3, nan]])
    np.testing.assert_array_equal(t[3], [[nan, nan, nan, 4e-3]])


# ----------------------------------------------------------------------------- training.shards
def test_a_fingerprint_takes_values_json_cannot_write_by_their_repr():
    """A job field that is a numpy scalar (np.int64, np.float32: not JSON) or a Path is
    fingerprinted by its repr: no TypeError, the same value gives the same fingerprint and
    another value another."""
    from pathlib import Path

    from experiments.training.shards import fingerprint

    for a, b in ((np.int64(3), np.int64(4)), (np.float32(0.5), np.float32(0.25)),
                 (Path("a.pt"), Path("b.pt"))):
        fa = fingerprint({"seed": a, "n": 1})
        assert fa == fingerprint({"seed": type(a)(a), "n": 1})
        assert fa != fingerprint({"seed": b, "n": 1})
        assert len(fa) == 64 and int(fa, 16) >= 0  # a SHA-256 in hex


# ----------------------------------------------------------------------------- training.train
def test_every_augmented_copy_of_a_state_is_jittered_and_the_original_is_not(tmp_path,
                                                                             monkeypatch):
    """augment 2: each recorded state enters the image network's set three times, first as
    recorded, then as two copies with their own pixel jitter (state_jitter_px 0.5 px); no
    drop-out here, so every copy keeps its marks."""
    from controllers.ann.inputs import image_inputs
    from experiments.training import shards, train
    from experiments.training.train import NetworkParams, OptimParams, TrainConfig

    states, fits = [], []
    real_sharded = shards.run_sharded

    def sharded(*a, **k):
        states.extend(real_sharded(*a, **k))
        return states

    def jobs(fit_jobs, *a, **k):
        fits.extend(fit_jobs)
        raise _Stop

    monkeypatch.setattr(shards, "run_sharded", sharded)
    monkeypatch.setattr(train, "run_jobs", jobs)
    cfg = TrainConfig(teacher="ibvs", patterns=2, steps=4, noise=0.0, workers=1, seed=1,
                      networks=NetworkParams(hidden=[8], joint_hidden=[8], joint_samples=20,
                                             epochs=1, joint_epochs=1, augment=2,
                                             dropout_fraction=0.0),
                      optim=OptimParams(dtype="float64"))
    with pytest.raises(_Stop):
        train.train_pipeline(cfg, tmp_path, workers=1, progress=False)
    S = {k: np.concatenate([r[k] for r in states]) for k in ("xy", "Z", "visible")}
    n, N = len(S["xy"]), S["visible"].shape[1]
    assert n == 2 * 4 and S["visible"].all()
    x = next(f for f in fits if f.name == "image").x.reshape(n, 3, -1)
    recorded = image_inputs(S["xy"].reshape(n, N, 2), S["Z"], S["visible"])
    np.testing.assert_array_equal(x[:, 0], recorded)  # the originals, as recorded
    fx = load_scenario(cfg.scenario).camera.fx
    for c in (1, 2):
        moved = np.max(np.abs(x[:, c] - recorded), axis=1)
        assert np.all(moved > 0), c  # every copy jittered, the first one too
        assert np.all(moved < 6 * 0.5 / fx), c  # by pixels, not more


# ----------------------------------------------------------------------------- training.patterns
def test_recorded_desired_features_are_2n_normalized_numbers_per_frame(kin):
    """record_states' xy_desired is (frames, 2N) (its docstring): the desired marks in
    normalized coordinates ((u - cx) / fx, (v - cy) / fy), interleaved per mark."""
    from experiments.training.patterns import record_states
    from simulation.build import make_law, resolve_task

    s = load_scenario("case_study")
    task = resolve_task(s, kin)
    S = record_states(task, make_law(s, task, kin), kin, 3, skip_epipolar=True)
    K = task.camera.K
    want = ((task.uv_desired.reshape(-1, 2) - [K[0, 2], K[1, 2]]) / [K[0, 0], K[1, 1]])
    assert S["xy_desired"].shape == (3, 16)
    for row in S["xy_desired"]:
        np.testing.assert_allclose(row, want.reshape(-1), rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------- parallel.run
def test_an_empty_batch_for_the_cluster_backend_returns_without_starting_it():
    """backend "ray" with no jobs (a resumed run that was complete): nothing is yielded and
    no cluster is started or joined."""
    from experiments import parallel
    from experiments.parallel import probe

    mod = sys.modules.get("ray")
    before = mod is not None and mod.is_initialized()
    assert list(parallel.run(probe, [], backend="ray", address="local", progress=False)) == []
    assert list(parallel.run(probe, iter([]), backend="ray", progress=False)) == []
    mod = sys.modules.get("ray")
    assert (mod is not None and mod.is_initialized()) == before
