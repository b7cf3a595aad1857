"""What the commands print as they go, their progress bars and their timings.

- Printed lines: the first line of each long command is flushed before its work starts (a
  user who pipes `run.py` into `tee` sees it then), and names what runs (controller,
  trials, seed, the output folder); the last names the output folder; errors go to stderr.
  stdout is replaced by an object that records each write and each flush() after it.
- Progress bars (tqdm, drawn on sys.stderr, here a StringIO that is no terminal): the right
  total, unit and name; silent under --quiet / progress=False, drawn otherwise.
- Timings: every reported time is positive, at most the wall time the test measures around
  the call, and at least a sleep the job is made to take where it can be made to sleep.

Written against whole classes of surviving mutants of experiments/ (`flush=None`,
`file=None`, `disable=None`, `total=None`, `unit=None`, `perf_counter() - t0` as `+`;
docs/mutation.md)."""

from __future__ import annotations

import dataclasses
import io
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.paths import PROJECT_ROOT


class _Stop(Exception):
    """Raised by a stand-in where the command would start its work."""


class FlushLog:
    """A stdout that records what was written and how much of it was flushed."""

    def __init__(self):
        self.chunks: list[str] = []
        self.flushed = 0  # chunks written before the last flush()

    def write(self, s: str) -> int:
        self.chunks.append(s)
        return len(s)

    def flush(self) -> None:
        self.flushed = len(self.chunks)

    def isatty(self) -> bool:
        return False

    def flushed_text(self) -> str:
        return "".join(self.chunks[: self.flushed])

    def text(self) -> str:
        return "".join(self.chunks)


    def __enter__(self) -> FlushLog:
        self._saved, sys.stdout = sys.stdout, self
        return self

    def __exit__(self, *exc) -> None:
        sys.stdout = self._saved


@pytest.fixture
def out_log():
    """The FlushLog to run a command in (`with out_log:`: pytest's own capture replaces
    sys.stdout between a test's phases, so it is swapped in inside the test)."""
    return FlushLog()


def _first_line(text: str) -> str:
    return text.splitlines()[0]


def _tiny_train_config(tmp_path: Path) -> Path:
    """scenarios/training/smoke.yaml cut down to 4 teacher tasks of 8 steps, 1-epoch fits."""
    text = (PROJECT_ROOT / "scenarios/training/smoke.yaml").read_text()
    for a, b in (("patterns: 12", "patterns: 4"), ("steps: 60", "steps: 8"),
                 ("hidden: [32, 32]", "hidden: [8]"), ("joint_samples: 2000",
                                                       "joint_samples: 200"),
                 ("  epochs: 3", "  epochs: 1"), ("joint_epochs: 3", "joint_epochs: 1"),
                 ("val_fraction: 0.2", "val_fraction: 0.5"), ("workers: 2", "workers: 1"),
                 ("seed: 0", "seed: 6")):
        assert a in text
        text = text.replace(a, b)
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(text)
    return cfg


# ----------------------------------------------------------------------------- montecarlo
def _montecarlo(monkeypatch, argv, log: FlushLog, sleep_s=0.0):
    """montecarlo.main(argv), its executor wrapped: what stdout had flushed when the trials
    were handed over, the executor's keywords, and a sleep before the trials run."""
    from experiments import parallel
    from experiments.montecarlo import cli as mc_cli

    real = parallel.run
    seen = {}

    def wrapped(fn, jobs, **kw):
        seen.update(flushed=sys.stdout.flushed_text(), kw=kw, n=len(jobs))
        time.sleep(sleep_s)
        yield from real(fn, jobs, **kw)

    monkeypatch.setattr(parallel, "run", wrapped)
    t0 = time.perf_counter()
    with log:
        code = mc_cli.main(argv)
    return code, seen, time.perf_counter() - t0


