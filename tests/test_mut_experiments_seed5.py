"""Tests for the killable survivors of experiments/' held-out mutation sample of seed 5
(docs/mutation.md), written after that sample was measured (so not in its figure): what
each command, statistic and file does, against answers known by construction."""

from __future__ import annotations

import io
import json
import sys

import numpy as np
import pytest
from study_records import eval_result

from simulation.scenario import load_scenario


class _Stop(Exception):
    """Raised by a recorder where the command would start its work."""


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_run_as_a_module_reads_its_flags_from_the_command_line(monkeypatch):
    """`python -m experiments.calibrate --trials 0` (main() without argv reads sys.argv):
    the bad flag is argparse's usage error, exit 2."""
    from experiments import calibrate

    monkeypatch.setattr(sys, "argv", ["calibrate", "--trials", "0"])
    with pytest.raises(SystemExit) as e:
        calibrate.main()
    assert e.value.code == 2


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal (tqdm draws on a terminal unless disabled)."""

    def isatty(self) -> bool:
        return True


def test_the_noise_sweep_draws_no_progress_bar_when_quiet_even_on_a_terminal(monkeypatch,
                                                                              kin):
    from experiments.calibrate import noise_sweep

    s = load_scenario("case_study")
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    noise_sweep(s, kin, 6, 1, 0, levels=(0.0,), progress=False)
    assert err.getvalue() == ""
    noise_sweep(s, kin, 6, 1, 0, levels=(0.0,), progress=True)  # the bar is there otherwise
    assert "calib" in err.getvalue()


def test_an_interrupted_command_records_how_it_ended(tmp_path, monkeypatch):
    """run.py: a command stopped by Ctrl-C exits 130 and its record file (record_stop_in)
    says so, with the command, its details and both times."""
    import run
    from experiments import calibrate

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(calibrate, "noise_sweep", interrupted)
    out = tmp_path / "cal"
    assert run.main(["calibrate", "--poses", "6", "--quiet", "--out", str(out)]) == 130
    rec = json.loads((out / "calibration.json").read_text())
    assert {k: rec[k] for k in ("command", "status", "scenario")} == {
        "command": "calibrate", "status": "interrupted", "scenario": "case_study"}
    assert rec["started"] <= rec["stopped"]


# ----------------------------------------------------------------------------- compare
def test_compare_passes_the_ray_address_on(tmp_path, monkeypatch):
    """`compare --backend ray --address A`: the executor's default backend is Ray at A."""
    from experiments import compare, parallel

    monkeypatch.setattr(parallel.DEFAULTS, "backend", "local")
    monkeypatch.setattr(parallel.DEFAULTS, "address", None)

    def recorder(*a, **k):
        raise _Stop

    monkeypatch.setattr(compare, "run_jobs", recorder)
    with pytest.raises(_Stop):
        compare.main(["--backend", "ray", "--address", "10.1.2.3:6379", "--no-drake",
                      "--quiet", "--out", str(tmp_path / "c")])
    assert (parallel.DEFAULTS.backend, parallel.DEFAULTS.address) == ("ray", "10.1.2.3:6379")


# ----------------------------------------------------------------------------- evaluation
_task = eval_result


def test_the_bootstrap_intervals_use_the_resamples_asked_for():
    """One resample: both percentiles of one value, so each bootstrap interval is a point
    (with 1000 resamples of three different tasks it is not)."""
    from experiments.evaluation import summarize_streams

    z = np.zeros((3, 6))
    res = [_task(1000, z + a, z, index=i) for i, a in enumerate((1e-3, 2e-3, 5e-3))]
    ci = summarize_streams(res, seed=3, resamples=1)["pooled"]["ci95"]
    for key in ("dq_step_error_rms_rad", "joint_traj_diff_median_rad"):
        lo, hi = ci[key]
        assert lo == hi, key


def test_a_switch_on_the_first_frame_is_a_switch():
    """The network's loop in RIVES phase 2 from frame 0, its teacher never: a mismatch
    (frame 0 is in the window); both from frame 0: none."""
    from experiments.evaluation import switch_mismatch

    r = {"phase_net": np.array([2.0, 2.0, 2.0]), "phase_teacher": np.array([1.0, 1.0, 1.0])}
    assert switch_mismatch(r, n_iter=3)
    r = {"phase_net": np.array([2.0, 2.0, 2.0]), "phase_teacher": np.array([2.0, 2.0, 3.0])}
    assert not switch_mismatch(r, n_iter=3)


