"""The defaults a user relies on reach the work they control, and the gaps of experiments/
that mutation testing showed (docs/mutation.md): what `run.py compare`, `montecarlo`, `train`,
`calibrate` and `versus` do when a flag is not given (the values the help texts, README and
docs/ann.md state), the chapter network's training set, and a run's stale outputs.

Each command runs for real up to the point where its jobs are handed to the executor; the
executor is replaced by a recorder that stops the command there (no job runs)."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
from study_records import judged_kinematic_trial

from common import seeds
from common.paths import PROJECT_ROOT


class _Stop(Exception):
    """Raised by a recorder where the command would start its jobs."""


# ----------------------------------------------------------------------------- compare
def test_compare_defaults_are_three_streams_of_50_tasks_at_seed_12345(tmp_path, monkeypatch):
    """README's compare table: "worst of 3 streams x 50 tasks"; --seed 12345, --steps 250,
    --workers 2, the default checkpoint controllers/ann/default.pt, --ranges fixed
    (EVAL_RANGES), --family training, newton_steps 1 (docs/ann.md)."""
    from experiments import compare
    from experiments.evaluation import EVAL_RANGES

    batches = []

    def recorder(jobs, workers, desc, *a, **k):
        batches.append((desc, list(jobs), workers))
        if desc == "case study":
            return [None]
        raise _Stop

    monkeypatch.setattr(compare, "run_jobs", recorder)
    with pytest.raises(_Stop):
        compare.main(["--no-drake", "--quiet", "--out", str(tmp_path / "c")])
    (d0, case, w0), (d1, held, w1) = batches
    default_pt = str((PROJECT_ROOT / "controllers/ann/default.pt").resolve())
    assert d0 == "case study" and w0 == 1 and len(case) == 1
    assert case[0].case_study and case[0].index == -1 and case[0].checkpoint == default_pt
    assert d1 == "held-out tasks (3 streams)" and w1 == 2
    assert len(held) == 150
    streams = [seeds.eval_stream(j) for j in range(3)]
    assert [(j.stream, j.index) for j in held] == [(s, i) for s in streams for i in range(50)]
    for j in case + held:
        assert (j.seed, j.steps, j.ranges, j.checkpoint) == (12345, 250, EVAL_RANGES,
                                                              default_pt)
    for j in held:
        assert (j.family, j.newton_steps, j.law, j.displacement_scale) == (
            "training", 1, "network", 1.0)
    a = compare.parser().parse_args([])
    assert a.out == "out/compare" and a.sweep_tasks == 20
    assert a.scales == [0.5, 1.0, 1.5, 2.0, 3.0]  # the displacement sweep's x0.5 .. x3
    assert (a.no_drake, a.no_baselines, a.quiet) == (False, False, False)


# ----------------------------------------------------------------------------- montecarlo
def test_montecarlo_defaults_are_50_ibvs_trials_of_seed_0_on_every_cpu(tmp_path, monkeypatch):
    """USAGE and --help: --controller ibvs, --trials 50 (per configuration), --seed 0,
    --stop-after 0.2 s, the Drake loop unless --kinematic, a local pool of all CPUs, the
    case study; the recorder stops the run as Ctrl-C would (exit 130, nothing ran)."""
    from experiments import parallel
    from experiments.montecarlo import cli as mc_cli
    from simulation.scenario import load_scenario

    calls = []

    def recorder(fn, jobs, **kwargs):
        calls.append((list(jobs), kwargs))
        raise KeyboardInterrupt

    monkeypatch.setattr(parallel, "run", recorder)
    out = tmp_path / "mc"
    assert mc_cli.main(["--quiet", "--out", str(out)]) == 130
    [(jobs, kw)] = calls
    assert [(j.controller, j.trial, j.config_index) for j in jobs] == [
        ("ibvs", i, 0) for i in range(50)]
    for j in jobs:
        assert (j.seed, j.stop_after_converged_s, j.kinematic) == (0, 0.2, False)
        assert j.config.scenario == load_scenario("case_study")
    assert kw["workers"] == max(1, os.cpu_count() or 1)
    assert (kw["backend"], kw["address"], kw["progress"]) == ("local", None, False)
    meta = json.loads((out / "summary.json").read_text())["meta"]
    assert (meta["trials_per_config"], meta["seed"], meta["loop"]) == (50, 0, "drake")
    assert meta["status"] == "interrupted"
    assert mc_cli.parse_args([]).out == "out/montecarlo"


# ----------------------------------------------------------------------------- train
def _train_config(tmp_path: Path) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text("teacher: ibvs\npatterns: 7\nsteps: 12\nseed: 11\nworkers: 1\n"
                 f"out_dir: {tmp_path / 'from_config'}\n")
    return p


@pytest.fixture
def train_calls(monkeypatch):
    import experiments.training.train as train

    calls = []

    def recorder(cfg, out, **kw):
        calls.append((cfg, Path(out)))
        raise _Stop

    monkeypatch.setattr(train, "train_pipeline", recorder)
    return calls


def test_train_without_flags_runs_the_config_as_written(tmp_path, train_calls):
    from experiments.training import cli
    from experiments.training.train import load_train_config

    path = _train_config(tmp_path)
    with pytest.raises(_Stop):
        cli.main(["--config", str(path), "--quiet"])
    [(cfg, out)] = train_calls
    assert cfg == load_train_config(path)  # no flag overrides anything
    assert (cfg.teacher, cfg.patterns, cfg.seed, cfg.workers) == ("ibvs", 7, 11, 1)
    assert out == tmp_path / "from_config"  # --out's default: the config's out_dir


def test_train_flags_override_the_config(tmp_path, train_calls):
    from experiments.training import cli
    from experiments.training.train import load_train_config

    path = _train_config(tmp_path)
    with pytest.raises(_Stop):
        cli.main(["--config", str(path), "--quiet", "--teacher", "pbvs", "--patterns", "3",
                  "--seed", "5", "--workers", "2", "--epochs", "4",
                  "--out", str(tmp_path / "o")])
    [(cfg, out)] = train_calls
    base = load_train_config(path)
    assert cfg == dataclasses.replace(base, teacher="pbvs", patterns=3, seed=5, workers=2,
                                      networks=dataclasses.replace(base.networks, epochs=4))
    assert out == tmp_path / "o"


def test_train_default_config_is_scenarios_training_default(tmp_path, train_calls,
                                                             monkeypatch):
    from experiments.training import cli
    from experiments.training.train import load_train_config

    monkeypatch.chdir(tmp_path)  # a relative out_dir is under the working directory
    with pytest.raises(_Stop):
        cli.main(["--quiet"])
    [(cfg, out)] = train_calls
    default = load_train_config(PROJECT_ROOT / "scenarios/training/default.yaml")
    assert cfg == default
    assert out == tmp_path / default.out_dir
    assert cli.parser().parse_args(["--install"]).install == str(
        PROJECT_ROOT / "controllers/ann/default.pt")  # --install's default destination
    assert cli.parser().parse_args([]).install is None  # nothing installed unless asked


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_defaults_are_the_scenarios_and_ten_trials(tmp_path, monkeypatch):
    """--poses, --noise, --method, --seed default to the scenario's calibration section and
    seed; --trials to 10 per noise level; each flag, when given, replaces its key."""
    from experiments import calibrate
    from simulation.scenario import load_scenario

    calls = []

    def recorder(s, kin, poses, trials, seed, levels, progress=True):
        calls.append((s, poses, trials, seed, levels))
        raise _Stop

    monkeypatch.setattr(calibrate, "noise_sweep", recorder)
    with pytest.raises(_Stop):
        calibrate.main(["--quiet", "--out", str(tmp_path / "a")])
    with pytest.raises(_Stop):
        calibrate.main(["--quiet", "--out", str(tmp_path / "b"), "--poses", "7", "--noise",
                        "0.25", "--method", "dlt", "--seed", "3", "--trials", "2"])
    (s0, poses0, trials0, seed0, levels0), (s1, poses1, trials1, seed1, levels1) = calls
    base = load_scenario("case_study")
    assert s0 == base
    assert (poses0, trials0, seed0) == (base.calibration.poses, 10, base.seed)
    assert base.calibration.noise_px in levels0
    assert (s1.calibration.poses, s1.calibration.noise_px, s1.calibration.method, s1.seed) \
        == (7, 0.25, "dlt", 3)
    assert (poses1, trials1, seed1) == (7, 2, 3) and 0.25 in levels1
    assert list(levels1) == sorted(levels1)


# ----------------------------------------------------------------------------- versus
def test_versus_defaults_to_ibvs_and_rives_on_the_case_study():
    """README: `run.py versus` is ibvs vs rives from the same start."""
    from experiments.versus import parse_controllers, parser

    a = parser().parse_args([])
    assert parse_controllers(a.controllers) == ["ibvs", "rives"]
    assert a.scenario == "case_study" and a.duration is None and a.overrides == []


# ----------------------------------------------------------------------------- _chapter_fit
def test_the_chapter_network_trains_on_the_states_with_every_mark_visible():
    """The chapter's one network (controllers.ann.chapter): inputs (dq_prev, e, s, q) of the
    states whose 8 marks are all visible, label the teacher's dq, the task folds of those
    states, 6 outputs, seed cfg.seed + 5 (docstring of _chapter_fit)."""
    from controllers.ann.chapter import chapter_inputs
    from experiments.training.fit import task_folds
    from experiments.training.train import TrainConfig, _chapter_fit

    rng = np.random.default_rng(3)
    n, N = 9, 8
    vis = np.ones((n, N), bool)
    vis[[1, 4, 8], [0, 7, 3]] = False  # states 1, 4, 8 miss one mark each
    S = {"visible": vis, "dq_prev": rng.normal(size=(n, 6)), "xy": rng.normal(size=(n, 2 * N)),
         "xy_desired": rng.normal(size=(n, 2 * N)), "q": rng.normal(size=(n, 6)),
         "dq": rng.normal(size=(n, 6)), "stream": np.full(n, 3), "task": np.arange(n) // 2}
    cfg = TrainConfig(form="chapter", seed=21)
    [job], ood = _chapter_fit(cfg, S)
    keep = [0, 2, 3, 5, 6, 7]
    x = chapter_inputs(S["dq_prev"][keep], S["xy"][keep], S["xy_desired"][keep], S["q"][keep])
    assert job.name == "dq" and job.seed == 26 and job.epochs == cfg.networks.epochs
    np.testing.assert_array_equal(job.x, x)
    np.testing.assert_array_equal(job.y, S["dq"][keep].reshape(6, 6, 1))
    folds = task_folds(S["stream"], S["task"], cfg.optim.val_fraction, 21)
    np.testing.assert_array_equal(job.val, folds[keep])
    assert job.params is cfg.networks
    # a 6 x 1 gain on the 6 + 16 + 16 + 6 = 44 inputs, the config's hidden layers
    assert (job.config["n_in"], job.config["rows"], job.config["cols"]) == (44, 6, 1)
    assert job.config["hidden"] == cfg.networks.hidden
    assert job.config["activation"] == cfg.networks.activation
    assert list(ood) == ["dq"]
    np.testing.assert_allclose(ood["dq"][0], x.min(0))
    np.testing.assert_allclose(ood["dq"][1], x.max(0))


# ----------------------------------------------------------------------------- runner
def test_a_run_removes_the_sometimes_written_files_of_an_earlier_run(tmp_path):
    """A run without Meshcat, the figures off: meshcat.html, the RIVES figures and the camera
    view of an earlier run in the same folder are gone; log.npz, diagram.dot and the final
    metrics.json are written; a file the run does not write is kept."""
    from experiments.runner import SOMETIMES_WRITTEN, run_scenario
    from simulation.scenario import load_scenario

    out = tmp_path / "run"
    out.mkdir()
    for name in SOMETIMES_WRITTEN:
        (out / name).write_text("stale")
    (out / "notes.txt").write_text("kept")
    s = load_scenario("case_study", ["duration_s=0.1"])
    result = run_scenario(s, "case_study", out, progress=False, figures=False)
    assert not any((out / name).exists() for name in SOMETIMES_WRITTEN)
    assert (out / "notes.txt").read_text() == "kept"
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == result.status != "running"
    assert m["controller_parameters"] == []  # IBVS runs the scenario's own parameters
    assert "digraph" in (out / "diagram.dot").read_text()
    logs = np.load(out / "log.npz")
    # the start: desired_q + initial_joint_offset (TaskParams), by hand
    np.testing.assert_allclose(logs["q0"], np.add(s.task.desired_q, s.task.initial_joint_offset),
                               atol=1e-12)
    np.testing.assert_allclose(logs["q_desired"], s.task.desired_q, atol=1e-12)
    assert logs["state_t"][-1] == pytest.approx(0.1, abs=0.011)


# ----------------------------------------------------------------------------- shards
@dataclasses.dataclass(frozen=True)
class _ShardJob:
    stream: int
    index: int
    value: float
    fail: bool = False


_RAN: list[int] = []  # the jobs _shard_fn ran (in this process: workers=1)


def _shard_fn(job: _ShardJob) -> dict:
    _RAN.append(job.index)
    if job.fail:
        raise ValueError(f"job {job.index} refuses")
    return {"x": job.value * np.arange(3.0), "label": np.array(f"task {job.index}")}


def test_shards_come_back_in_job_order_and_a_failure_names_its_job(tmp_path):
    from experiments.training.shards import load_shard, run_sharded

    d = tmp_path / "shards"
    jobs = [_ShardJob(2, i, float(i)) for i in (4, 1, 7)]
    _RAN.clear()
    res = run_sharded(_shard_fn, jobs, d, 1, "t", progress=False)
    assert [r["label"] for r in res] == ["task 4", "task 1", "task 7"]
    assert all(type(r["label"]) is str for r in res)  # a 0-d text array back to str
    for r, v in zip(res, (4.0, 1.0, 7.0), strict=True):
        np.testing.assert_array_equal(r["x"], [0.0, v, 2 * v])
    assert sorted(p.name for p in d.glob("*.npz")) == [
        "stream00002_task000001.npz", "stream00002_task000004.npz",
        "stream00002_task000007.npz"]
    # a shard without a fingerprint (not this code's) is recomputed, the others reused
    np.savez(d / "stream00002_task000001.npz", x=np.zeros(3), label=np.array("task 1"))
    _RAN.clear()
    run_sharded(_shard_fn, jobs, d, 1, "t", progress=False)
    assert _RAN == [1]
    # a rerun with two new jobs, the second of which fails: the first's shard is kept, the
    # error names 1 failure of the 2 jobs run and the failed job's index in the job list (4)
    more = [*jobs, _ShardJob(2, 8, 8.0), _ShardJob(2, 9, 9.0, fail=True)]
    _RAN.clear()
    with pytest.raises(RuntimeError, match=r"^t: 1 of 2 jobs failed; the first, job 4 "
                       r"\(.*index=9.*\): ValueError: job 9 refuses"):
        run_sharded(_shard_fn, more, d, 1, "t", progress=False)
    assert _RAN == [8, 9]
    r8, fp8 = load_shard(d / "stream00002_task000008.npz")
    np.testing.assert_array_equal(r8["x"], [0.0, 8.0, 16.0])
    assert len(fp8) == 64 and not (d / "stream00002_task000009.npz").exists()


def test_an_unreadable_shard_is_a_value_error_naming_it(tmp_path):
    from experiments.training.shards import load_shard

    for i, data in enumerate((b"PK\x03\x04 a torn zip", b"neither zip nor npy")):
        p = tmp_path / f"stream00000_task{i:06d}.npz"
        p.write_bytes(data)
        with pytest.raises(ValueError, match=f"state shard {p}: cannot read it"):
            load_shard(p)


# ----------------------------------------------------------------------------- judge
def test_a_kinematic_trials_row_is_its_rollout_by_hand(monkeypatch, kin):
    """judge.run_trial with --kinematic: the row's errors, iterations, times, conditioning
    and damping are those of the trial's own rollout, worked out here from its per-frame
    arrays (RMS over the visible marks; converged from the first frame after the last one
    at or above converge_px); the sweep point, controller and trial are the job's."""
    from controllers.base import DIAG_INDEX
    from experiments.montecarlo import cli as mc_cli

    cfg = mc_cli.make_config("case_study", [], 4.0, "controller.ibvs.gain=2",
                             ("controller.ibvs.gain", 2))
    row, task, r = judged_kinematic_trial(monkeypatch, cfg, 3, 4)
    assert row["status"] == r.status and row["message"] == r.message
    assert (row["config"], row["sweep_key"], row["sweep_value"], row["controller"],
            row["trial"]) == ("controller.ibvs.gain=2", "controller.ibvs.gain", 2, "ibvs", 3)
    d = np.linalg.norm(r.uv - task.uv_desired[None], axis=2)  # (K, N) px
    err = np.sqrt(np.array([np.mean(d[k][r.visible[k]] ** 2) for k in range(len(d))]))
    assert row["initial_error_px"] == pytest.approx(err[0], rel=1e-9)
    assert row["final_error_px"] == pytest.approx(err[-1], rel=1e-9)
    above = np.flatnonzero(err >= task.converge_px)
    k_conv = 0 if len(above) == 0 else above[-1] + 1
    assert k_conv < len(err), "the trial should converge in 4 s"
    assert row["time_to_converge_s"] == pytest.approx(r.t[k_conv], abs=1e-12)
    assert row["iterations"] == round(r.t[k_conv] / task.period_s)
    assert row["end_time_s"] == pytest.approx(r.t[-1], abs=1e-12)
    dg = r.diagnostics
    assert row["max_jacobian_condition"] == np.max(dg[:, DIAG_INDEX["jacobian_condition"]])
    assert row["max_damping"] == np.max(dg[:, DIAG_INDEX["damping"]])
    assert (row["torque_saturation_fraction"], row["joint_limit_violated"], row["nan"]) == (
        0.0, False, False)
    assert row["converged"] is (row["final_true_error_px"] < task.converge_px) is True
    assert row["wall_time_s"] > 0


