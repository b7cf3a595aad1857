"""Tests for the experiments/ mutants that survived the held-out mutation sample
(docs/mutation.md, experiments' "killable, left"): compare's flags reaching its jobs, the
switch-frame guard, the printed compare summary, the gain fit's best epoch, the shard
fingerprint, the training's noisy-stream split and the versus camera path. Each test's
expected values are worked out by hand or by an independent computation."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from types import SimpleNamespace

import numpy as np
import torch

from experiments.evaluation import switch_mismatch
from experiments.report_ann import format_compare
from experiments.training.fit import fit_gain
from experiments.training.shards import fingerprint
from experiments.versus import camera_path

# --- evaluation.switch_mismatch: the no-RIVES-phases guard ----------------------------------

def _phases(switch: int, n: int = 80, first: float = 1.0) -> np.ndarray:
    """Phase `first` until frame `switch`, then 2 (switch < 0: never)."""
    p = np.full(n, first)
    if switch >= 0:
        p[switch:] = 2.0
    return p


def test_switch_mismatch_guard_and_window():
    teacher = _phases(10)
    # A network that runs no RIVES phases (IBVS-taught: phase 0 throughout, or no log):
    # never a mismatch, whatever the teacher did.
    assert not switch_mismatch({"phase_net": np.zeros(80), "phase_teacher": teacher})
    assert not switch_mismatch({"phase_teacher": teacher})
    # A RIVES network that stays in phase 1 while its teacher switches at 10: a mismatch.
    assert switch_mismatch({"phase_net": _phases(-1), "phase_teacher": teacher})
    assert switch_mismatch({"phase_net": _phases(11), "phase_teacher": teacher})
    assert not switch_mismatch({"phase_net": _phases(10), "phase_teacher": teacher})
    # Switches after the window (60 frames) both count as "none".
    assert not switch_mismatch({"phase_net": _phases(61), "phase_teacher": _phases(70)})
    assert not switch_mismatch({"phase_net": _phases(60), "phase_teacher": _phases(70)})
    assert switch_mismatch({"phase_net": _phases(59), "phase_teacher": _phases(70)})
    assert not switch_mismatch({"phase_net": _phases(59), "phase_teacher": _phases(70)},
                               n_iter=50)


# --- versus.camera_path ---------------------------------------------------------------------

def test_camera_path_is_every_fourth_state_through_the_forward_kinematics():
    from experiments.training.patterns import kinematics

    kin = kinematics()
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.5, 0.5, (10, 6))
    state = np.hstack([q, rng.normal(size=(10, 6))])  # [q (6) rad, v (6) rad/s]
    # Rows 0, 4, 8 (the default stride 4), each camera's origin in the world (m).
    want = np.array([kin.X_WC(q[k])[:3, 3] for k in (0, 4, 8)])
    got = camera_path({"state": state}, kin)
    assert got.shape == (3, 3)
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(camera_path({"state": state}, kin, stride=1),
                               [kin.X_WC(qi)[:3, 3] for qi in q], atol=1e-12)


# --- report_ann.format_compare ---------------------------------------------------------------

def _compare_metrics() -> dict:
    stream = {"stream": 7, "tasks": 4, "convergence_rate": 0.75,
              "teacher_convergence_rate": 1.0, "dq_step_error_rms_rad": 2e-6,
              "joint_traj_diff_median_rad": 3e-4, "switch_mismatches": 1, "ood_tasks": 2}
    return {
        "teacher": "rives", "tasks": 8, "family": "training", "evaluation_streams": [7, 8],
        "convergence_rate": 0.625, "teacher_convergence_rate": 0.875,
        "dq_step_error_rms_rad": 1.5e-6, "dq_step_error_max_rad": 9e-6,
        "dq_step_error_by_joint": {"median_abs_rad": [1e-6] * 6,
                                   "within_chapter_fraction": [0.5] * 6},
        "dq_label_error_rms_rad": None, "dq_label_error_max_rad": 4e-6,
        "joint_traj_diff_median_rad": 2e-4,
        "checkpoint_generation_time_s": 12.34, "checkpoint_train_time_s": None,
        "checkpoint_created": "2026-12-16",
        "ci95": {"convergence_rate": [0.25, 0.875], "dq_step_error_rms_rad": [1e-6, 2e-6],
                 "joint_traj_diff_median_rad": [1e-4, 3e-4]},
        "streams": [stream, {**stream, "stream": 8, "convergence_rate": 0.5}],
        "worst_stream": {**stream, "stream": 8, "convergence_rate": 0.5},
        "baselines": {"teacher": {"convergence_rate": 0.875, "dq_step_error_rms_rad": 0.0,
                                  "joint_traj_diff_median_rad": 0.0},
                      "mean_gain": {"convergence_rate": 0.125, "dq_step_error_rms_rad": 1e-3,
                                    "joint_traj_diff_median_rad": 0.02,
                                    "worst_stream": {"convergence_rate": 0.0}}},
        "displacement_sweep": {"1.0": {"convergence_rate": 0.5,
                                       "teacher_convergence_rate": 1.0}},
        "drake_case_study": {"network": {"status": "converged",
                                         "final_feature_error_px": 0.4321,
                                         "faults": ["b", "a"]},
                             "teacher": {"status": "converged",
                                         "final_feature_error_px": 0.5, "faults": []}},
    }


def test_format_compare_prints_every_figure_where_it_belongs():
    lines = format_compare(_compare_metrics()).split("\n")
    assert lines == [
        "network vs teacher  teacher rives, 8 held-out tasks (training family, streams [7, 8];"
        " pooled below)",
        "convergence (<1px)  network 62%, teacher 88% (in the training range)",
        "dq step error       RMS 1.5e-06 rad, max 9e-06 rad over 60 iterations (chapter: 4e-6)",
        "dq step error/joint median |diff| " + " ".join(["1e-06"] * 6) + " rad (q1..q6); "
        "within 4e-6: " + " ".join(["50%"] * 6),
        "dq label error      RMS n/a rad, max 4e-06 rad (teacher at the network's states)",
        "joint trajectories  median task max |q_net - q_teacher| 0.0002 rad (target 1e-3)",
        "checkpoint's run    pattern generation 12.3 s + training n/a s (recorded when the "
        "checkpoint was made, 2026-12-16; not re-measured here)",
        "pooled 95 % CI      convergence 25.0-87.5 %, step RMS 1e-06-2e-06 rad, trajectory "
        "median 0.0001-0.0003 rad",
        "stream 7            4 tasks: converged 75% (teacher 100%), step RMS 2e-06 rad, "
        "trajectory median 0.0003 rad, switch-frame mismatches 1, OOD tasks 2",
        "stream 8            4 tasks: converged 50% (teacher 100%), step RMS 2e-06 rad, "
        "trajectory median 0.0003 rad, switch-frame mismatches 1, OOD tasks 2",
        "worst stream        converged 50%, step RMS 2e-06 rad, trajectory median 0.0003 rad,"
        " switch mismatches 1",
        "baseline teacher    converged 87.5%, step RMS 0 rad, trajectory median 0 rad (the "
        "teacher itself: zero by definition)",
        "baseline mean_gain  converged 12.5% (worst stream 0%), step RMS 0.001 rad, trajectory"
        " median 0.02 rad",
        "displacement x1.0   network 50%, teacher 100%",
        "Drake loop network  converged, final 0.432 px, faults a, b",
        "Drake loop teacher  converged, final 0.5 px, faults none",
    ]


def test_format_compare_without_streams_or_intervals():
    m = _compare_metrics()
    for k in ("evaluation_streams", "ci95", "streams", "worst_stream", "baselines"):
        del m[k]
    lines = format_compare(m).split("\n")
    assert lines[0] == "network vs teacher  teacher rives, 8 held-out tasks"
    assert not [ln for ln in lines if ln.startswith(("pooled", "stream", "worst", "baseline"))]
    assert len(lines) == 7 + 1 + 2  # the fixed lines, the sweep, the two Drake runs


# --- training.shards.fingerprint (_feed) ----------------------------------------------------

@dataclasses.dataclass
class _A:
    x: object
    y: object = 0


@dataclasses.dataclass
class _B:
    x: object
    y: object = 0


def test_fingerprint_tells_apart_what_decides_a_shard():
    def fp(v):
        return fingerprint(v)

    # the same content, the same print; a dict's key order does not count
    assert fp(_A({"a": 1, "b": [1, 2]})) == fp(_A({"b": [1, 2], "a": 1}))
    assert fp(np.arange(3.0)) == fp(torch.arange(3.0, dtype=torch.float64))
    # a print is the SHA-256 of the content fed in order (hand-fed here for a scalar)
    assert fp(3) == hashlib.sha256(json.dumps(3).encode()).hexdigest()
    pairs = [
        (_A(1), _B(1)),                                 # the dataclass's name
        (_A(1, 2), _A(2, 1)),                           # field values by name
        (_A(1, 0), _A(1, 1)),                           # a later field
        (_A(1, 2), dataclasses.make_dataclass("_A", ["x", "z"])(1, 2)),  # the field names
        ({"a": 1}, {"b": 1}), ({"a": 1}, {"a": 2}),     # dict keys and values
        ({1: 0}, {"1": 0}),                             # a key's type (its repr)
        ([[1, 2], [3]], [[1], [2, 3]]),                 # nesting (each sequence's length)
        ([1, 2], [2, 1]), ([1], [1, 1]), ([1, 2], [12]),
        (np.zeros((2, 3)), np.zeros((3, 2))),           # an array's shape
        (np.zeros(2, np.float32), np.zeros(1, np.float64)),  # its dtype (the same 8 bytes)
        (np.zeros(2, np.float32), np.zeros(2, np.int32)),  # (the same shape too)
        (np.array([1.0, 2.0]), np.array([1.0, 3.0])),   # its bytes
        (torch.tensor([1.0]), torch.tensor([2.0])),     # a tensor's values
        (1.0, 1), ("a", "b"), (None, 0),
    ]
    for a, b in pairs:
        assert fp(a) != fp(b), (a, b)


# --- training.fit.fit_gain ------------------------------------------------------------------

def _fit_data(n: int = 120):
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (n, 2))
    y = np.stack([x[:, :1] ** 2 + 1.0, np.sin(3 * x[:, 1:])], 1).reshape(n, 2, 1)  # (B, 2, 1)
    return x, y


def _val_loss(net, x, y) -> float:
    """The validation loss in training units, recomputed from the network's own output."""
    with torch.no_grad():
        t = (torch.as_tensor(y.reshape(len(y), -1)) - net.out_mean) / net.out_scale
        return float(torch.mean((net.normalized(net.zscore(torch.as_tensor(x))) - t) ** 2))