# ----------------------------------------------------------------------------- montecarlo
def test_a_run_of_exactly_the_trial_limit_is_accepted(tmp_path, monkeypatch):
    """MAX_TOTAL_TRIALS (200 000) a run: 2 configurations x 100 000 trials reach the
    controllers' check; one more trial per configuration is refused, exit 2."""
    from experiments.montecarlo import cli as mc_cli

    assert mc_cli.MAX_TOTAL_TRIALS == 2 * mc_cli.MAX_TRIALS == 200_000

    def recorder(*a, **k):
        raise _Stop

    monkeypatch.setattr(mc_cli, "check_controllers", recorder)
    args = ["--quiet", "--out", str(tmp_path / "mc"), "--sweep", "faults.pixel_noise_px=0,0.5"]
    with pytest.raises(_Stop):
        mc_cli.main([*args, "--trials", "100000"])
    assert mc_cli.main([*args, "--sweep", "faults.dropout_probability=0.1",
                        "--trials", "66667"]) == 2  # 3 x 66 667 = 200 001


def test_a_set_value_may_hold_an_equals_sign():
    """--set description=a=b: the key is the part before the first '='."""
    from experiments.montecarlo.cli import split_special

    assert split_special(["description=a=b", "target.speed_mps=0.25"], "--set") == (
        ["description=a=b"], {"target.speed_mps": 0.25})


def test_reading_a_clean_stream_leaves_the_file_as_it_is(tmp_path):
    """read_stream rewrites trials.jsonl only to cut a torn last line: a clean file keeps
    its inode (no atomic rewrite)."""
    from experiments.montecarlo.stream import read_stream

    p = tmp_path / "trials.jsonl"
    rows = [{"config": "baseline", "controller": "ibvs", "trial": i, "status": "converged"}
            for i in range(2)]
    p.write_text("".join(json.dumps(r) + "\n" for r in rows))
    ino = p.stat().st_ino
    assert read_stream(p) == rows
    assert p.stat().st_ino == ino
    p.write_text(p.read_text() + '{"config": "base')  # a torn last line is cut
    assert read_stream(p) == rows
    assert p.read_text() == "".join(json.dumps(r) + "\n" for r in rows)


# ----------------------------------------------------------------------------- report_depth
def test_each_folders_bars_sit_at_its_own_ticks(tmp_path, monkeypatch):
    """Two folders x three depth sources: the bars of folder j, source s at j * 4 + s (a
    group of three ticks per folder, one tick apart), none on another folder's ticks."""
    from experiments import report_depth

    seen = []
    monkeypatch.setattr(report_depth, "figure_depth",
                        lambda labels, controllers, groups_at, out: seen.extend(groups_at))
    folders = []
    for name in ("a", "b"):
        d = tmp_path / name
        d.mkdir()
        d.joinpath("trials.jsonl").write_text("".join(
            json.dumps({"controller": "ibvs", "sweep_value": src, "converged": True,
                        "status": "converged", "iterations": 9, "final_true_error_px": 0.1})
            + "\n" for src in ("true", "desired", "estimated")))
        folders.append(str(d))
    assert report_depth.main([str(tmp_path / "f.png"), *folders]) == 0
    assert [(x0, src) for x0, _, src, _ in seen] == [
        (0, "true"), (1, "desired"), (2, "estimated"),
        (4, "true"), (5, "desired"), (6, "estimated")]


# ----------------------------------------------------------------------------- training
def test_a_start_inside_the_limit_margin_is_drawn_again(monkeypatch, kin):
    """sample_task keeps q0 LIMIT_MARGIN_RAD (0.1 rad) inside the joint limits: a first draw
    whose start is 0.05 rad inside q6's upper limit is refused, the next one is taken."""
    from experiments.sampling import LIMIT_MARGIN_RAD, TaskDraw, TaskRanges
    from experiments.training import patterns

    base = load_scenario("case_study")
    hi6 = kin.joint_limits[5, 1]
    q_des = np.array(base.task.desired_q, float)
    q_des[5] = hi6 - 0.25  # itself inside the margin
    ranges = TaskRanges(displacement_rad=[0, 0, 0, 0, 0, 0.2])
    units = iter([np.array([0, 0, 0, 0, 0, 1.0]), np.array([0, 0, 0, 0, 0, -1.0])])
    xyz = np.array(base.task.target_xyz_in_camera, float)
    rpy = np.array(base.task.target_rpy_deg_in_camera, float)
    monkeypatch.setattr(patterns, "draw_task_values",
                        lambda task, r, rng: TaskDraw(q_des.copy(), xyz, rpy, next(units)))
    assert hi6 - (q_des[5] + 0.2) < LIMIT_MARGIN_RAD  # the first start: 0.05 rad inside
    _, info = patterns.sample_task(base, ranges, np.random.default_rng(0), kin)
    np.testing.assert_allclose(info["q0"][5], q_des[5] - 0.2, atol=1e-12)


