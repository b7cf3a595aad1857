"""Monte Carlo evaluation (experiments.montecarlo): draws, statistics, reproducibility, CLI."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from experiments import montecarlo as mc
from experiments.sampling import MONTECARLO_RANGES
from models.puma560 import JOINT_LIMITS_RAD
from simulation.build import resolve_task
from simulation.scenario import CONTROLLERS, load_scenario
from vision.marks import observe_marks


def test_trial_draws_are_seeded_valid_and_within_the_family(case_study, kin):
    fam = MONTECARLO_RANGES
    a, da = mc.draw_trial_scenario(case_study, fam, 3, 5, kin)
    b, db = mc.draw_trial_scenario(case_study, fam, 3, 5, kin)
    c, _ = mc.draw_trial_scenario(case_study, fam, 3, 6, kin)
    assert a == b and da == db  # same (seed, trial): same task
    assert a.task.desired_q != c.task.desired_q and a.seed != c.seed
    base = np.asarray(case_study.task.desired_q)
    for i in range(8):
        s, _ = mc.draw_trial_scenario(case_study, fam, 0, i, kin)
        qd = np.asarray(s.task.desired_q)
        assert np.all(np.abs(qd - base) <= np.asarray(fam.posture_range_rad) + 1e-12)
        assert np.all(np.abs(s.task.initial_joint_offset) <= fam.displacement_rad)
        assert np.all(qd > JOINT_LIMITS_RAD[:, 0]) and np.all(qd < JOINT_LIMITS_RAD[:, 1])
        task = resolve_task(s, kin)
        for q in (task.q_desired, task.q0):  # both views see all 8 marks
            assert observe_marks(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)[2].all()
        assert s.faults == case_study.faults  # the draw never touches the faults


def test_fault_levels_random_signs_and_lateral_target_speed(case_study, kin):
    cfg = mc.Config("x", case_study, intrinsics_level=0.05, speed_mps=0.02)
    s, _ = mc.draw_trial_scenario(case_study, MONTECARLO_RANGES, 0, 1, kin)
    row = mc.apply_fault_levels(s, cfg, 0, 1, kin)
    assert np.allclose(np.abs(s.faults.intrinsics_error), 0.05)
    v = np.asarray(s.target.velocity_mps)
    assert s.target.motion == "linear" and np.linalg.norm(v) == pytest.approx(0.02)
    z_Cd = kin.X_WC(np.asarray(s.task.desired_q))[:3, 2]
    assert abs(v @ z_Cd) < 1e-12  # in the desired image plane
    assert row["intrinsics_error"] == s.faults.intrinsics_error
    signs = set()
    for i in range(12):
        s, _ = mc.draw_trial_scenario(case_study, MONTECARLO_RANGES, 0, i, kin)
        mc.apply_fault_levels(s, cfg, 0, i, kin)
        signs.add(tuple(np.sign(s.faults.intrinsics_error)))
    assert len(signs) > 3


def test_summary_statistics_by_hand():
    def row(status, converged, true_err, measured, iterations=None, t=None, faults=None):
        return {"controller": "ibvs", "status": status, "converged": converged,
                "final_true_error_px": true_err, "final_error_px": measured,
                "iterations": iterations, "time_to_converge_s": t, "faults": faults or {},
                "wall_time_s": 1.0}

    rows = [
        row("converged", True, 0.1, 0.2, 50, 1.0, {"singular": 0.1}),
        row("not_converged", True, 0.3, 1.4),  # timed out under noise, truly within 1 px
        row("target_lost", False, float("inf"), float("inf"), faults={"few_visible": 0.2,
                                                                      "target_lost": 0.4}),
        row("not_converged", False, 2.0, 2.1),
        row("converged", False, 1.2, 0.9, 70, 1.4),  # measured below, true above
        {"controller": "ibvs", "status": "exception", "converged": False, "wall_time_s": 1.0},
    ]
    st = mc.summarize_rows(rows)
    assert st["trials"] == 6 and st["converged"] == 2 and st["convergence_rate"] == 2 / 6
    # true errors sorted: 0.1, 0.3, 1.2, 2.0, inf, inf (the exception row counts as inf)
    assert st["final_error_px_p50"] == 1.2 and st["final_error_px_p95"] == float("inf")
    assert st["measured_final_error_px_p50"] == 1.4  # 0.2, 0.9, 1.4, 2.1, inf, inf
    assert st["iterations_to_converge_median"] == 50.0 and st["time_to_converge_s_median"] == 1.0
    assert st["failures"] == {"exception": 1, "not_converged": 1, "target_lost": 1,
                              "true_error_above_threshold": 1}
    assert st["uncaught_exceptions"] == 1 and st["nan_count"] == 0
    assert st["fault_flags"] == {"few_visible": 1, "singular": 1, "target_lost": 1}


def test_true_error_is_the_noise_free_projection(case_task, kin):
    assert mc.true_feature_error_px(case_task, kin, case_task.q_desired, 0.0) < 1e-9
    uv, _, vis = observe_marks(case_task.camera, kin.X_WC(case_task.q0), case_task.X_WT0,
                               case_task.p_TM)
    d = np.linalg.norm(uv - case_task.uv_desired, axis=1)
    assert mc.true_feature_error_px(case_task, kin, case_task.q0, 0.0) == pytest.approx(
        np.sqrt(np.mean(d**2)))
    # A run at 1 px noise never measures < 1 px but truly converges (judged at the end).
    judged = mc._judge(case_task, kin, "not_converged", case_task.q_desired, 0.0)
    assert judged["converged"] and judged["final_true_error_px"] < 1e-9
    assert not mc._judge(case_task, kin, "target_lost", case_task.q_desired, 0.0)["converged"]


def test_sweep_parsing():
    assert mc.parse_sweep("faults.pixel_noise_px=0,0.5,1") == ("faults.pixel_noise_px",
                                                               [0, 0.5, 1])
    key, vals = mc.parse_sweep("faults.intrinsics_error=[0.1,0.1,0,0],[0.2,0.2,0,0]")
    assert vals == [[0.1, 0.1, 0, 0], [0.2, 0.2, 0, 0]]
    generic, special = mc.split_special(["faults.intrinsics_error=0.05", "target.speed_mps=0.1",
                                         "faults.intrinsics_error=[0.1,0,0,0]", "seed=3"], "--set")
    assert special == {mc.INTRINSICS_KEY: 0.05, mc.SPEED_KEY: 0.1}
    assert generic == ["faults.intrinsics_error=[0.1,0,0,0]", "seed=3"]


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    rc = mc.main(["--trials", "3", "--duration", "2.0", "--seed", "4", "--out", str(out),
                  "--quiet", *extra])
    rows = list(csv.DictReader((out / "trials.csv").open()))
    return rc, rows, json.loads((out / "summary.json").read_text())


VOLATILE = ("wall_time_s",)


def test_results_do_not_depend_on_the_worker_count(tmp_path):
    rc1, rows1, s1 = _run(tmp_path, "w1", "--workers", "1",
                          "--set", "faults.pixel_noise_px=0.5")
    rc2, rows2, s2 = _run(tmp_path, "w2", "--workers", "2",
                          "--set", "faults.pixel_noise_px=0.5")
    assert rc1 == rc2 == 0 and len(rows1) == 3
    for a, b in zip(rows1, rows2, strict=True):
        assert {k: v for k, v in a.items() if k not in VOLATILE} == \
               {k: v for k, v in b.items() if k not in VOLATILE}
    st = s1["controllers"]["ibvs"]
    for key in ("trials", "convergence_rate", "final_error_px_p50", "final_error_px_p95",
                "iterations_to_converge_median", "nan_count", "uncaught_exceptions",
                "failures"):
        assert key in st and st[key] == s2["controllers"]["ibvs"][key]
    assert st["trials"] == 3 and st["convergence_rate"] == 1.0 and st["nan_count"] == 0
    assert s1["meta"]["status"] == "finished" and s1["meta"]["workers"] == 1
    # The Drake trial is the runner's: re-simulate trial 1 by hand and compare.
    from models.kinematics import PumaKinematics
    from simulation.build import make_law
    from simulation.simulate import simulate_task

    kin = PumaKinematics()
    base = load_scenario("case_study", ["duration_s=2.0", "faults.pixel_noise_px=0.5"])
    s, _ = mc.draw_trial_scenario(base, MONTECARLO_RANGES, 4, 1, kin)
    task = resolve_task(s, kin)
    r = simulate_task(task, make_law(s, task, kin), stop_after_converged_s=0.2, kinematics=kin)
    assert float(rows1[1]["final_error_px"]) == r.metrics["final_feature_error_px"]


def test_sweep_writes_one_config_per_value_and_a_figure(tmp_path):
    rc, rows, s = _run(tmp_path, "sw", "--workers", "1", "--kinematic",
                       "--sweep", "faults.pixel_noise_px=0,2")
    assert rc == 0 and len(rows) == 6
    labels = [c["label"] for c in s["configs"]]
    assert labels == ["faults.pixel_noise_px=0", "faults.pixel_noise_px=2"]
    assert s["controllers"]["ibvs"]["trials"] == 6
    assert (tmp_path / "sw" / "success_vs_faults_pixel_noise_px.png").is_file()
    # Common random numbers: the same trial has the same task at every sweep point.
    by = {(r["config"], r["trial"]): r for r in rows}
    for i in "012":
        assert by[(labels[0], i)]["desired_q"] == by[(labels[1], i)]["desired_q"]



def test_exceptions_in_a_trial_are_counted_not_raised(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("injected")

    monkeypatch.setattr(mc.judge, "_run_kinematic", boom)
    rc, rows, s = _run(tmp_path, "ex", "--workers", "1", "--kinematic")
    assert rc == 0
    assert all(r["status"] == "exception" and "injected" in r["message"] for r in rows)
    assert s["controllers"]["ibvs"]["uncaught_exceptions"] == 3
    assert s["controllers"]["ibvs"]["convergence_rate"] == 0.0


def test_ctrl_c_keeps_the_finished_trials(tmp_path, monkeypatch):
    real = mc.judge.run_trial
    calls = []

    def interrupt_second(job):
        calls.append(job.trial)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(mc.judge, "run_trial", interrupt_second)
    rc, rows, s = _run(tmp_path, "int", "--workers", "1", "--kinematic")
    assert rc == 130
    assert s["meta"]["status"] == "interrupted" and len(rows) == 1
    assert s["controllers"]["ibvs"]["trials"] == 1


def test_all_runs_the_buildable_controllers_and_names_the_other(tmp_path, capsys):
    missing = tmp_path / "none.pt"
    rc, rows, s = _run(tmp_path, "all", "--workers", "1", "--kinematic", "--controller", "all",
                       "--set", f"controller.ann.checkpoint={missing}")
    assert rc == 1  # not all controllers could be evaluated
    assert "controller 'ann' cannot be built" in capsys.readouterr().err
    assert sorted({r["controller"] for r in rows}) == ["ibvs", "ibvs2half", "partitioned", "pbvs",
                                                       "rives"]
    assert "does not exist" in s["controllers"]["ann"]["error"]
    assert s["controllers"]["rives"]["trials"] == 3


def test_a_moving_target_scenario_gets_random_directions_at_its_speed(kin):
    base = load_scenario("case_study", ["target.motion=linear",
                                        "target.velocity_mps=[0.0, 0.02, 0.0]"])
    dirs = []
    for i in range(4):
        s, _ = mc.draw_trial_scenario(base, MONTECARLO_RANGES, 0, i, kin)
        v = np.asarray(s.target.velocity_mps)
        assert np.linalg.norm(v) == pytest.approx(0.02)
        assert abs(v @ kin.X_WC(np.asarray(s.task.desired_q))[:3, 2]) < 1e-12
        dirs.append(v / 0.02)
    assert np.min([a @ b for a in dirs for b in dirs]) < 0.9  # not all the same direction
    static, _ = mc.draw_trial_scenario(load_scenario("case_study"), MONTECARLO_RANGES, 0, 0, kin)
    assert static.target.motion == "static" and static.target.velocity_mps == [0.0, 0.0, 0.0]


# ----------------------------------------------------------------------------- streaming, resume
def _stats(summary: dict) -> dict:
    """The summary's figures without the timings (which differ from run to run)."""
    def strip(st: dict) -> dict:
        return {k: v for k, v in st.items() if k not in mc.VOLATILE_STATS}

    return {"controllers": {c: strip(st) for c, st in summary["controllers"].items()},
            "configs": [{**cfg, "controllers": {c: strip(st)
                                                for c, st in cfg["controllers"].items()}}
                        for cfg in summary["configs"]]}