def test_fit_gain_keeps_the_best_validation_epoch_and_reports_its_error():
    from controllers.ann.network import GainNet

    x, y = _fit_data()
    val = np.arange(len(x)) % 4 == 0
    params = SimpleNamespace(batch_size=8, lr=0.3, lr_min=0.3)  # a large constant rate:
    torch.manual_seed(0)                                            # the loss goes up and down
    net = GainNet(2, 2, 1, hidden=[8], activation="tanh").double()
    calls = []
    h = fit_gain(net, x, y, val, params, 12, seed=1, label="t", threads=1,
                 on_epoch=lambda e, n: calls.append((e, n)))
    assert calls == [(e, 12) for e in range(1, 13)]
    assert (h["n_train"], h["n_val"]) == (90, 30)
    best = int(np.argmin(h["val"]))
    assert h["best_epoch"] == best and h["best_val"] == min(h["val"])
    assert best != 11, "the test needs a best epoch before the last (see the learning rate)"
    # the network left is the best epoch's, not the last epoch's
    np.testing.assert_allclose(_val_loss(net, x[val], y[val]), h["best_val"], rtol=1e-9)
    with torch.no_grad():
        pv = net(torch.as_tensor(x[val])).numpy()
    rel = np.sqrt(np.sum((pv - y[val]) ** 2) / np.sum(y[val] ** 2))
    np.testing.assert_allclose(h["val_rel_rmse"], rel, rtol=1e-9)
    assert 0 < h["val_rel_rmse"] < 1