def test_the_label_error_is_the_network_minus_its_teacher_at_the_first_frame():
    """label_err: the network's dq minus the teacher's label at the network's own states. On
    frame 0 both loops are at the same start, so the label there is the teacher's own first
    step: label_err[0] = dq_net[0] - dq_teacher[0]."""
    from common.paths import PROJECT_ROOT
    from controllers.ann.checkpoint import load_checkpoint
    from experiments.evaluation import EVAL_RANGES, EvalJob, eval_job

    ck = str(PROJECT_ROOT / "controllers/ann/default.pt")
    teacher = load_checkpoint(ck)[1]["teacher"]
    r = eval_job(EvalJob(ck, load_scenario("case_study"), teacher, EVAL_RANGES, 0, -1, 3,
                         case_study=True))
    assert np.max(np.abs(r["dq_teacher"][0])) > 1e-4  # a step, not zero
    np.testing.assert_allclose(r["label_err"][0], r["dq_net"][0] - r["dq_teacher"][0],
                               rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- train
def _tiny_pipeline(tmp_path, monkeypatch, dtype: str):
    """train_pipeline on two 8-frame RIVES rollouts whose phases and visibility are set by
    hand (job 0: phases 1 1 2 2 2 3 3 3; job 1: phase 3 with mark 0 hidden on frame 0);
    returns (the fit jobs, the model handed to save_checkpoint)."""
    from controllers.ann import checkpoint
    from experiments.training import shards, train
    from experiments.training.train import NetworkParams, OptimParams, TrainConfig

    real_sharded, real_jobs = shards.run_sharded, train.run_jobs

    def sharded(*a, **k):
        res = real_sharded(*a, **k)
        for r, phases in zip(res, ([1, 1, 2, 2, 2, 3, 3, 3], [3] * 8), strict=True):
            assert len(r["phase"]) == 8
            r["phase"] = np.asarray(phases, float)
            r["visible"] = np.ones_like(r["visible"], bool)
        res[1]["visible"][0, 0] = False
        return res

    fits, models = [], []

    def jobs(fit_jobs, *a, **k):
        fits.extend(fit_jobs)
        return real_jobs(fit_jobs, *a, **k)

    def save(path, model, meta):
        models.append(model)
        raise _Stop

    monkeypatch.setattr(shards, "run_sharded", sharded)
    monkeypatch.setattr(train, "run_jobs", jobs)
    monkeypatch.setattr(checkpoint, "save_checkpoint", save)
    cfg = TrainConfig(teacher="rives", patterns=2, steps=8, noise=0.0, workers=1, seed=1,
                      networks=NetworkParams(hidden=[8], joint_hidden=[8], joint_samples=40,
                                             epochs=1, joint_epochs=1, augment=2),
                      optim=OptimParams(dtype=dtype))
    with pytest.raises(_Stop):
        train.train_pipeline(cfg, tmp_path, workers=1, progress=False)
    return {f.name: f for f in fits}, models[0]


def test_the_trans_network_trains_on_the_phase_2_and_phase_1_states_with_every_mark(
        tmp_path, monkeypatch):
    """trans: the states with all marks visible in phase 2, and in phase 1 for coverage
    (not phase 3), each with 2 jittered copies: job 0's frames 0-4, 5 x 3 rows. A state of
    another task with a hidden mark changes nothing."""
    fits, _ = _tiny_pipeline(tmp_path, monkeypatch, "float32")
    assert len(fits["trans"].x) == 5 * 3


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_checkpointed_networks_have_the_configured_dtype(tmp_path, monkeypatch, dtype):
    _, model = _tiny_pipeline(tmp_path, monkeypatch, dtype)
    want = {"float32": "torch.float32", "float64": "torch.float64"}[dtype]
    assert {str(t.dtype) for t in model.state_dict().values()} == {want}


# ----------------------------------------------------------------------------- runner
def test_camera_animation_reaches_the_camera_figures(tmp_path, monkeypatch):
    """camera.animation: true asks the camera figures for the GIF too."""
    from experiments import report_camera
    from experiments.runner import run_scenario

    calls = []
    monkeypatch.setattr(report_camera, "write_camera_figures",
                        lambda *a, **k: calls.append(k.get("animation", False)))
    s = load_scenario("case_study", ["duration_s=0.06", "camera.animation=true"])
    run_scenario(s, "case_study", tmp_path, progress=False, figures=True)
    assert calls == [True]


def test_compares_drake_case_study_runs_the_network_beside_its_teacher():
    """compare's Drake-loop case study (0.2 s of it): both laws run from the same start,
    too short to converge; the network imitates its teacher, so their feature errors after
    0.2 s agree to well under a pixel (both about 49 px here)."""
    from common.paths import PROJECT_ROOT
    from controllers.ann.checkpoint import load_checkpoint
    from experiments.evaluation import drake_case_study

    ck = str(PROJECT_ROOT / "controllers/ann/default.pt")
    teacher = load_checkpoint(ck)[1]["teacher"]
    out = drake_case_study(ck, load_scenario("case_study", ["duration_s=0.2"]), teacher)
    assert sorted(out) == sorted({"ann", teacher})
    assert [out[k]["status"] for k in ("ann", teacher)] == ["not_converged"] * 2
    assert abs(out["ann"]["final_feature_error_px"]
               - out[teacher]["final_feature_error_px"]) < 0.5