def test_montecarlo_names_what_runs_first_flushed_and_times_itself(tmp_path, monkeypatch,
                                                                    out_log):
    out = tmp_path / "mc"
    code, seen, wall = _montecarlo(monkeypatch, [
        "--kinematic", "--trials", "3", "--controller", "rives", "--seed", "9",
        "--duration", "0.3", "--workers", "1", "--quiet", "--out", str(out)], out_log,
        sleep_s=0.25)
    assert code in (0, 1)
    first = _first_line(seen["flushed"])  # on the pipe before any trial ran
    assert first.startswith("montecarlo: 3 trials")
    for fact in ("rives", "seed 9", "kinematic loop", f"{out}/", "1 worker(s)"):
        assert fact in first, (fact, first)
    assert seen["n"] == 3
    assert seen["kw"]["unit"] == "trial" and seen["kw"]["progress"] is False
    assert seen["kw"]["desc"] == "montecarlo rives (kinematic)"
    summary = json.loads((out / "summary.json").read_text())
    wall_s = summary["meta"]["wall_time_s"]
    assert 0.25 <= wall_s <= wall
    rows = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    assert len(rows) == 3  # three: their mean is not their median
    for r in rows:
        assert 0 < r["wall_time_s"] <= wall
    assert list(summary["controllers"]) == ["rives"]
    assert summary["controllers"]["rives"]["wall_time_s_mean"] == pytest.approx(
        sum(r["wall_time_s"] for r in rows) / 3)
    lines = out_log.text().splitlines()
    assert lines[-1] == f"wall time {wall_s:.1f} s; outputs in {out}/"
    assert f"status finished, wall {wall_s:.1f} s)" in out_log.text()


def test_montecarlo_draws_its_bar_unless_quiet(tmp_path, monkeypatch, out_log):
    for quiet in (False, True):
        err = io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        code, seen, _ = _montecarlo(monkeypatch, [
            "--kinematic", "--trials", "2", "--duration", "0.2", "--workers", "1",
            "--out", str(tmp_path / f"mc{quiet}"), *(["--quiet"] if quiet else [])], out_log)
        assert code in (0, 1) and seen["kw"]["progress"] is (not quiet)
        bar = err.getvalue()
        if quiet:
            assert "trial/s" not in bar and "s/trial" not in bar and "/2 [" not in bar
        else:
            assert "montecarlo ibvs (kinematic) [in this process]" in bar
            assert "0/2 [" in bar and re.search(r"trial/s|s/trial", bar), bar


def test_montecarlo_notes_go_to_stderr(tmp_path, monkeypatch, out_log, capsys):
    out = tmp_path / "mc"
    argv = ["--kinematic", "--trials", "1", "--duration", "0.2", "--workers", "1", "--quiet",
            "--out", str(out)]
    _montecarlo(monkeypatch, argv, out_log)
    capsys.readouterr()
    _montecarlo(monkeypatch, argv, out_log)  # again, no --resume: the earlier one is replaced
    err = capsys.readouterr().err
    assert f"note: {out / 'trials.jsonl'} of an earlier run is replaced" in err
    assert "note:" not in out_log.text()


# ----------------------------------------------------------------------------- compare
def test_compare_names_what_runs_first_flushed_and_times_its_evaluation(tmp_path, monkeypatch,
                                                                        out_log):
    from experiments import compare

    real = compare.run_jobs
    calls = []

    def wrapped(jobs, workers, desc, progress, fn):
        calls.append((desc, workers, progress, sys.stdout.flushed_text()))
        time.sleep(0.15)
        return real(jobs, workers, desc, progress, fn)

    monkeypatch.setattr(compare, "run_jobs", wrapped)
    out = tmp_path / "c"
    t0 = time.perf_counter()
    with out_log:  # bars on: every batch's but the one-task case study's
        code = compare.main(["--tasks", "1", "--streams", "1", "--steps", "4",
                             "--sweep-tasks", "1", "--scales", "0.5", "1", "--no-drake",
                             "--workers", "1", "--seed", "77", "--out", str(out)])
    wall = time.perf_counter() - t0
    assert code == 0
    assert [(d, w, p) for d, w, p, _ in calls] == [
        ("case study", 1, False), ("held-out tasks (1 streams)", 1, True),
        ("scale 0.5", 1, True), ("mean-gain baseline", 1, True)]
    first = _first_line(calls[0][3])
    ckpt = str(PROJECT_ROOT / "controllers/ann/default.pt")
    for fact in (ckpt, "1 held-out tasks x 1 streams", "seed 77", f"{out}/"):
        assert fact in first, (fact, first)
    metrics = json.loads((out / "compare.json").read_text())
    # the case study, the held-out tasks and scale 0.5 (x1.0 reuses the held-out tasks) are
    # timed; the baseline after them is not
    assert 0.45 <= metrics["evaluation_time_s"] <= wall - 0.15
    assert out_log.text().splitlines()[-1] == f"outputs             {out}/"


