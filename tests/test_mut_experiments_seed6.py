"""Tests for the killable survivors of experiments/' held-out mutation sample of seed 6
(docs/mutation.md), written after that sample was measured (so not in its figure): what
each command, statistic and report does, against answers known by construction."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from study_records import compare_metrics, eval_result

from simulation.scenario import load_scenario


# ----------------------------------------------------------------------------- compare
def test_compare_exits_2_on_an_unreadable_checkpoint(tmp_path, capsys):
    """Bad input is exit 2 with a named error (the project's rule), not another code."""
    from experiments import compare

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    code = compare.main(["--checkpoint", str(bad), "--no-drake", "--quiet",
                         "--out", str(tmp_path / "c")])
    assert code == 2
    assert "bad.pt" in capsys.readouterr().err


# ----------------------------------------------------------------------------- evaluation
_task = eval_result


def test_the_step_rms_interval_covers_the_chapters_60_iterations_only():
    """Tasks of 100 frames whose network differs from its teacher by 1e-3 rad on every
    joint for the first 60 frames and by 1 rad after: the step RMS over the chapter's
    window is 1e-3 for every task, so its bootstrap interval is [1e-3, 1e-3], as the
    pooled point figure."""
    from experiments.evaluation import summarize_streams

    z = np.zeros((100, 6))
    d = z.copy()
    d[:60] = 1e-3
    d[60:] = 1.0
    res = [_task(1000, d, z, index=i) for i in range(3)]
    m = summarize_streams(res, seed=3, resamples=20)["pooled"]
    assert np.isclose(m["dq_step_error_rms_rad"], 1e-3, rtol=1e-12)
    lo, hi = m["ci95"]["dq_step_error_rms_rad"]
    assert np.isclose(lo, 1e-3, rtol=1e-12) and np.isclose(hi, 1e-3, rtol=1e-12)


# ----------------------------------------------------------------------------- report_ann
def test_a_baselines_worst_stream_rate_prints_in_percent():
    from experiments.report_ann import format_compare

    m = compare_metrics(baselines={"mean_gain": {"convergence_rate": 0.75,
                                                 "worst_stream": {"convergence_rate": 1.0},
                                                 "dq_step_error_rms_rad": 1e-3,
                                                 "joint_traj_diff_median_rad": 2e-3}})
    line = next(s for s in format_compare(m).split("\n") if s.startswith("baseline"))
    assert "converged 75.0% (worst stream 100%)" in line


# ----------------------------------------------------------------------------- montecarlo
def test_a_linear_targets_heading_covers_the_whole_circle(kin):
    """A linear target keeps its speed in a uniform random heading in the desired image
    plane: over 200 trials, about 1 / (2 pi) of the headings fall in [0, 1) rad."""
    from experiments.montecarlo.trials import _draw_motion

    s0 = load_scenario("case_study")
    s0.target.motion = "linear"
    s0.target.velocity_mps = [0.02, 0.0, 0.0]
    R_WCd = kin.X_WC(np.asarray(s0.task.desired_q, float))[:3, :3]
    heading = []
    for trial in range(200):
        s = copy.deepcopy(s0)
        _draw_motion(s, 7, trial, kin)
        v_C = R_WCd.T @ np.asarray(s.target.velocity_mps)
        assert np.isclose(np.linalg.norm(v_C), 0.02, rtol=1e-12)
        assert abs(v_C[2]) < 1e-12  # in the image plane
        heading.append(np.arctan2(v_C[1], v_C[0]) % (2 * np.pi))
    low = np.mean(np.asarray(heading) < 1.0)
    assert 0.08 < low < 0.25, low  # 1 / (2 pi) = 0.159


# ----------------------------------------------------------------------------- training
def test_the_code_version_is_text():
    """The provenance's code version is a str (a JSON string in compare.json), in a git
    checkout as outside one."""
    from experiments.training.patterns import code_version

    v = code_version()
    assert isinstance(v, str) and v


class _FlagsJointLimitFrom:
    """The case study's own law, plus a JOINT_LIMIT flag from frame `k0` on."""

    def __init__(self, law, k0: int):
        self.law, self.k0, self.k = law, k0, 0

    def __getattr__(self, name):
        return getattr(self.law, name)

    def command(self, obs, memory):
        from controllers.base import Command, Fault, add_fault

        c = self.law.command(obs, memory)
        d = np.array(c.diagnostics, float)
        if self.k >= self.k0:
            add_fault(d, Fault.JOINT_LIMIT)
        self.k += 1
        return Command(qdot=c.qdot, memory=c.memory, diagnostics=d)


def test_a_kinematic_trial_reports_when_each_fault_first_showed(kin):
    """A law that flags a clamped joint rate from frame 3 on: the kinematic trial's row
    names `joint_limit` first at 3 frame periods."""
    from experiments.montecarlo.judge import _run_kinematic
    from simulation.build import make_law, resolve_task

    s = load_scenario("case_study")
    s.controller.name = "ibvs"
    task = resolve_task(s, kin)
    law = _FlagsJointLimitFrom(make_law(s, task, kin), 3)
    row = _run_kinematic(task, law, kin)
    assert set(row["faults"]) >= {"joint_limit"}
    assert np.isclose(row["faults"]["joint_limit"], 3 * task.period_s, rtol=1e-12)


def test_each_epoch_trains_on_every_training_sample_once():
    """At lr = 0 the network never changes, so each epoch's training loss (the mean over
    its batches, weighted by their sizes) is the untrained network's mean squared
    normalized error over all 16 training samples, 4 batches of 4."""
    from types import SimpleNamespace

    import torch

    from controllers.ann.network import GainNet
    from experiments.training.fit import fit_gain

    rng = np.random.default_rng(0)
    x = rng.normal(size=(16, 2))
    y = rng.normal(size=(16, 2, 1))
    torch.manual_seed(0)
    net = GainNet(2, 2, 1, hidden=[4], activation="tanh").double()
    hist = fit_gain(net, x, y, np.zeros(16, bool),
                    SimpleNamespace(batch_size=4, lr=0.0, lr_min=0.0), epochs=2, seed=1,
                    label="t", threads=1)
    with torch.no_grad():
        out = net(torch.as_tensor(x)).numpy().reshape(16, -1)  # physical units
        scale = net.out_scale.numpy()
    want = np.mean(((out - y.reshape(16, -1)) / scale) ** 2)
    assert np.allclose(hist["train"], want, rtol=1e-9, atol=0)


class _Stop(Exception):
    """Raised by a recorder where the command would start its work."""

def _fit_jobs(cfg, out_dir, monkeypatch) -> list:
    """The fit jobs train_pipeline hands its executor for cfg (the pipeline is stopped there)."""
    from experiments.training import train

    fits = []

    def jobs(fit_jobs, *a, **k):
        fits.extend(fit_jobs)
        raise _Stop

    monkeypatch.setattr(train, "run_jobs", jobs)
    with pytest.raises(_Stop):
        train.train_pipeline(cfg, out_dir, workers=1, progress=False)
    return fits


def test_the_joint_network_with_an_analytic_roll_learns_the_gain_at_q6_zero(
        tmp_path, monkeypatch, kin):
    """joint_roll_analytic: the joint network's inputs are [sin, cos] of q2..q5 (8
    columns) and its labels the joint gains at q6 = 0. J_C in the camera frame does not
    depend on q1, so each label is the gain at (0, q2..q5 read back from the inputs, 0)."""
    from experiments.training.labels import joint_gain_labels
    from experiments.training.train import NetworkParams, OptimParams, TrainConfig

    cfg = TrainConfig(teacher="ibvs", patterns=2, steps=4, noise=0.0, workers=1, seed=1,
                      networks=NetworkParams(hidden=[8], joint_hidden=[8], joint_samples=20,
                                             epochs=1, joint_epochs=1, augment=1,
                                             joint_roll_analytic=True),
                      optim=OptimParams(dtype="float64"))
    fits = _fit_jobs(cfg, tmp_path, monkeypatch)
    joint = next(f for f in fits if f.name == "joint")
    assert joint.x.shape[1] == 8
    q = np.zeros((len(joint.x), 6))
    q[:, 1:5] = np.arctan2(joint.x[:, :4], joint.x[:, 4:])
    ctl = load_scenario(cfg.scenario).controller
    want = joint_gain_labels(kin, q, float(ctl.sigma_threshold), float(ctl.max_damping))
    np.testing.assert_allclose(joint.y, want, rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- runner
def test_a_rives_runs_figures_use_the_camera_the_law_believes(tmp_path, monkeypatch):
    """With a 10 % fx error the law computes its epipolar lines with fx x 1.1: its
    figures get that camera, not the true one (fx 800 px)."""
    from experiments import law_reports
    from experiments.law_reports import LawReport
    from experiments.runner import run_scenario

    cams = []
    monkeypatch.setitem(law_reports.LAW_REPORTS, "rives", lambda: LawReport(
        metrics=lambda logs, T: {}, figures=lambda *a: cams.append(a[4:])))
    s = load_scenario("case_study", ["duration_s=0.06", "controller.name=rives",
                                     "camera.fx=800", "faults.intrinsics_error=[0.1,0,0,0]"])
    run_scenario(s, "case_study", tmp_path, progress=False, figures=True)
    assert len(cams) == 1 and len(cams[0]) == 1
    assert np.isclose(cams[0][0].K[0, 0], 880.0, rtol=1e-12)


def test_an_augmented_state_loses_one_or_two_distinct_marks_evenly(tmp_path, monkeypatch):
    """dropout_fraction 1: every jittered copy hides k ~ U{1, 2} distinct marks of the 8.
    Over the ~4000 copies of 2 x 50 fully visible IBVS states (40 copies each), the share
    hiding 2 is 0.5 (sd 0.008); hiding k marks drawn with replacement would make it
    0.5 x 7/8 = 0.4375. Seeded: the same copies every run."""
    from experiments.training.train import NetworkParams, OptimParams, TrainConfig

    cfg = TrainConfig(teacher="ibvs", patterns=2, steps=50, noise=0.0, workers=1, seed=1,
                      networks=NetworkParams(hidden=[8], joint_hidden=[8], joint_samples=20,
                                             epochs=1, joint_epochs=1, augment=40,
                                             dropout_fraction=1.0),
                      optim=OptimParams(dtype="float64"))
    fits = _fit_jobs(cfg, tmp_path, monkeypatch)
    image = next(f for f in fits if f.name == "image")
    hidden = 8 - image.x[:, -8:].sum(1)  # image_inputs' last N columns: the mask
    assert len(image.x) == 2 * 50 * 41
    assert np.sum(hidden == 0) == 2 * 50  # the originals (every mark visible)
    assert set(np.unique(hidden[hidden > 0])) == {1, 2}
    share = np.mean(hidden[hidden > 0] == 2)
    assert 0.475 < share < 0.525, share


def test_a_rives_teachers_states_take_f_from_the_loops_estimate(monkeypatch, kin):
    """A law that reads F (RIVES) is recorded with the loop's 8-point F: with all 8 marks
    visible and a baseline, each frame's Fn comes from the estimator, not the pencil
    fallback normalized_fundamental uses when the loop gave no F."""
    from experiments.training import patterns
    from simulation.build import make_law, resolve_task

    sources = []
    real = patterns.normalized_fundamental

    def spy(*a, **k):
        Fn, src = real(*a, **k)
        sources.append(src)
        return Fn, src

    monkeypatch.setattr(patterns, "normalized_fundamental", spy)
    s = load_scenario("case_study")
    s.controller.name = "rives"
    task = resolve_task(s, kin)
    rows = patterns.record_states(task, make_law(s, task, kin), kin, 3, skip_epipolar=False)
    assert sources == ["estimator"] * 3
    assert rows["has_Fn"].all()