def test_a_trial_that_raises_is_an_exception_row(monkeypatch):
    """An exception inside a trial is its row (status, type and message, traceback, not
    converged), never raised."""
    from experiments.montecarlo import cli as mc_cli
    from experiments.montecarlo import judge
    from experiments.montecarlo.trials import Job
    from experiments.sampling import MONTECARLO_RANGES

    def boom(task, law, k):
        raise ZeroDivisionError("injected in the rollout")

    monkeypatch.setattr(judge, "_rollout", boom)
    cfg = mc_cli.make_config("case_study", [], 0.2, "baseline")
    row = judge.run_trial(Job(0, "rives", 1, cfg, MONTECARLO_RANGES, 0, 0.2, True))
    assert row["status"] == "exception" and row["converged"] is False
    assert row["message"] == "ZeroDivisionError: injected in the rollout"
    assert "ZeroDivisionError" in row["traceback"] and "boom" in row["traceback"]
    assert (row["controller"], row["trial"], row["config"]) == ("rives", 1, "baseline")


# ----------------------------------------------------------------------------- runner
@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A real 0.1 s case-study run (not converged) and the scenario it ran."""
    from experiments.runner import run_scenario
    from simulation.scenario import load_scenario

    s = load_scenario("case_study", ["duration_s=0.1"])
    out = tmp_path_factory.mktemp("short")
    return s, run_scenario(s, "case_study", out, progress=False, figures=False)


def test_run_named_says_what_ran_where_and_exits_1_when_not_converged(tmp_path, capsys):
    from experiments.runner import run_named
    from simulation.scenario import load_scenario

    rc = run_named("case_study", ["duration_s=0.1"], tmp_path, False, False)
    assert rc == 1  # 0.1 s does not converge: exit 1
    out = capsys.readouterr().out.splitlines()
    desc = load_scenario("case_study").description
    assert out[0] == f"case_study: {desc} [with duration_s=0.1]"
    folder = tmp_path / "case_study__duration_s=0.1"
    assert out[-1] == f"outputs             {folder}/"
    m = json.loads((folder / "metrics.json").read_text())
    assert m["status"] == "not_converged" and m["end_time_s"] == pytest.approx(0.1, abs=1e-9)


@pytest.mark.parametrize("status, code", [("converged", 0), ("tracking", 0),
                                          ("target_lost", 1), ("interrupted", 130),
                                          ("terminated", 143)])
def test_run_named_exit_code_of_each_status(short_run, tmp_path, monkeypatch, capsys, status,
                                            code):
    """0 for converged and tracking, 130 / 143 for a stopped run (with where it is kept), 1
    for any other end."""
    import experiments.runner as runner

    _, result = short_run
    fake = dataclasses.replace(result, status=status,
                               metrics={**result.metrics, "status": status})
    monkeypatch.setattr(runner, "run_scenario", lambda *a, **k: fake)
    assert runner.run_named("case_study", [], tmp_path, False, False) == code
    err = capsys.readouterr().err
    kept = f"{status}: the run up to t = {result.end_time_s:.2f} s is kept in {tmp_path}"
    assert (kept in err) is (code > 1)


# ----------------------------------------------------------------------------- calibrate
def test_the_noise_sweep_is_every_trials_views_for_both_methods(kin):
    """noise_sweep: per method and noise level, each error over trials x views, trial t
    seeded seed + 1000 t (the procedure's own views, simulation.calibration), and each
    trial's median-camera relative error of fx, fy, cx, cy."""
    from experiments.calibrate import noise_sweep
    from simulation.calibration import calibration_views
    from simulation.scenario import load_scenario, true_camera

    s = load_scenario("case_study")
    cam = true_camera(s)
    sweep = noise_sweep(s, kin, 3, 2, 40, levels=(0.0, 0.5), progress=False)
    assert list(sweep) == ["lsq", "dlt"]
    for method in ("lsq", "dlt"):
        assert list(sweep[method]) == [0.0, 0.5]
        for noise in (0.0, 0.5):
            acc = sweep[method][noise]
            views = [v for t in (0, 1) for v in calibration_views(s, kin, 3, noise, method,
                                                                   seed=40 + 1000 * t)]
            for k in ("fx_rel", "rotation_deg", "position_mm", "reprojection_px"):
                np.testing.assert_allclose(acc[k], [v.errors(cam)[k] for v in views],
                                           rtol=1e-12, atol=1e-15)
            for k, idx in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
                # trial t's camera: the median over its 3 views' K (entry idx)
                want = [(np.median([v.K[idx] for v in views[3 * t:3 * t + 3]])
                         - getattr(cam, k)) / getattr(cam, k) for t in (0, 1)]
                np.testing.assert_allclose(acc[f"{k}_rel_median_camera"], want, rtol=1e-12,
                                           atol=1e-15)
    # noise-free views of either method recover the camera; 0.5 px does not exactly
    assert max(np.abs(sweep["dlt"][0.0]["fx_rel"])) < 1e-6
    assert max(np.abs(sweep["dlt"][0.5]["fx_rel"])) > 1e-6


def test_sweep_statistics_and_the_error_table_by_hand():
    from experiments.calibrate import error_table, sweep_statistics

    st = sweep_statistics({"lsq": {0.5: {"fx_rel": [1.0, -2.0, 3.0, -4.0]}}})
    # |x| = 1, 2, 3, 4: median 2.5; 90th percentile 3 + 0.7 (4 - 3) = 3.7 (linear)
    assert st == {"lsq": {0.5: {"fx_rel": {"median_abs": 2.5,
                                           "p90_abs": pytest.approx(3.7, abs=1e-12)}}}}

    class _View:
        def __init__(self, e):
            self.e = e

        def errors(self, camera):
            return self.e

    views = [_View({"a": -3.0, "b": 0.5}), _View({"a": 1.0, "b": -0.25}),
             _View({"a": 2.0, "b": 4.0})]
    assert error_table(views, None) == {"a": {"median_abs": 2.0, "max_abs": 3.0},
                                        "b": {"median_abs": 0.5, "max_abs": 4.0}}