# ----------------------------------------------------------------------------- train
def test_train_names_what_runs_first_flushed(tmp_path, monkeypatch, out_log):
    import experiments.training.train as train
    from experiments.training import cli as train_cli

    seen = {}

    def stand_in(cfg, out, **kw):
        seen.update(flushed=sys.stdout.flushed_text(), out=out, kw=kw)
        raise _Stop

    monkeypatch.setattr(train, "train_pipeline", stand_in)
    cfg = _tiny_train_config(tmp_path)
    with out_log, pytest.raises(_Stop):
        train_cli.main(["--config", str(cfg), "--teacher", "ibvs", "--patterns", "3",
                        "--seed", "5", "--out", str(tmp_path / "t")])
    first = _first_line(seen["flushed"])
    for fact in ("teacher ibvs", "3 tasks x 8 steps", "seed 5", "1 worker(s)",
                 f"{tmp_path / 't'}/"):
        assert fact in first, (fact, first)
    assert seen["kw"] == {"progress": True}


def test_train_times_its_stages(tmp_path, monkeypatch):
    """generation (the states), labels and fits each take at least the sleep put in them,
    their sum at most the total, the total at most the wall time around the pipeline."""
    import experiments.training.train as train
    from experiments.training import shards
    from experiments.training.train import load_train_config

    real_sharded, real_jobs = shards.run_sharded, train.run_jobs

    def sharded(*a, **k):
        time.sleep(1.0)  # longer than the fits: a label time that included it would show
        return real_sharded(*a, **k)

    def jobs(*a, **k):
        time.sleep(0.2)
        return real_jobs(*a, **k)

    monkeypatch.setattr(shards, "run_sharded", sharded)
    monkeypatch.setattr(train, "run_jobs", jobs)
    cfg = load_train_config(_tiny_train_config(tmp_path))
    t0 = time.perf_counter()
    s = train.train_pipeline(cfg, tmp_path / "t", workers=1, progress=False)
    wall = time.perf_counter() - t0
    assert 1.0 <= s["generation_time_s"] and 0.2 <= s["train_time_s"]
    assert s["pipeline_time_s"] == pytest.approx(s["generation_time_s"] + s["train_time_s"])
    assert s["pipeline_time_s"] <= s["total_time_s"] <= wall
    assert 0 < s["cpu_time_s"]
    from controllers.ann.checkpoint import load_checkpoint

    prov = load_checkpoint(s["checkpoint"])[1]["provenance"]
    assert prov["generation_time_s"] == s["generation_time_s"]
    assert prov["train_time_s"] == s["train_time_s"]
    assert 0 < prov["label_time_s"] <= s["train_time_s"] - 0.2
    # the labels stage is between the states and the fits, neither's sleep in it (the
    # labels of 4 tiny rollouts take well under the states' 1 s sleep)
    assert s["generation_time_s"] + prov["label_time_s"] <= s["total_time_s"] - 0.2
    assert prov["label_time_s"] < s["generation_time_s"]


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_names_what_runs_first_flushed_and_times_itself(tmp_path, monkeypatch,
                                                                  out_log):
    from experiments import calibrate

    real = calibrate.noise_sweep
    seen = {}

    def wrapped(s, kin, poses, trials, seed, levels, progress):
        seen.update(flushed=sys.stdout.flushed_text(), progress=progress)
        time.sleep(0.3)  # two levels only: the scenario's noise and the smallest
        return real(s, kin, poses, trials, seed, (min(levels), s.calibration.noise_px),
                    progress)

    monkeypatch.setattr(calibrate, "noise_sweep", wrapped)
    out = tmp_path / "cal"
    t0 = time.perf_counter()
    with out_log:
        code = calibrate.main(["--poses", "4", "--trials", "1", "--quiet", "--out", str(out)])
    assert code == 0
    wall = time.perf_counter() - t0
    assert _first_line(seen["flushed"]) == f"calibrate: case_study -> {out}/"
    assert seen["progress"] is False
    lines = out_log.text().splitlines()
    (timing,) = [ln for ln in lines if ln.startswith("wall time")]
    shown = float(re.fullmatch(r"wall time  (\d+\.\d) s", timing).group(1))
    assert 0.3 - 0.05 <= shown <= wall + 0.05
    assert lines[-1] == f"outputs    {out}/"


@pytest.mark.parametrize("progress", [True, False])
def test_the_calibration_sweeps_bar_counts_methods_x_levels_x_trials(progress, monkeypatch,
                                                                     kin):
    from experiments.calibrate import noise_sweep
    from simulation.scenario import load_scenario

    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    noise_sweep(load_scenario("case_study"), kin, 3, 2, 0, (0.0, 0.5), progress=progress)
    bar = err.getvalue()
    if progress:  # 2 methods x 2 levels x 2 trials
        assert "0/8 [" in bar and re.search(r"calib/s|s/calib", bar), bar
    else:
        assert bar == ""