def test_fit_gain_without_validation_samples_tracks_the_training_loss():
    from controllers.ann.network import GainNet

    x, y = _fit_data(40)
    torch.manual_seed(0)
    net = GainNet(2, 2, 1, hidden=[8], activation="tanh").double()
    h = fit_gain(net, x, y, np.zeros(len(x), bool),
                 SimpleNamespace(batch_size=8, lr=1e-2, lr_min=1e-4), 3, seed=1, label="t",
                 threads=1)
    assert h["val"] == h["train"] and h["val_rel_rmse"] == 0 and h["n_val"] == 0
    assert h["train"][-1] < h["train"][0]


# --- training.train.train_pipeline: the two teacher streams, the nets' sample counts --------

def test_train_pipeline_splits_the_tasks_between_the_streams(tmp_path):
    from common import seeds
    from experiments.training.patterns import StateJob
    from experiments.training.train import load_train_config, train_pipeline
    from simulation.scenario import load_scenario

    cfg = load_train_config("scenarios/training/smoke.yaml")
    net = dataclasses.replace(cfg.networks, hidden=[8], joint_hidden=[8], joint_samples=100,
                              epochs=1, joint_epochs=1, augment=1, dropout_fraction=0.0)
    # seed 0: none of these four tasks falls in the validation fold (a small run's usual
    # case: the fit must then validate on its training loss, not crash)
    cfg = dataclasses.replace(cfg, networks=net, patterns=4, steps=12, noise=0.2,
                              noise_fraction=0.7, seed=0, workers=1)
    s = train_pipeline(cfg, tmp_path, workers=1, progress=False)
    # round(0.7 * 4) = 3 noisy rollouts on the noisy stream, 1 on the teacher's
    shards = {p.name: np.load(p) for p in (tmp_path / "shards").glob("*.npz")}
    T, D = seeds.TRAIN_TEACHER_STREAM, seeds.TRAIN_NOISY_STREAM
    assert sorted(shards) == sorted([f"stream{T:05d}_task000000.npz"]
                                    + [f"stream{D:05d}_task{i:06d}.npz" for i in range(3)])
    base = load_scenario(cfg.scenario)
    for st, i, noise in [(T, 0, 0.0), (D, 0, 0.2), (D, 1, 0.2), (D, 2, 0.2)]:
        job = StateJob(base, cfg.teacher, cfg.ranges, 0, st, i, 12, noise)
        assert str(shards[f"stream{st:05d}_task{i:06d}.npz"]["fingerprint"]) \
            == fingerprint(job), (st, i)
    ck = torch.load(tmp_path / "ann.pt", weights_only=True)
    assert ck["provenance"]["train_tasks"] == {"streams": [T, D], "counts": [1, 3]}
    n_states = sum(len(z["q"]) for z in shards.values())
    assert s["n_states"] == n_states and s["tasks"] == 4
    nets = s["nets"]
    # joint: the 100 box samples and every second state (jittered)
    assert nets["joint"]["n_train"] + nets["joint"]["n_val"] == 100 + (n_states + 1) // 2
    assert 0 < nets["joint"]["n_val"] < 100  # its own per-sample fold (val_fraction 0.2)
    # image: every state with >= 4 marks, once as recorded and once jittered (augment 1)
    seen = sum(int(np.sum(z["visible"].sum(1) >= 4)) for z in shards.values())
    assert (nets["image"]["n_train"], nets["image"]["n_val"]) == (2 * seen, 0)
    assert nets["image"]["val_rel_rmse"] == 0


