"""Tests for the killable survivors of the lead's large training (not held-out) mutation
sample of experiments/ (seed 100, docs/mutation.md): what the Monte Carlo trials, the
executor, the runner, the reports and the training pipeline do, against answers known by
construction."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from study_records import judged_kinematic_trial

from simulation.scenario import load_scenario


class _Stop(Exception):
    """Raised by a recorder where the code under test would start its work."""


# ----------------------------------------------------------------------------- montecarlo
def _kinematic_trial(monkeypatch, items: list[str], duration_s: float, trial: int = 2):
    """judge.run_trial of a --kinematic case-study trial with --set `items`; returns (row,
    the trial's task, its rollout)."""
    from experiments.montecarlo import cli as mc_cli

    cfg = mc_cli.make_config("case_study", items, duration_s, "c")
    return judged_kinematic_trial(monkeypatch, cfg, trial, 5)


def test_a_moving_targets_trial_is_judged_where_the_target_is_at_the_end(monkeypatch, kin):
    """--set target.speed_mps=0.05: the trial's target moves at 5 cm/s in a random
    direction of the desired image plane (the row's target_velocity_mps), and its true
    final error is the RMS pixel error of the marks projected by hand (pinhole K, the
    target translated by v t) from the last posture at the last frame's time, 0.58 s (50
    frames/s)."""
    row, task, r = _kinematic_trial(monkeypatch, ["target.speed_mps=0.05"], 0.6)
    assert row["status"] == "not_converged", row.get("message")
    v = np.asarray(row["target_velocity_mps"])
    assert np.isclose(np.linalg.norm(v), 0.05, rtol=1e-12)
    R_WCd = kin.X_WC(np.asarray(row["desired_q"]))[:3, :3]
    assert abs(R_WCd[:, 2] @ v) < 1e-6  # in the desired image plane (desired_q rounded)
    t_end, q_end = r.t[-1], r.q[-1]
    assert np.isclose(t_end, 29 * task.period_s, rtol=1e-12)
    p_WM = (task.X_WT0[:3, :3] @ task.p_TM.T).T + task.X_WT0[:3, 3] + v * t_end
    X_WC = kin.X_WC(q_end)
    p_CM = (p_WM - X_WC[:3, 3]) @ X_WC[:3, :3]
    uvw = (task.camera.K @ p_CM.T).T
    uv = uvw[:, :2] / uvw[:, 2:]
    want = np.sqrt(np.mean(np.sum((uv - task.uv_desired) ** 2, axis=1)))
    assert row["final_true_error_px"] == pytest.approx(want, rel=1e-9)
    assert row["converged"] is False


def test_a_trial_shorter_than_half_a_frame_is_a_row_of_no_frames(monkeypatch):
    """--duration 0.005 at 50 frames/s: no frame runs; the trial is still a row (not an
    exception): not converged, an infinite error, no iterations, nothing flagged."""
    row, task, r = _kinematic_trial(monkeypatch, [], 0.005)
    assert len(r.t) == 0
    assert row["status"] == "not_converged" and row["converged"] is False
    assert row["initial_error_px"] == np.inf and row["final_error_px"] == np.inf
    assert (row["iterations"], row["time_to_converge_s"], row["end_time_s"]) == (None, None, 0.0)
    assert (row["max_jacobian_condition"], row["max_damping"], row["faults"]) == (0.0, 0.0, {})


def test_a_row_that_does_not_say_it_converged_counts_as_not_converged():
    """A trials.jsonl row without "converged" (read back on --resume: only config,
    controller, trial and status are required) is a failure of its status, and neither
    its iterations nor its time enter the converged trials' medians: the counts add up."""
    from experiments.montecarlo.summary import summarize_rows

    rows = [{"status": "converged", "converged": True, "iterations": 10,
             "time_to_converge_s": 0.4, "final_true_error_px": 0.1},
            {"status": "converged", "converged": True, "iterations": 20,
             "time_to_converge_s": 0.8, "final_true_error_px": 0.3},
            {"status": "converged", "iterations": 1000, "time_to_converge_s": 40.0,
             "final_true_error_px": 0.2},
            {"status": "target_lost", "converged": False, "iterations": None}]
    m = summarize_rows(rows)
    assert (m["trials"], m["converged"], m["convergence_rate"]) == (4, 2, 0.5)
    assert m["failures"] == {"target_lost": 1, "true_error_above_threshold": 1}
    assert m["converged"] + sum(m["failures"].values()) == m["trials"]
    assert m["iterations_to_converge_median"] == 15.0
    assert m["time_to_converge_s_median"] == pytest.approx(0.6, rel=1e-12)
    assert m["final_error_px_p50"] == 0.2  # inverted CDF of (0.1, 0.2, 0.3, inf)


def test_each_trial_draws_its_own_task_seed_from_31_bits(kin):
    """Every trial's scenario seed (the row's task_seed: its pixel noise, dropout, ...) is
    drawn from [0, 2^31 - 1): 40 trials give 40 distinct seeds spread over that range
    (a collision among 40 such draws has probability 4e-7; their max is below 2^30 with
    probability 1e-12)."""
    from experiments.montecarlo.trials import draw_trial_scenario
    from experiments.sampling import MONTECARLO_RANGES

    base = load_scenario("case_study")
    got = [draw_trial_scenario(base, MONTECARLO_RANGES, 11, trial, kin)[1]["task_seed"]
           for trial in range(40)]
    assert len(set(got)) == 40
    assert 2**30 < max(got) < 2**31 - 1 and min(got) >= 0


# ----------------------------------------------------------------------------- parallel
@pytest.mark.parametrize(("given", "default", "want"), [
    (None, "HEAD:6379", "HEAD:6379"),  # no --address: the command's default (use_backend)
    ("local", "HEAD:6379", "local"),   # an explicit address wins over the default
    (None, None, None),                # neither: Ray's own choice (ensure_ray)
])
def test_the_ray_branch_joins_the_address_given_else_the_default(given, default, want,
                                                                   monkeypatch):
    """run(..., backend="ray") hands the Ray set-up the address it was given, else the one
    use_backend made the default; stopped there (no Ray is started)."""
    from experiments import parallel

    seen = []

    def start(fn, src, address, workers):
        seen.append((address, workers))
        raise _Stop

    monkeypatch.setattr(parallel, "_start_ray", start)
    monkeypatch.setattr(parallel.DEFAULTS, "backend", "local")
    monkeypatch.setattr(parallel.DEFAULTS, "address", default)
    with pytest.raises(_Stop):
        list(parallel.run(abs, [1, 2], backend="ray", address=given, workers=3,
                          progress=False))
    assert seen == [(want, 3)]
    # and the default backend: ray with its address when use_backend said so
    seen.clear()
    monkeypatch.setattr(parallel.DEFAULTS, "backend", "ray")
    with pytest.raises(_Stop):
        list(parallel.run(abs, [1], address=given, progress=False))
    assert seen == [(want, None)]


# ----------------------------------------------------------------------------- report_depth
def test_the_depth_table_has_a_line_per_controller_and_source_with_trials(tmp_path, capsys,
                                                                          monkeypatch):
    """One folder, two controllers: `ann` has trials with desired and estimated depths,
    `ibvs` with all three sources. Every (controller, source) with trials is a line, in
    source order then controller order, whatever groups are missing before it; the true
    depths' error is an exact 0 (0.00 %), a small one is in scientific notation; a group
    with no converged trial has no iterations (nan). Run as `python -m` (no argv), main
    reads the command line."""
    from experiments import report_depth

    monkeypatch.setattr(report_depth, "figure_depth", lambda *a: None)
    rows = [("ann", "estimated", True, 0.01, 0.03, 40),
            ("ibvs", "true", True, 0.0, 0.0, 50), ("ibvs", "true", False, 0.0, 0.0, None),
            ("ann", "desired", False, 0.02, 0.04, None),
            ("ibvs", "desired", True, 2e-7, 5e-7, 70),
            ("ibvs", "estimated", True, 0.02, 0.05, 60)]
    d = tmp_path / "runs"
    d.mkdir()
    d.joinpath("trials.jsonl").write_text("".join(json.dumps(
        {"controller": c, "sweep_value": src, "converged": ok,
         "status": "converged" if ok else "target_lost", "depth_rel_err_p50": p50,
         "depth_rel_err_p95": p95, "iterations": it, "final_true_error_px": 0.25}) + "\n"
        for c, src, ok, p50, p95, it in rows))
    monkeypatch.setattr(sys, "argv", ["report_depth.py", str(tmp_path / "f.png"), f"{d}:F"])
    assert report_depth.main() == 0
    lines = [s for s in capsys.readouterr().out.splitlines() if s.startswith("| F |")]
    assert lines == [
        "| F | ibvs | true | 2 | 50.0 % (target_lost) | 0.250 | 50 | "
        "0.00 % / 0.00 % / 0.00 % |",
        "| F | ann | desired | 1 | 0.0 % (target_lost) | 0.250 | nan | "
        "2.00 % / 4.00 % / 4.00 % |",
        "| F | ibvs | desired | 1 | 100.0 % | 0.250 | 70 | 2.0e-05 % / 5.0e-05 % / 5.0e-05 % |",
        "| F | ann | estimated | 1 | 100.0 % | 0.250 | 40 | 1.00 % / 3.00 % / 3.00 % |",
        "| F | ibvs | estimated | 1 | 100.0 % | 0.250 | 60 | 2.00 % / 5.00 % / 5.00 % |",
    ]


# ----------------------------------------------------------------------------- runner
@pytest.mark.parametrize("where", ["simulation", "outputs"])
def test_a_ctrl_c_is_recorded_in_metrics_json_and_raised_on(where, tmp_path, monkeypatch):
    """Ctrl-C before the simulator loop caught it, or while the outputs are written: the
    KeyboardInterrupt goes on up, and metrics.json says `interrupted` and when (the
    finished run's metrics kept in the second case)."""
    from experiments import runner

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "simulate_task" if where == "simulation" else
                        "write_run_figures", interrupt)
    s = load_scenario("case_study", ["duration_s=0.06"])
    with pytest.raises(KeyboardInterrupt):
        runner.run_scenario(s, "case_study", tmp_path, progress=False, figures=True)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["controller"] == s.controller.name
    if where == "simulation":
        assert m["message"] == "interrupted before the simulation started"
        assert "final_feature_error_px" not in m
    else:
        assert m["message"].startswith("interrupted while writing the outputs (")
        assert m["end_time_s"] == pytest.approx(0.06, abs=1e-9)
        assert np.isfinite(m["final_feature_error_px"])