def _rows(out) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE}
            for r in csv.DictReader((out / "trials.csv").open())]


KILL_ARGS = ["--kinematic", "--trials", "12", "--seed", "5", "--controller", "ibvs",
             "--set", "faults.pixel_noise_px=0.5", "--quiet"]


def test_a_sigkilled_run_resumes_to_the_uninterrupted_summary(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from common.paths import PROJECT_ROOT

    ref = tmp_path / "ref"
    assert mc.main([*KILL_ARGS, "--workers", "1", "--out", str(ref)]) == 0
    killed = tmp_path / "killed"
    stream = killed / mc.STREAM_NAME
    proc = subprocess.Popen([sys.executable, str(PROJECT_ROOT / "run.py"), "montecarlo",
                             *KILL_ARGS, "--workers", "2", "--out", str(killed)],
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        while proc.poll() is None:  # wait for some finished trials, then kill the whole run
            if stream.is_file() and stream.read_text().count("\n") >= 3:
                break
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL  # killed, not finished
    kept = mc.read_stream(stream)
    assert 3 <= len(kept) < 12  # the finished trials survived; the rest is redone
    assert not (killed / "summary.json").exists()
    assert mc.main([*KILL_ARGS, "--workers", "2", "--out", str(killed), "--resume"]) == 0
    a = json.loads((ref / "summary.json").read_text())
    b = json.loads((killed / "summary.json").read_text())
    assert b["meta"]["resumed_trials"] == len(kept)
    assert _stats(a) == _stats(b)
    assert _rows(ref) == _rows(killed)


def test_resume_redoes_only_the_missing_trials_and_drops_a_torn_line(tmp_path, monkeypatch):
    out = tmp_path / "r"
    args = ["--kinematic", "--trials", "4", "--seed", "2", "--workers", "1", "--quiet",
            "--out", str(out)]
    assert mc.main(args) == 0
    full = json.loads((out / "summary.json").read_text())
    lines = (out / mc.STREAM_NAME).read_text().splitlines(keepends=True)
    (out / mc.STREAM_NAME).write_text("".join(lines[:2]) + lines[2][:25])  # a torn write
    ran = []
    real = mc.judge.run_trial

    def counting(job):
        ran.append(job.trial)
        return real(job)

    monkeypatch.setattr(mc.judge, "run_trial", counting)
    assert mc.main([*args, "--resume"]) == 0
    rows = [json.loads(x)["trial"] for x in (out / mc.STREAM_NAME).read_text().splitlines()]
    done = [json.loads(x)["trial"] for x in lines[:2]]
    assert sorted(ran) == sorted(set(range(4)) - set(done))  # only the missing ones
    assert sorted(rows) == [0, 1, 2, 3]
    assert _stats(json.loads((out / "summary.json").read_text())) == _stats(full)


def test_resume_refuses_a_folder_of_another_configuration(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["--kinematic", "--trials", "2", "--workers", "1", "--quiet", "--out", str(out)]
    assert mc.main(args) == 0
    assert mc.main([*args[:2], "3", *args[3:], "--resume"]) == 2
    err = capsys.readouterr().err
    assert "different configuration" in err and "trials_per_config: 2 there, 3 now" in err
    assert mc.main([*args, "--set", "faults.pixel_noise_px=1", "--resume"]) == 2
    assert "overrides" in capsys.readouterr().err
    assert mc.main(["--kinematic", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "holds no Monte Carlo run" in capsys.readouterr().err


def test_a_dead_worker_is_a_recorded_trial(tmp_path, monkeypatch):
    from experiments import parallel

    def fake_run(fn, jobs, **kwargs):  # what the executor reports when a worker process dies
        for i, job in enumerate(jobs):
            yield (parallel.Outcome(i, job, fn(job)) if job.trial != 1 else
                   parallel._died(i, job, "local pool"))

    monkeypatch.setattr(mc.cli.parallel, "run", fake_run)
    rc, rows, s = _run(tmp_path, "dead", "--workers", "1", "--kinematic")
    assert rc == 0 and [r["status"] for r in rows].count("worker_died") == 1
    assert s["controllers"]["ibvs"]["worker_deaths"] == 1
    assert s["controllers"]["ibvs"]["failures"].get("worker_died") == 1


@pytest.mark.xdist_group("ray")
def test_ray_and_local_backends_give_the_same_trials(tmp_path, ray_local):
    rc1, rows1, s1 = _run(tmp_path, "loc", "--workers", "2", "--kinematic", "--controller",
                          "all")
    rc2, rows2, s2 = _run(tmp_path, "ray", "--workers", "2", "--kinematic", "--controller",
                          "all", "--backend", "ray")
    assert rc1 == rc2 == 0 and len(rows1) == 3 * len(CONTROLLERS)  # every law, 3 trials
    assert _stats(s1) == _stats(s2)
    strip = [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows1]
    assert strip == [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows2]
    assert s2["meta"]["backend"] == "ray"


def test_the_printed_table_keeps_its_columns_apart(tmp_path):
    from experiments.report_montecarlo import COLUMNS, format_rows

    st = mc.summarize_rows([{"controller": "ibvs", "status": "converged", "converged": True,
                             "final_true_error_px": 123.456, "final_error_px": 0.5,
                             "iterations": 1234, "time_to_converge_s": 1.0, "faults": {},
                             "wall_time_s": 1.0}])
    head, line = format_rows({"rives": st})[:2]
    import re

    names = re.split(r"\s{2,}", head.strip())
    assert names == ["controller", *[h for h, _, _ in COLUMNS], "failures"]
    ends = [m.end() for m in re.finditer(r"\S+(?: \S+)*", head)][1:-1]
    cells = [m.end() for m in re.finditer(r"\S+", line)][1:len(COLUMNS) + 1]
    assert ends == cells  # each value right-aligned under its header


# ------------------------------------------------------------- --kinematic: faults it models
def _kinematic_trial(monkeypatch, overrides: list[str], trial: int = 2):
    """Run trial `trial` of a --kinematic Monte Carlo configuration as the command does
    (judge.run_trial), recording what the law received each frame: (row, task, obs, q)."""
    cfg = mc.make_config("case_study", overrides, 0.4, "baseline")
    mc.check_kinematic([cfg])  # accepted
    seen = {}
    real = mc.judge._rollout

    def recording(task, law, kin):
        seen["task"], seen["obs"] = task, []
        from simulation.kinematic_loop import rollout

        r = rollout(task, law, kin, on_frame=lambda k, o, c: seen["obs"].append(o))
        seen["q"] = r.q
        assert np.array_equal(real(task, law, kin).q, r.q)  # the same trial as the command's
        return r

    monkeypatch.setattr(mc.judge, "_rollout", recording)
    job = mc.Job(0, "ibvs", trial, cfg, MONTECARLO_RANGES, 3, 0.2, True)
    row = mc.run_trial(job)
    assert row["status"] != "exception", row.get("traceback")
    return row, seen["task"], seen["obs"], seen["q"]


def _exact_uv(task, kin, q) -> np.ndarray:
    """The marks' pixels (N, 2) from posture q, projected by hand (static target)."""
    X_WC = kin.X_WC(q)
    p_WM = task.p_TM @ task.X_WT0[:3, :3].T + task.X_WT0[:3, 3]
    p_CM = (p_WM - X_WC[:3, 3]) @ X_WC[:3, :3]
    c = task.camera
    return np.column_stack([c.fx * p_CM[:, 0] / p_CM[:, 2] + c.cx,
                            c.fy * p_CM[:, 1] / p_CM[:, 2] + c.cy])


@pytest.mark.parametrize("k", [1, 3])
def test_kinematic_trial_latency_delays_the_laws_uv_by_exactly_k_frames(monkeypatch, kin, k):
    row, task, obs, q = _kinematic_trial(monkeypatch, [f"faults.latency_frames={k}"])
    assert len(obs) > 2 * k + 2
    for j, o in enumerate(obs):
        np.testing.assert_allclose(o.uv, _exact_uv(task, kin, q[max(j - k, 0)]), atol=1e-9)
        if j >= k:  # and not by k - 1 or k + 1
            assert np.abs(o.uv - _exact_uv(task, kin, q[j - k + 1])).max() > 1e-6


def test_kinematic_trial_dropout_holds_the_documented_frames(monkeypatch, kin):
    row, task, obs, q = _kinematic_trial(monkeypatch, ["faults.dropout=0.4"])
    dropped = [j for j in range(len(obs))
               if np.random.default_rng([task.seed, j, 1]).random() < 0.4]
    assert 2 <= len(dropped) < len(obs) - 2
    src = 0
    for j, o in enumerate(obs):
        src = src if j in dropped else j
        np.testing.assert_allclose(o.uv, _exact_uv(task, kin, q[src]), atol=1e-9)


@pytest.mark.parametrize("overrides, named", [
    (["faults.torque_limit_scale=0.5"], "faults.torque_limit_scale=0.5 (no dynamics"),
    (["camera.model=rendered"], "camera.model=rendered (no rendered image)"),
    (["camera.model=rendered", "faults.image_blur_px=1"], "faults.image_blur_px=1 (no rendered"),
])
def test_kinematic_refuses_only_what_it_cannot_model_by_name(tmp_path, capsys, overrides,
                                                              named):
    args = [x for o in overrides for x in ("--set", o)]
    assert mc.main(["--kinematic", *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert named in err and "--kinematic" in err and "(baseline)" in err
    assert "latency" not in err and "dropout" not in err
    # The same scenario is accepted with the Drake loop (the refusal is --kinematic's).
    mc.make_config("case_study", overrides, 0.4, "baseline")


def test_every_fault_key_is_modelled_by_the_kinematic_path_or_refused_by_name():
    """A fault key added later must be classified: either in MODELLED_FAULTS (the shared
    sensing path) or named by unmodelled() when set."""
    import dataclasses

    from simulation.kinematic_loop import MODELLED_FAULTS, unmodelled
    from simulation.scenario import FaultParams

    assert unmodelled(FaultParams(), "projected") == []
    for f in dataclasses.fields(FaultParams):
        key = f"faults.{f.name}"
        if key in MODELLED_FAULTS:
            continue
        faults = FaultParams(**{f.name: 0.5})
        named = unmodelled(faults, "projected")
        assert len(named) == 1 and named[0].startswith(f"{key}=0.5 ("), key


def test_sweep_labels_print_the_values_as_typed(tmp_path):
    """sensing.depth=true is a word (YAML would read it as the bool True); numbers, lists and
    words are written back as YAML, the word as the scenario holds it."""
    configs = mc.make_configs(mc.parse_args([
        "--sweep", "sensing.depth=true,desired", "--sweep", "faults.pixel_noise_px=0,0.5",
        "--sweep", "faults.intrinsics_error=[0.05, 0, 0, 0]", "--out", str(tmp_path)]))
    assert [c.label for c in configs] == [
        "sensing.depth=true", "sensing.depth=desired", "faults.pixel_noise_px=0",
        "faults.pixel_noise_px=0.5", "faults.intrinsics_error=[0.05, 0, 0, 0]"]
    assert [c.sweep_value for c in configs[:2]] == ["true", "desired"]
    assert [c.scenario.sensing.depth for c in configs[:2]] == ["true", "desired"]
    assert configs[0].overrides == ["sensing.depth=true"]
    assert configs[4].scenario.faults.intrinsics_error == [0.05, 0.0, 0.0, 0.0]
    assert mc.cli._yaml_value("a: b") == '"a: b"'  # bare text that YAML reads otherwise
    assert mc.cli._yaml_value([True, None, "x"]) == "[true, null, x]"


def test_a_controller_the_scenario_refuses_is_reported_before_any_trial():
    """pbvs never reads the depths: with sensing.depth set, every trial would be refused by
    the scenario's own check; the command names it at the start as not built instead."""
    cfg = mc.make_config("case_study", ["sensing.depth=desired"], 0.4, "baseline")
    errors = mc.check_controllers(["ibvs", "pbvs"], cfg)
    assert list(errors) == ["pbvs"]
    assert "'sensing.depth' has no effect with controller.name: pbvs" in errors["pbvs"]
    assert mc.check_controllers(["pbvs"], mc.make_config("case_study", [], 0.4, "b")) == {}