# --- compare.main: --newton-steps, --ranges fixed and the mean-gain baseline reach the jobs --

def test_compare_flags_reach_the_jobs(tmp_path, monkeypatch):
    import run
    from common.paths import PROJECT_ROOT
    from experiments import compare
    from experiments.evaluation import EVAL_RANGES
    from experiments.training.patterns import TaskRanges

    batches = {}
    real = compare.run_jobs

    def spy(jobs, workers, desc, *a, **k):  # records each batch, runs it for real
        batches[desc] = list(jobs)
        return real(jobs, workers, desc, *a, **k)

    monkeypatch.setattr(compare, "run_jobs", spy)
    # default.pt, its recorded training ranges halved (the shipped checkpoints all record
    # EVAL_RANGES, so --ranges could not be told apart on them)
    ck = torch.load(PROJECT_ROOT / "controllers/ann/default.pt", weights_only=True)
    rec = ck["provenance"]["config"]["ranges"]
    ck["provenance"]["config"]["ranges"] = {k: [0.5 * v for v in vs] for k, vs in rec.items()}
    ck_path = tmp_path / "halved.pt"
    torch.save(ck, ck_path)
    assert TaskRanges(**ck["provenance"]["config"]["ranges"]) != EVAL_RANGES
    assert ck["form"] == "factored"  # the mean-gain baseline runs on a factored network
    assert run.main(["compare", "--checkpoint", str(ck_path), "--tasks", "2", "--streams", "1",
                     "--sweep-tasks", "1", "--scales", "1.0", "--steps", "120", "--no-drake",
                     "--newton-steps", "2", "--workers", "1", "--quiet",
                     "--out", str(tmp_path / "o")]) == 0
    c = json.loads((tmp_path / "o" / "compare.json").read_text())
    held = batches["held-out tasks (1 streams)"]
    base = batches["mean-gain baseline"]
    assert len(held) == len(base) == 2
    # --newton-steps 2 reaches every network job; the baseline runs the mean gain with 0
    assert [(j.law, j.newton_steps) for j in held] == [("network", 2)] * 2
    assert [(j.law, j.newton_steps) for j in base] == [("mean_gain", 0)] * 2
    assert [dataclasses.replace(j, law="network", newton_steps=2) for j in base] == held
    # --ranges fixed (the default): the held-out ranges are EVAL_RANGES, not the checkpoint's
    assert all(j.ranges == EVAL_RANGES for j in held + batches["case study"])
    assert c["evaluation_ranges"] == dataclasses.asdict(EVAL_RANGES)
    assert c["evaluation_ranges_source"] == "fixed" and c["newton_steps"] == 2
    # the baseline's figures are its own runs' (the constant gain tracks the teacher worse)
    mg = c["baselines"]["mean_gain"]
    assert mg["tasks"] == 2 and mg["dq_step_error_rms_rad"] > 10 * c["dq_step_error_rms_rad"]
    assert len(mg["streams"]) == 1 and mg["streams"][0]["tasks"] == 2
    assert mg["worst_stream"]["convergence_rate"] == mg["convergence_rate"]  # one stream
    t = c["baselines"]["teacher"]
    assert t["dq_step_error_rms_rad"] == 0.0 and t["joint_traj_diff_median_rad"] == 0.0
    assert t["convergence_rate"] == c["teacher_convergence_rate"] > 0  # 120 steps: RIVES converges
    assert t["worst_stream_convergence_rate"] == c["streams"][0]["teacher_convergence_rate"]
    assert c["displacement_sweep"]["1.0"]["tasks"] == 1  # the first held-out task
    assert c["form"] == "factored" and c["tasks"] == 2


def test_fig10_of_runs_shorter_than_its_window_has_no_empty_iterations():
    """`compare --steps N` with N < 60: the per-step curves stop at the longest task (before,
    the columns no task reached were all NaN: numpy's All-NaN warning, an error here)."""
    import warnings

    from experiments.report_ann import figure_dq_error

    def task(n, d):
        return {"dq_net": np.full((n, 6), d), "dq_teacher": np.zeros((n, 6))}

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = figure_dq_error(task(40, 1e-5), [task(10, 1e-4), task(30, 1e-3)], "rives")
    median = fig.axes[1].get_lines()[0]
    np.testing.assert_array_equal(median.get_xdata(), np.arange(30))
    y = median.get_ydata()
    np.testing.assert_allclose(y[:10], np.median([1e-4, 1e-3]))  # both tasks
    np.testing.assert_allclose(y[10:], 1e-3)  # only the longer one
    worst = fig.axes[1].get_lines()[1]
    np.testing.assert_allclose(worst.get_ydata(), 1e-3)