# ----------------------------------------------------------------------------- versus, a run
def test_versus_names_what_runs_first_flushed(tmp_path, monkeypatch, out_log):
    import experiments.runner as runner
    from experiments import versus

    seen = {}

    def stand_in(s, title, out_dir, meshcat=None, progress=True):
        seen.update(flushed=sys.stdout.flushed_text(), progress=progress, out=out_dir)
        raise _Stop

    monkeypatch.setattr(runner, "run_scenario", stand_in)
    with out_log, pytest.raises(_Stop):
        versus.main(["--controllers", "pbvs,ibvs", "--out", str(tmp_path / "v"), "--quiet"])
    assert _first_line(seen["flushed"]) == f"versus: pbvs, ibvs on case_study -> {tmp_path}/v/"
    assert seen["progress"] is False and seen["out"] == tmp_path / "v" / "pbvs"


def test_versus_times_its_runs(tmp_path, monkeypatch, out_log):
    from experiments import versus

    def stand_in(controllers, scenario, out_dir, overrides, progress):
        time.sleep(0.3)
        return {"text": "the table", "rows": [{"status": "converged"}] * 2,
                "status": "finished"}

    monkeypatch.setattr(versus, "run_versus", stand_in)
    t0 = time.perf_counter()
    with out_log:
        code = versus.main(["--controllers", "ibvs,rives", "--out", str(tmp_path / "v")])
    assert code == 0
    wall = time.perf_counter() - t0
    lines = out_log.text().splitlines()
    shown = float(re.fullmatch(r"wall time  (\d+\.\d) s for 2 runs", lines[1]).group(1))
    assert 0.3 - 0.05 <= shown <= wall + 0.05
    assert lines[0] == "the table" and lines[-1].startswith(f"outputs    {tmp_path}/v/")


def test_a_scenario_run_names_itself_first_flushed(tmp_path, monkeypatch, out_log):
    import experiments.runner as runner

    seen = {}

    def stand_in(s, title, out_dir, meshcat=None, progress=True):
        seen.update(flushed=sys.stdout.flushed_text(), out=out_dir)
        raise _Stop

    monkeypatch.setattr(runner, "run_scenario", stand_in)
    with out_log, pytest.raises(_Stop):
        runner.run_named("rives", ["seed=3"], tmp_path, use_meshcat=False, serve=False)
    first = _first_line(seen["flushed"])
    assert first.startswith("rives: ") and first.endswith(" [with seed=3]")
    assert seen["out"] == tmp_path / "rives__seed=3"