# ----------------------------------------------------------------------------- training
def _git(cwd, *args) -> str:
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.com",
                           *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


def test_the_code_version_is_the_checkouts_commit_else_the_package_version(tmp_path,
                                                                            monkeypatch):
    """In a git checkout: its commit (abbreviated), `-dirty` once a tracked file changed;
    outside one: the installed package's version."""
    from importlib.metadata import version

    from experiments.training import patterns

    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("a\n")
    _git(repo, "add", "a.txt")
    _git(repo, "commit", "-qm", "one")
    head = _git(repo, "rev-parse", "HEAD")
    monkeypatch.setattr(patterns, "PROJECT_ROOT", repo)
    v = patterns.code_version()
    assert len(v) >= 7 and head.startswith(v)
    (repo / "a.txt").write_text("b\n")
    assert patterns.code_version() == v + "-dirty"
    plain = tmp_path / "plain"
    plain.mkdir()
    monkeypatch.setattr(patterns, "PROJECT_ROOT", plain)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))  # no repository above it
    assert patterns.code_version() == f"puma-ibvs {version('puma-ibvs')}"


def test_a_noisy_teachers_states_are_labelled_with_its_clean_command(kin):
    """DART: the arm executes the teacher's command plus a seeded kick z * noise *
    ||qdot|| / sqrt(6), z ~ N(0, I6) drawn six at a time from the law's generator; the
    label dq is the teacher's own command: so each next state's executed dq_prev minus
    this state's label is T times that kick, and the first label is the noise-free
    teacher's."""
    from experiments.training.patterns import PerturbedLaw, record_states
    from simulation.build import make_law, resolve_task

    s = load_scenario("case_study")
    s.controller.name = "ibvs"
    task = resolve_task(s, kin)
    noisy = PerturbedLaw(make_law(s, task, kin), 0.3, np.random.default_rng(5))
    S = record_states(task, noisy, kin, 6, skip_epipolar=True)
    clean = record_states(task, make_law(s, task, kin), kin, 1, skip_epipolar=True)
    np.testing.assert_allclose(S["dq"][0], clean["dq"][0], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(S["dq_prev"][0], np.zeros(6))
    z = np.random.default_rng(5)
    for k in range(5):
        kick = z.normal(0.0, 1.0, 6) * 0.3 * np.linalg.norm(S["dq"][k]) / np.sqrt(6)
        np.testing.assert_allclose(S["dq_prev"][k + 1] - S["dq"][k], kick,
                                   rtol=1e-6, atol=1e-12)
        assert np.linalg.norm(kick) > 1e-3 * np.linalg.norm(S["dq"][k])  # a real kick


def test_the_rotation_familys_start_is_turned_60_to_120_deg_either_way(kin):
    """optical_turn_deg (60, 120): q6 of the start is q6* +- U(60, 120) deg, the other
    joints displaced as usual; over 16 seeded tasks both signs occur."""
    from experiments.evaluation import EVAL_RANGES, ROTATION_DEG
    from experiments.training.patterns import sample_task

    base = load_scenario("case_study")
    turns = []
    for seed in range(16):
        _, d = sample_task(base, EVAL_RANGES, np.random.default_rng(seed), kin,
                           optical_turn_deg=ROTATION_DEG)
        turns.append(np.rad2deg(d["q0"][5] - d["q_desired"][5]))
    turns = np.array(turns)
    assert np.all((np.abs(turns) >= 60.0) & (np.abs(turns) <= 120.0)), turns
    assert np.any(turns > 0) and np.any(turns < 0)


def test_the_chapter_form_trains_one_network_and_records_its_input_box(tmp_path,
                                                                       monkeypatch):
    """form: chapter, through train_pipeline: one fit job `dq` on the 2 x 4 RIVES states
    (every mark visible here), 44 inputs; the checkpoint's ood_range of `dq` is [min, max,
    mean, std] of those inputs per column (numpy by hand), a constant column's std 1."""
    from controllers.ann.checkpoint import load_checkpoint
    from experiments import report_ann
    from experiments.training import train
    from experiments.training.train import (
        CHECKPOINT_NAME,
        NetworkParams,
        OptimParams,
        TrainConfig,
        _range,
    )

    fits = []
    real = train.run_jobs

    def jobs(fit_jobs, *a, **k):
        fits.extend(fit_jobs)
        return real(fit_jobs, *a, **k)

    monkeypatch.setattr(train, "run_jobs", jobs)
    monkeypatch.setattr(report_ann, "plot_learning_curves", lambda *a: None)  # a figure
    cfg = TrainConfig(form="chapter", teacher="rives", scenario="rives", patterns=2, steps=4,
                      noise=0.0, workers=1, seed=1,
                      networks=NetworkParams(hidden=[8], epochs=1),
                      optim=OptimParams(dtype="float64"))
    train.train_pipeline(cfg, tmp_path, workers=1, progress=False)
    assert [f.name for f in fits] == ["dq"]
    x = fits[0].x
    assert x.shape == (8, 44) and fits[0].y.shape == (8, 6, 1)
    _, meta = load_checkpoint(tmp_path / CHECKPOINT_NAME)
    assert meta["form"] == "chapter" and list(meta["ood_range"]) == ["dq"]
    lo, hi, mean, std = (np.asarray(v) for v in meta["ood_range"]["dq"])
    np.testing.assert_allclose(lo, x.min(0), rtol=1e-12, atol=0)
    np.testing.assert_allclose(hi, x.max(0), rtol=1e-12, atol=0)
    np.testing.assert_allclose(mean, x.mean(0), rtol=1e-9, atol=1e-15)
    sd = x.std(0)
    assert np.all(sd < 1.0)  # normalized features, radians: every column's std is small
    np.testing.assert_allclose(std, np.where(sd > 1e-8, sd, 1.0), rtol=1e-9, atol=0)
    # a constant column: std 1 (a z-score that divides by it stays finite)
    assert _range(np.array([[0.0, 5.0], [1.0, 5.0]])) == [[0.0, 5.0], [1.0, 5.0],
                                                         [0.5, 5.0], [0.5, 1.0]]
