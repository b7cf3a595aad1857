"""Every command-line flag of every command reaches what it controls.

Each assertion reads the effect where the command leaves it (the output files, the resolved
scenario.yaml, the trial rows, the pool the executor starts), not what argparse parsed. The
runs are small (kinematic trials, the smoke training config, 3 held-out tasks). The flags
whose effect is a refusal are in tests/test_bad_input.py; SIGINT/SIGTERM in
tests/test_signals.py; --address joining a cluster in
tests/test_parallel.py::test_a_token_head_is_joined_with_its_token_and_refuses_a_driver_without.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import torch

import run
from common.paths import PROJECT_ROOT
from experiments import parallel
from simulation.scenario import load_scenario

RAY = pytest.mark.xdist_group("ray")


def _rows(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]


@pytest.fixture
def pools(monkeypatch):
    """The sizes of the local pools the executor runs jobs on."""
    sizes = []
    real = parallel._shared_pool

    def spy(workers):
        sizes.append(workers)
        return real(workers)

    monkeypatch.setattr(parallel, "_shared_pool", spy)
    return sizes


# ----------------------------------------------------------------------------- run.py SCENARIO
def test_run_scenario_out_set_and_no_meshcat(tmp_path, capsys):
    rc = run.main(["rives", "--no-meshcat", "--out", str(tmp_path), "--set", "duration_s=0.3",
                   "--set", "converge_px=2"])
    assert rc == 1  # 0.3 s is too short to converge
    folder = tmp_path / "rives__duration_s=0.3__converge_px=2"  # --out, named by the --set
    resolved = load_scenario(str(folder / "scenario.yaml"))
    assert resolved == load_scenario("rives", ["duration_s=0.3", "converge_px=2"])
    assert resolved.controller.name == "rives"  # the positional scenario
    m = json.loads((folder / "metrics.json").read_text())
    assert m["controller"] == "rives" and m["end_time_s"] == pytest.approx(0.3, abs=1e-9)
    assert not (folder / "meshcat.html").exists()  # --no-meshcat: no Meshcat, no recording
    assert "Meshcat live view" not in capsys.readouterr().out


def test_run_meshcat_host_reaches_the_live_view(tmp_path, capsys):
    rc = run.main(["case_study", "--meshcat-host", "127.0.0.1", "--out", str(tmp_path),
                   "--set", "duration_s=0.2"])
    assert rc == 1
    out = capsys.readouterr().out
    url = next(w for w in out.split() if w.startswith("http://"))
    assert url.startswith("http://127.0.0.1:")  # the view listens where --meshcat-host says
    assert (tmp_path / "case_study__duration_s=0.2" / "meshcat.html").stat().st_size > 100_000


def test_run_list_names_every_scenario_and_command(capsys):
    from simulation.scenario import scenario_names

    assert run.main(["--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = {line.split()[0] for line in lines if line.startswith("  ")}
    assert names == set(scenario_names()) | set(run.COMMANDS)


def test_run_serve_keeps_the_page_open_until_ctrl_c(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "run.py", "case_study", "--serve", "--out",
                             str(tmp_path), "--set", "duration_s=2.0"], cwd=PROJECT_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env, start_new_session=True)
    try:
        line = ""
        t_end = time.monotonic() + 300
        while not line.startswith("Serving"):
            line = proc.stdout.readline()
            assert line and time.monotonic() < t_end, "no 'Serving' line"
        port = int(line.split()[1].rsplit(":", 1)[1])
        time.sleep(1.0)
        assert proc.poll() is None  # still serving after the run ended
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(120) == 0  # the run converged; Ctrl-C only ends the serving
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


# ----------------------------------------------------------------------------- montecarlo
def test_montecarlo_flags_reach_the_trials(tmp_path, capsys, pools):
    out = tmp_path / "a"
    rc = run.main(["montecarlo", "--kinematic", "--controller", "rives", "--trials", "2",
                   "--seed", "5", "--scenario", "large_rotation",
                   "--set", "faults.pixel_noise_px=0.1", "--sweep", "controller.rives.gain=1,2",
                   "--duration", "0.4", "--stop-after", "0.05", "--workers", "2",
                   "--no-meshcat", "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    rows = _rows(out)
    assert {(r["config"], r["controller"], r["trial"]) for r in rows} == {
        (f"controller.rives.gain={g}", "rives", i) for g in (1, 2) for i in (0, 1)}
    assert all(r["end_time_s"] <= 0.4 + 1e-9 for r in rows)  # --duration
    assert pools == [2]  # --workers 2: a pool of 2 processes
    assert "montecarlo rives (kinematic) [2 processes]" in err  # progress shown (no --quiet)
    configs = json.loads((out / "run.json").read_text())["fingerprint"]["configs"]
    for c, gain in zip(configs, (1.0, 2.0), strict=True):
        base = load_scenario("large_rotation", ["faults.pixel_noise_px=0.1",
                                                f"controller.rives.gain={gain}",
                                                "duration_s=0.4"])
        assert c["scenario"]["task"] == json.loads(json.dumps(base.task.__dict__))
        assert c["scenario"]["faults"]["pixel_noise_px"] == 0.1  # --set
        assert c["scenario"]["controller"]["rives"]["gain"] == gain  # --sweep
    assert json.loads((out / "summary.json").read_text())["meta"]["stop_after_converged_s"] \
        == 0.05


def _small_mc(out: Path, *extra: str) -> list[str]:
    return ["montecarlo", "--kinematic", "--trials", "2", "--duration", "0.2", "--quiet",
            "--out", str(out), *extra]


def test_montecarlo_seed_workers_quiet_and_resume(tmp_path, capsys, pools, monkeypatch):
    assert run.main(_small_mc(tmp_path / "s5", "--seed", "5", "--workers", "1")) == 0
    assert run.main(_small_mc(tmp_path / "s6", "--seed", "6", "--workers", "1")) == 0
    assert pools == []  # --workers 1: in this process, no pool
    assert "montecarlo ibvs" not in capsys.readouterr().err  # --quiet: no progress bar
    s5, s6 = _rows(tmp_path / "s5"), _rows(tmp_path / "s6")
    assert [r["desired_q"] for r in s5] != [r["desired_q"] for r in s6]  # --seed draws
    # --resume on the finished folder: no trial runs again, the rows are the same.
    import experiments.montecarlo as mc

    calls = []
    monkeypatch.setattr(mc.judge, "run_trial", lambda job: calls.append(job))
    assert run.main(_small_mc(tmp_path / "s5", "--seed", "5", "--workers", "1",
                              "--resume")) == 0
    assert calls == [] and _rows(tmp_path / "s5") == s5
    summary = json.loads((tmp_path / "s5" / "summary.json").read_text())
    assert summary["meta"]["resumed_trials"] == 2


def test_montecarlo_address_needs_ray(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        run.main(_small_mc(tmp_path, "--address", "127.0.0.1:1"))
    assert e.value.code == 2
    assert "--address '127.0.0.1:1' joins a Ray cluster: it needs --backend ray" in \
        capsys.readouterr().err


@RAY
def test_montecarlo_backend_ray_gives_the_local_rows(tmp_path, ray_local):
    assert run.main(_small_mc(tmp_path / "local", "--workers", "1")) == 0
    assert run.main(_small_mc(tmp_path / "ray", "--backend", "ray", "--workers", "1")) == 0
    summary = json.loads((tmp_path / "ray" / "summary.json").read_text())
    assert summary["meta"]["backend"] == "ray"

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]

    assert strip(_rows(tmp_path / "ray")) == strip(_rows(tmp_path / "local"))


# ----------------------------------------------------------------------------- versus
def test_versus_flags(tmp_path):
    rc = run.main(["versus", "--controllers", "rives", "--scenario", "large_rotation",
                   "--duration", "0.3", "--set", "converge_px=2", "--no-meshcat", "--quiet",
                   "--out", str(tmp_path)])
    assert rc == 1
    table = json.loads((tmp_path / "versus.json").read_text())
    assert [r["controller"] for r in table["rows"]] == ["rives"]
    assert table["converge_px"] == 2.0 and table["scenario"] == "large_rotation"
    resolved = load_scenario(str(tmp_path / "rives" / "scenario.yaml"))
    assert resolved == load_scenario("large_rotation", ["converge_px=2", "duration_s=0.3",
                                                        "controller.name=rives"])
    assert not (tmp_path / "ibvs").exists()


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_flags(tmp_path):
    from experiments.calibrate import calibration_views, intrinsics_from_views
    from models.kinematics import PumaKinematics
    from simulation.scenario import true_camera

    assert run.main(["calibrate", "--scenario", "case_study", "--poses", "4", "--noise", "1.0",
                     "--method", "dlt", "--seed", "3", "--trials", "2",
                     "--set", "calibration.rig_distance_m=0.6", "--quiet", "--no-meshcat",
                     "--out", str(tmp_path)]) == 0
    c = json.loads((tmp_path / "calibration.json").read_text())
    assert len(c["views"]) == 4 and (c["noise_px"], c["method"], c["seed"]) == (1.0, "dlt", 3)
    assert c["trials_per_level"] == 2
    # The calibrated camera is the one of exactly that scenario (flags and --set applied).
    s = load_scenario("case_study", ["calibration.rig_distance_m=0.6", "calibration.poses=4",
                                     "calibration.noise_px=1.0", "calibration.method=dlt",
                                     "seed=3"])
    cal = intrinsics_from_views(calibration_views(s, PumaKinematics()), true_camera(s))
    for k, v in c["calibrated_camera"].items():
        assert v == pytest.approx(getattr(cal, k), rel=1e-9)
    other = load_scenario("case_study", ["calibration.poses=4", "calibration.noise_px=1.0",
                                         "calibration.method=dlt", "seed=3"])
    cal2 = intrinsics_from_views(calibration_views(other, PumaKinematics()), true_camera(other))
    assert cal2.fx != pytest.approx(c["calibrated_camera"]["fx"], rel=1e-9)  # --set mattered


# ----------------------------------------------------------------------------- train, compare
def test_train_flags(tmp_path, pools):
    out, dest = tmp_path / "t", tmp_path / "inst" / "net.pt"
    dest.parent.mkdir()
    rc = run.main(["train", "--config", "scenarios/training/smoke.yaml", "--teacher", "ibvs",
                   "--patterns", "4", "--epochs", "2", "--workers", "1", "--seed", "3",
                   "--backend", "local", "--out", str(out), "--install", str(dest), "--quiet"])
    assert rc == 0
    assert pools == []  # --workers 1 (the config says 2)
    s = json.loads((out / "train.json").read_text())
    assert s["teacher"] == "ibvs" and s["tasks"] == 4  # --teacher, --patterns
    assert len(list((out / "shards").rglob("*.npz"))) == 4  # one shard per teacher task
    ck = torch.load(out / "ann.pt", weights_only=True)
    cfg = ck["provenance"]["config"]
    assert (cfg["seed"], cfg["patterns"], cfg["networks"]["epochs"]) == (3, 4, 2)
    assert ck["teacher"] == "ibvs"
    assert dest.read_bytes() == (out / "ann.pt").read_bytes()  # --install


def test_train_backend_reaches_the_executor(capsys):
    assert run.main(["train", "--backend", "local", "--address", "127.0.0.1:1"]) == 2
    assert "needs --backend ray" in capsys.readouterr().err


def test_compare_flags(tmp_path, pools):
    rc = run.main(["compare", "--checkpoint", "controllers/ann/default.pt", "--tasks", "3",
                   "--sweep-tasks", "2", "--scales", "1.0", "2.0", "--steps", "60",
                   "--no-drake", "--ranges", "checkpoint", "--seed", "7", "--workers", "1",
                   "--quiet", "--out", str(tmp_path)])
    assert rc == 0
    assert pools == []
    c = json.loads((tmp_path / "compare.json").read_text())
    assert c["teacher"] == "rives" and c["checkpoint"] == "controllers/ann/default.pt"
    assert c["tasks"] == 3 * 3 and [st["tasks"] for st in c["streams"]] == [3, 3, 3]
    assert {k: v["tasks"] for k, v in c["displacement_sweep"].items()} \
        == {"1.0": 2, "2.0": 2}
    # --steps 60: the case study stops before RIVES reaches 1 px (at iteration 82, README).
    assert c["case_study"]["teacher_convergence_rate"] == 0.0
    assert c["drake_case_study"] == {}  # --no-drake
    ck = torch.load(PROJECT_ROOT / "controllers/ann/default.pt", weights_only=True)
    assert c["evaluation_ranges"] == ck["provenance"]["config"]["ranges"]  # --ranges checkpoint
    assert c["evaluation_seed"] == 7