# ----------------------------------------------------------------------------- the executor
@pytest.mark.parametrize("workers", [1, 2])
def test_a_jobs_wall_time_is_at_least_its_work_and_at_most_the_runs(workers):
    from experiments import parallel

    jobs = [parallel.ProbeJob(i, seconds=0.2) for i in range(2)]
    jobs.append(parallel.ProbeJob(2, fail="raise"))
    t0 = time.perf_counter()
    outs = parallel.run_ordered(parallel.probe, jobs, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    for o in outs[:2]:
        assert o.ok and 0.2 <= o.wall_time_s <= wall
    assert not outs[2].ok and 0 < outs[2].wall_time_s <= wall


def test_the_executors_bar_counts_jobs_and_failures_unless_silenced(monkeypatch):
    from experiments import parallel

    # the failure first, then two jobs slower than tqdm's 0.1 s between draws
    jobs = [parallel.ProbeJob(0, fail="raise"), parallel.ProbeJob(1, seconds=0.15),
            parallel.ProbeJob(2, seconds=0.15)]
    for progress in (True, False):
        err = io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        parallel.run_ordered(parallel.probe, jobs, workers=1, progress=progress,
                             desc="probes", unit="probe")
        bar = err.getvalue()
        if progress:
            assert "probes [in this process]" in bar and "/3 [" in bar
            assert re.search(r"probe/s|s/probe", bar) and "failed=1" in bar, bar
        else:
            assert bar == ""


def test_state_shards_bar_names_the_reused_shards(tmp_path, monkeypatch):
    from experiments import parallel
    from experiments.training import shards

    seen = []
    real = parallel.run

    def wrapped(fn, jobs, **kw):
        seen.append(kw)
        yield from real(fn, jobs, **kw)

    monkeypatch.setattr(parallel, "run", wrapped)
    jobs = [_ShardJob(i) for i in range(3)]
    shards.run_sharded(_probe_arrays, jobs[:2], tmp_path, 1, "probes", progress=False)
    shards.run_sharded(_probe_arrays, jobs, tmp_path, 1, "probes", progress=True)
    assert [(k["desc"], k["unit"], k["progress"]) for k in seen] == [
        ("probes, 0 shards reused", "task", False), ("probes, 2 shards reused", "task", True)]


@dataclasses.dataclass(frozen=True)
class _ShardJob:
    """What a state shard is named by: a stream and an index."""

    index: int
    stream: int = 0


def _probe_arrays(job) -> dict:
    """A state job's result shape: named arrays."""
    return {"x": np.full(2, float(job.index))}


# ----------------------------------------------------------------------------- errors
def _bad_train_config(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("teacher: ibvs\npatterns: 0\n")
    return str(p)


@pytest.mark.parametrize("command,argv,says", [
    ("compare", ["--scales", "0.5", "0.5004"], "error: --scales [0.5, 0.5004]: scales must"),
    ("compare", ["--checkpoint", "{tmp}/none.pt"], "error: "),
    ("montecarlo", ["--trials", "100000", "--controller", "all"],
     "more than the 200000 a run may hold"),
    ("montecarlo", ["--set", "faults.intrinsics_error=0.7"], "error: --set "),
    ("montecarlo", ["--kinematic", "--set", "camera.model=rendered"], "error: --kinematic: "),
    ("versus", ["--controllers", "ibvs,nope"], "error: --controllers: unknown ['nope']"),
    ("train", ["--config", "{bad_train}"], "error: "),
    ("calibrate", ["--set", "calibration.poses=0"], "error: --set "),
])
def test_errors_go_to_stderr_with_exit_2(command, argv, says, tmp_path, capsys):
    import importlib

    mod = importlib.import_module({"compare": "experiments.compare",
                                   "montecarlo": "experiments.montecarlo.cli",
                                   "versus": "experiments.versus",
                                   "train": "experiments.training.cli",
                                   "calibrate": "experiments.calibrate"}[command])
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{bad_train}",
                                                      _bad_train_config(tmp_path))
            if "{" in a else a for a in argv]
    assert mod.main([*argv, "--out", str(tmp_path / "o")]) == 2
    out, err = capsys.readouterr()
    assert says in err, err
    assert "error:" not in out


def test_report_depth_usage_and_a_missing_folder_go_to_stderr(tmp_path, capsys):
    from experiments import report_depth

    assert report_depth.main([str(tmp_path / "x.png")]) == 2
    out, err = capsys.readouterr()
    assert err.startswith("usage: python -m experiments.report_depth") and out == ""
    assert report_depth.main([str(tmp_path / "x.png"), str(tmp_path / "none")]) == 2
    out, err = capsys.readouterr()
    assert f"error: {tmp_path / 'none'}/trials.jsonl does not exist" in err and out == ""


@pytest.mark.parametrize("progress", [True, False])
def test_the_fits_bar_counts_every_networks_epochs(progress, tmp_path, monkeypatch):
    """The driver's bar over the fit workers' epoch files: total the sum of the epochs,
    polled until the last epoch is in."""
    from types import SimpleNamespace

    from experiments.training.fit import write_progress
    from experiments.training.train import epoch_bar

    fits = [SimpleNamespace(name=n, epochs=e, progress_path=str(tmp_path / n))
            for n, e in (("joint", 3), ("image", 2))]
    for f in fits:
        write_progress(f.progress_path, 0, f.epochs)
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with epoch_bar(fits, progress) as bar:
        write_progress(fits[0].progress_path, 3, 3)
        write_progress(fits[1].progress_path, 1, 2)
        time.sleep(1.2)  # the bar polls twice a second: three polls see the same count
        assert bar.n == (4 if progress else 0)  # a disabled bar counts nothing
    text = err.getvalue()
    if progress:
        assert "fit 2 gain networks (joint, image)" in text and "4/5 [" in text
        assert re.search(r"epoch/s|s/epoch", text), text
    else:
        assert text == ""


@pytest.mark.parametrize("progress", [True, False])
def test_a_scenario_run_hands_its_progress_flag_and_name_to_the_simulator(progress, tmp_path,
                                                                           monkeypatch):
    import experiments.runner as runner
    from simulation.scenario import load_scenario

    seen = {}

    def stand_in(task, law, **kw):
        seen.update(kw)
        raise _Stop

    monkeypatch.setattr(runner, "simulate_task", stand_in)
    with pytest.raises(_Stop):
        runner.run_scenario(load_scenario("case_study"), "the label", tmp_path / "r",
                            progress=progress)
    assert seen["progress"] is progress and seen["desc"] == "the label"
