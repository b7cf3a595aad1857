"""Bad input gets a clear error naming the bad thing and where it came from; nothing is lost.

Scenario files and --set overrides (ScenarioError, exit code 2 through run.py), neural-servo
checkpoints (CheckpointError through the controller registry), NaN/inf on the input ports of
every LeafSystem of the loop (NonFiniteInputError naming system and port), and runs that end
in an exception or Ctrl-C (metrics.json says how, the finished files stay intact).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from references import STATE_AT_ZERO, chain_at

import run
from common.io import atomic_write_text
from controllers.ann.checkpoint import CheckpointError, save_checkpoint
from controllers.ann.network import GainNetworks
from controllers.ibvs import IbvsLaw
from diagrams.epipolar_estimator import EpipolarEstimator
from diagrams.feature_projector import CameraFeatureProjector
from diagrams.ports import NonFiniteInputError
from diagrams.servo_controller import VisualServoController
from simulation.build import make_law, resolve_task
from simulation.scenario import ScenarioError, load_scenario


# ----------------------------------------------------------------------------- scenario files
def write(tmp_path, text: str, name: str = "bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key, what", [
    ("camera:\n  fxx: 800\n", "camera.fxx", "unknown key"),
    ("task:\n  desired: [0, 0, 0, 0, 0, 0]\n", "task.desired", "unknown key"),
    ("camera:\n  fx: abc\n", "camera.fx", "must be a number"),
    ("camera:\n  width: 2.5\n", "camera.width", "must be an integer"),
    ("task:\n  desired_q: 3\n", "task.desired_q", "must be a list"),
    ("camera: [1, 2]\n", "camera", "must be a mapping"),
    ("camera:\n  rate_hz: -5\n", "camera.rate_hz", "must be in (0, 1000] Hz"),
    ("camera:\n  fx: 0\n", "camera.fx", "positive focal length"),
    ("camera:\n  fy: .nan\n", "camera.fy", "positive focal length"),
    ("faults:\n  dropout: 1.5\n", "faults.dropout", "must be in [0, 1)"),
    ("faults:\n  intrinsics_error: [0.1, 0.1]\n", "faults.intrinsics_error", "4 fractions"),
    ("target:\n  size_m: [0.1, -0.1, 0.1]\n", "target.size_m", "positive edge lengths"),
    ("task:\n  desired_q: [0, 9, 0, 0, 0, 0]\n", "task.desired_q", "joint limits"),
    ("calibration:\n  method: magic\n", "calibration.method", "lsq or dlt"),
])
def test_scenario_file_errors_name_key_and_file(tmp_path, text, key, what):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(str(p))
    msg = str(e.value)
    assert str(p) in msg and f"'{key}'" in msg and what in msg


@pytest.mark.parametrize("text, what", [
    ("", "is empty"),
    ("  \n\n", "is empty"),
    ("- 1\n- 2\n", "top level must be a mapping"),
    ("camera:\n  fx: [1\n", "is not valid YAML"),
])
def test_empty_or_malformed_files(tmp_path, text, what):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError, match="is empty|mapping|not valid YAML") as e:
        load_scenario(str(p))
    assert str(p) in str(e.value) and what in str(e.value)


def test_missing_file_and_unknown_name():
    with pytest.raises(ScenarioError, match=r"scenario file /nonexistent/x\.yaml does not exist"):
        load_scenario("/nonexistent/x.yaml")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'no_such'.*case_study"):
        load_scenario("no_such")


@pytest.mark.parametrize("item, what", [
    ("camera.fx=abc", "key 'camera.fx' must be a number"),
    ("camera.fx=[1,", "does not parse"),
    ("camera.fx", "expected key=value"),
    ("camera.fxx=1", "unknown key 'camera.fxx'"),
    ("camera.fx.y=1", "'camera.fx' has no sub-keys"),
    ("camera=3", "key 'camera' must be a mapping"),
    ("seed=1.5", "key 'seed' must be an integer"),
    ("faults.intrinsics_error=0.05", "must be a list"),
    ("duration_s=-1", "'duration_s' must be > 0"),
    ("torque_control.kd=-1", "'torque_control.kp/kd' must be positive"),
])
def test_set_overrides_that_do_not_parse_name_the_set(item, what):
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", [item])
    assert f"--set {item!r}" in str(e.value) and what in str(e.value)


def test_an_override_that_breaks_another_keys_check_is_named(tmp_path):
    # camera.width=1 is valid alone but puts the file's camera.cx (320 px) outside the image.
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", ["camera.width=1", "seed=3"])
    msg = str(e.value)
    assert "--set 'camera.width=1'" in msg and "--set 'seed=3'" in msg
    assert "'camera.cx' must lie in the image" in msg and "case_study.yaml" in msg
    # A file that is bad on its own is still reported as the file's fault, with no --set.
    with pytest.raises(ScenarioError) as e:
        load_scenario(str(write(tmp_path, "camera:\n  cx: 5000\n")), ["seed=3"])
    assert "--set" not in str(e.value) and "'camera.cx' must lie in the image" in str(e.value)


def test_run_py_returns_2_and_prints_the_error(capsys, tmp_path):
    assert run.main(["--no-meshcat", "--out", str(tmp_path), "--set", "camera.fx=abc"]) == 2
    err = capsys.readouterr().err
    assert "error: --set 'camera.fx=abc': key 'camera.fx' must be a number" in err
    assert run.main(["--no-meshcat", str(write(tmp_path, "camera:\n  fx: 0\n"))]) == 2
    assert "'camera.fx' must be a positive focal length" in capsys.readouterr().err
    assert not any(tmp_path.glob("*/metrics.json"))  # nothing was run


def test_montecarlo_and_calibrate_cli_errors_exit_2(capsys, tmp_path):
    out = str(tmp_path / "mc")
    assert run.main(["montecarlo", "--out", out, "--sweep", "faults.pixel_noise_px=[1,"]) == 2
    assert "--sweep" in capsys.readouterr().err
    assert run.main(["montecarlo", "--out", out, "--set", "target.speed_mps=fast"]) == 2
    assert "'target.speed_mps' must be a number" in capsys.readouterr().err
    assert run.main(["montecarlo", "--out", out, "--sweep", "camera.fx=0"]) == 2
    assert "'camera.fx' must be a positive focal length" in capsys.readouterr().err
    assert run.main(["calibrate", "--out", out, "--set", "calibration.poses=0"]) == 2
    assert "'calibration.poses' must be in [1, 100]" in capsys.readouterr().err
    assert not (tmp_path / "mc").exists()


# ----------------------------------------------------------------------------- checkpoints
def _checkpoint(path, num_points: int = 8, version: int | None = None):
    n = num_points
    model = GainNetworks({"joint": {"n_in": 10, "rows": 6, "cols": 6, "hidden": [4]},
                          "image": {"n_in": 4 * n, "rows": 6, "cols": 2 * n, "hidden": [4]}})
    meta = {"num_points": num_points, "teacher": "ibvs", "period_s": 0.02,
            "provenance": {"test": True}}
    save_checkpoint(path, model, meta)
    if version is not None:
        d = torch.load(path, weights_only=True)
        d["format_version"] = version
        torch.save(d, path)
    return path


def _ann_law(path, kin):
    s = load_scenario("case_study", ["controller.name=ann", f"controller.ann.checkpoint={path}"])
    return make_law(s, resolve_task(s, kin), kin)


def test_a_valid_checkpoint_builds(tmp_path, kin):
    law = _ann_law(_checkpoint(tmp_path / "ok.pt"), kin)
    assert law.name == "ann"


def test_checkpoint_errors_name_the_file(tmp_path, kin):
    missing = tmp_path / "missing.pt"
    with pytest.raises(CheckpointError, match=f"checkpoint {missing} does not exist"):
        _ann_law(missing, kin)
    good = _checkpoint(tmp_path / "good.pt").read_bytes()
    cut = tmp_path / "truncated.pt"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match=f"checkpoint {cut} cannot be read"):
        _ann_law(cut, kin)
    old = _checkpoint(tmp_path / "old.pt", version=99)
    with pytest.raises(CheckpointError, match=f"checkpoint {old}: format version 99"):
        _ann_law(old, kin)
    four = _checkpoint(tmp_path / "four.pt", num_points=4)
    with pytest.raises(CheckpointError, match=f"checkpoint {four}: trained on 4 features, but "
                                              "the task has 8"):
        _ann_law(four, kin)


def test_montecarlo_names_a_controller_that_cannot_be_built(capsys, tmp_path):
    missing = tmp_path / "none.pt"
    rc = run.main(["montecarlo", "--controller", "ann", "--trials", "1", "--workers", "1",
                   "--out", str(tmp_path), "--set", f"controller.ann.checkpoint={missing}"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "controller 'ann' cannot be built" in err and str(missing) in err


# ----------------------------------------------------------------------------- NaN on ports
def _simulate_until_update(system, context, t: float = 0.002) -> None:
    sim = Simulator(system, context)
    sim.Initialize()
    sim.AdvanceTo(t)


@pytest.mark.parametrize("port", ["robot_state", "X_WT"])
def test_projector_rejects_nonfinite_poses_naming_the_port(case_task, port):
    proj = CameraFeatureProjector(case_task.camera, case_task.p_TM,
                                  chain_at(RigidTransform(np.array([0.0, 0.0, -0.5]))), 50.0)
    ctx = proj.CreateDefaultContext()
    good = RigidTransform()
    bad = RigidTransform(np.array([np.nan, 0.0, 0.0]))
    state = STATE_AT_ZERO.copy()
    if port == "robot_state":
        state[3] = np.nan
    proj.robot_state_port.FixValue(ctx, state)
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(bad if port == "X_WT" else good))
    with pytest.raises(NonFiniteInputError, match=rf"camera_feature_projector: input port "
                                                  rf"'{port}' has non-finite values .* t = 0"):
        _simulate_until_update(proj, ctx)


@pytest.mark.parametrize("port, bad", [("uv", np.nan), ("uv_desired", np.inf),
                                       ("visible", -np.inf)])
def test_estimator_rejects_nonfinite_inputs_naming_the_port(case_task, port, bad):
    est = EpipolarEstimator(8)
    ctx = est.CreateDefaultContext()
    values = {"uv": case_task.uv_desired.reshape(-1) + 5.0,
              "uv_desired": case_task.uv_desired.reshape(-1), "visible": np.ones(8)}
    values[port] = values[port].copy()
    values[port][3] = bad
    for name, v in values.items():
        est.GetInputPort(name).FixValue(ctx, v)
    with pytest.raises(NonFiniteInputError, match=rf"epipolar_estimator: input port '{port}' "
                                                  r"has non-finite values at indices \[3\]"):
        est.status_port.Eval(ctx)


CONTROLLER_PORTS = ["uv", "uv_desired", "depth", "visible", "fundamental", "epipolar_status",
                    "robot_state", "camera_pose_error"]


@pytest.mark.parametrize("port", CONTROLLER_PORTS)
def test_controller_rejects_nonfinite_inputs_naming_the_port(case_task, kin, port):
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    ctl = VisualServoController(law, 8)
    ctx = ctl.CreateDefaultContext()
    uv_d = case_task.uv_desired.reshape(-1)
    values = {"uv": uv_d, "uv_desired": uv_d, "depth": case_task.Z_desired,
              "visible": np.ones(8), "fundamental": np.zeros(9), "epipolar_status": np.zeros(4),
              "robot_state": np.r_[case_task.q0, np.zeros(6)], "camera_pose_error": np.zeros(6)}
    values[port] = np.array(values[port], float)
    values[port][0] = np.nan
    for name, v in values.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    with pytest.raises(NonFiniteInputError, match=rf"ibvs_controller: input port '{port}' has "
                                                  r"non-finite values at indices \[0\] at t = "
                                                  r"0\.0010 s"):
        _simulate_until_update(ctl, ctx)


# ----------------------------------------------------------------------------- interrupted runs
class _RaisesAt:
    """IBVS that raises `exc` at the first frame at or after t_fail (s)."""

    def __init__(self, base: IbvsLaw, t_fail: float, exc: type[BaseException]) -> None:
        self.base, self.t_fail, self.exc = base, t_fail, exc
        self.name, self.period_s = "ibvs", base.period_s

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def command(self, obs, memory):
        if obs.t >= self.t_fail:
            raise self.exc(f"injected failure at t = {obs.t:.3f} s")
        return self.base.command(obs, memory)


@pytest.mark.parametrize("exc, status", [(RuntimeError, "error"),
                                         (KeyboardInterrupt, "interrupted")])
def test_interrupted_run_keeps_its_files_and_says_how_it_ended(tmp_path, kin, monkeypatch,
                                                                exc, status):
    import experiments.runner as runner

    def failing_law(s, task, kinematics=None):
        return _RaisesAt(IbvsLaw(task.camera, kin, task.Z_desired, task.period_s), 0.5, exc)

    monkeypatch.setattr(runner, "make_law", failing_law)
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("kept")  # a file finished before the run
    s = load_scenario("case_study", ["duration_s=2.0"])
    result = runner.run_scenario(s, "case_study", out, progress=False)
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == status == result.status
    assert "t = 0.50" in m["message"] and m["end_time_s"] == pytest.approx(0.5, abs=0.021)
    if exc is RuntimeError:
        assert "RuntimeError" in m["message"] and "injected failure" in m["message"]
    logs = np.load(out / "log.npz")
    assert logs["state_t"][-1] == pytest.approx(m["end_time_s"], abs=0.011)
    assert np.all(np.isfinite(logs["state"]))
    for png in ("features.png", "feature_error.png", "joints.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "notes.txt").read_text() == "kept"
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    from common.io import atomic_write

    p = atomic_write_text(tmp_path / "metrics.json", '{"status": "converged"}')

    def half_then_ctrl_c(tmp):
        tmp.write_text('{"status": "runn')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(p, half_then_ctrl_c)
    assert json.loads(p.read_text()) == {"status": "converged"}
    assert [x.name for x in tmp_path.iterdir()] == ["metrics.json"]


# ----------------------------------------------------------------------------- command lines
def _refused(capsys, argv: list[str]) -> str:
    """run.main(argv) exits 2 (argparse's error) before any work; its stderr."""
    with pytest.raises(SystemExit) as e:
        run.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("argv, what", [
    (["montecarlo", "--workers", "100000"], "argument --workers: must be in [1, 1024], got 100000"),
    (["montecarlo", "--workers", "0"], "argument --workers: must be in [1, 1024], got 0"),
    (["train", "--workers", "0"], "argument --workers: must be in [1, 1024], got 0"),
    (["compare", "--workers", "-2"], "argument --workers: must be in [1, 1024], got -2"),
    (["montecarlo", "--trials", "1000000000000"],
     "argument --trials: must be in [1, 100000], got 1000000000000"),
    (["montecarlo", "--trials", "0"], "argument --trials: must be in [1, 100000], got 0"),
    (["montecarlo", "--duration", "inf"], "argument --duration: must be a finite number"),
    (["montecarlo", "--stop-after", "nan"], "argument --stop-after: must be a finite number"),
    (["montecarlo", "--seed", "-1"], "argument --seed: must be in [0, 2^32), got -1"),
    (["compare", "--tasks", "0"], "argument --tasks: must be in [1, 100000], got 0"),
    (["compare", "--tasks", "-3"], "argument --tasks: must be in [1, 100000], got -3"),
    (["compare", "--sweep-tasks", "0"], "argument --sweep-tasks: must be in [1, 100000]"),
    (["compare", "--steps", "0"], "argument --steps: must be in [1, 100000], got 0"),
    (["compare", "--scales", "nan"], "argument --scales: must be a finite number in (0, 10]"),
    (["compare", "--scales", "1", "0"], "argument --scales: must be a finite number in (0, 10]"),
    (["train", "--patterns", "10000000"], "argument --patterns: must be in [1, 100000]"),
    (["train", "--epochs", "0"], "argument --epochs: must be in [1, 100000], got 0"),
    (["calibrate", "--trials", "0"], "argument --trials: must be in [1, 10000], got 0"),
    (["calibrate", "--poses", "101"], "argument --poses: must be in [1, 100], got 101"),
    (["calibrate", "--noise", "-1"], "argument --noise: must be a finite number in [0, 100]"),
    (["versus", "--duration", "0"], "argument --duration: must be a finite number in (0, 3600]"),
    (["--meshcat-host", "999.999.1.1"], "argument --meshcat-host: '999.999.1.1' is not "
     "localhost, this machine's name"),
])
def test_sizes_and_values_are_refused_by_name_before_any_work(capsys, argv, what):
    assert what in _refused(capsys, argv)


SEED_COMMANDS = ("montecarlo", "compare", "train", "calibrate")


@pytest.mark.parametrize("bad, says", [
    ("-1", "must be in [0, 2^32), got -1"),
    ("4294967296", "must be in [0, 2^32), got 4294967296"),  # 2^32: one past the last word
    ("x", "expected an integer, got 'x'"),
])
@pytest.mark.parametrize("cmd", SEED_COMMANDS)
def test_every_commands_seed_is_checked_at_parse_time_with_one_message(capsys, cmd, bad, says):
    """--seed of each command is one 32-bit word, refused by its parser (SystemExit 2 from
    argparse, before main does anything) with the same words, naming the flag and the bound."""
    err = _refused(capsys, [cmd, "--seed", bad])
    assert f"run.py {cmd}: error: argument --seed: {says}" in err, err


@pytest.mark.parametrize("cmd", SEED_COMMANDS)
def test_every_commands_seed_takes_both_ends_of_the_word(cmd):
    from experiments import calibrate, compare
    from experiments.montecarlo import cli as mc_cli
    from experiments.training import cli as train_cli

    parse = {"montecarlo": mc_cli.parse_args, "calibrate": calibrate.parse_args,
             "compare": compare.parser().parse_args, "train": train_cli.parser().parse_args}[cmd]
    assert parse(["--seed", "0"]).seed == 0
    assert parse(["--seed", "4294967295"]).seed == 2**32 - 1


def test_a_meshcat_host_that_is_not_this_machine_is_refused_at_once(capsys):
    # 192.0.2.77 (TEST-NET-1) is not an address of this machine: the bind fails, no packet.
    err = _refused(capsys, ["--meshcat-host", "192.0.2.77"])
    assert "'192.0.2.77' is not an address of this machine" in err


@pytest.mark.parametrize("command", [[], ["montecarlo"], ["calibrate"], ["versus"],
                                     ["compare"], ["train"]])
def test_output_folders_are_checked_up_front(capsys, tmp_path, command):
    afile = tmp_path / "FILE"
    afile.write_text("x")
    extra = ["--no-meshcat"] if not command else []
    err = _refused(capsys, [*command, *extra, "--out", str(afile)])
    assert f"argument --out: {afile} exists and is not a folder" in err
    err = _refused(capsys, [*command, *extra, "--out", str(afile / "sub")])
    assert f"argument --out: cannot write a folder at {afile / 'sub'}" in err
    err = _refused(capsys, [*command, *extra, "--out", "/proc/no/such/place"])
    assert "argument --out: cannot write a folder at /proc/no/such/place" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]


def test_the_out_probe_removes_what_it_made(tmp_path):
    from experiments.cli import out_dir_arg

    assert out_dir_arg(str(tmp_path / "a" / "b")) == str(tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []  # probed, then removed again
    (tmp_path / "kept").mkdir()
    out_dir_arg(str(tmp_path / "kept"))
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and not any(
        (tmp_path / "kept").iterdir())


def test_train_config_and_install_are_checked_up_front(capsys, tmp_path):
    bad = write(tmp_path, "teacher: [rives\n", "bad.yaml")
    err = _refused(capsys, ["train", "--config", str(bad)])
    assert f"argument --config: {bad} is not valid YAML" in err
    dup = write(tmp_path, "teacher: ibvs\npatterns: 3\nteacher: rives\n", "dup.yaml")
    err = _refused(capsys, ["train", "--config", str(dup)])
    assert f"{dup}:3: duplicate key 'teacher' (first given on line 1)" in err
    err = _refused(capsys, ["train", "--config", str(tmp_path / "none.yaml")])
    assert "none.yaml is not a file" in err
    err = _refused(capsys, ["train", "--install", "/proc/no/such/dir/x.pt"])
    assert "argument --install: cannot write /proc/no/such/dir/x.pt" in err
    err = _refused(capsys, ["train", "--install", str(tmp_path)])
    assert f"argument --install: {tmp_path} is a folder" in err


def test_montecarlo_refuses_a_run_too_large_for_memory(capsys, tmp_path):
    rc = run.main(["montecarlo", "--controller", "all", "--trials", "100000", "--out",
                   str(tmp_path / "mc")])
    assert rc == 2
    err = capsys.readouterr().err
    from simulation.scenario import CONTROLLERS

    n = len(CONTROLLERS)  # --controller all: every registered law
    assert f"100000 x {n} controller(s) x 1 configuration(s) = {100000 * n} trials, more than " \
           "the 200000" in err
    assert not (tmp_path / "mc").exists()


def test_resume_refuses_a_row_with_a_non_integer_trial(capsys, tmp_path):
    out = tmp_path / "mc"
    argv = ["montecarlo", "--kinematic", "--trials", "2", "--workers", "1", "--quiet",
            "--duration", "0.5", "--out", str(out)]
    assert run.main(argv) == 0
    capsys.readouterr()
    lines = (out / "trials.jsonl").read_text().splitlines()
    row = json.loads(lines[1])
    row["trial"] = "one"
    (out / "trials.jsonl").write_text(lines[0] + "\n" + json.dumps(row) + "\n")
    assert run.main([*argv, "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'trials.jsonl'}:2: trial 'one' is not a trial index" in err
    assert "Traceback" not in err


# ----------------------------------------------------------------------------- scenario loader
def test_a_duplicate_key_is_refused_with_its_line(tmp_path):
    p = write(tmp_path, "camera:\n  fx: 900\n  fy: 700\n  fx: 1\n")
    with pytest.raises(ScenarioError, match=rf"{p}:4: duplicate key 'camera.fx' \(first "
                                            r"given on line 2\)"):
        load_scenario(str(p))
    p = write(tmp_path, "seed: 1\ntask:\n  desired_q: [0, 0, 0, 0, 0, 0]\nseed: 2\n", "b.yaml")
    with pytest.raises(ScenarioError, match=rf"{p}:4: duplicate key 'seed'"):
        load_scenario(str(p))


def test_a_mapping_override_merges_into_the_section(tmp_path):
    p = write(tmp_path, "camera:\n  fy: 700\n  rate_hz: 25\n")
    s = load_scenario(str(p), ["camera={fx: 900, cx: 300}"])
    assert (s.camera.fx, s.camera.cx) == (900.0, 300.0)  # given
    assert (s.camera.fy, s.camera.rate_hz) == (700.0, 25.0)  # the file's, kept
    assert s.camera.cy == 240.0  # the default
    assert load_scenario(str(p), ["camera={fx: 900}"]) == load_scenario(str(p),
                                                                       ["camera.fx=900"])
    s = load_scenario("case_study", ["controller={rives: {gain: 2.5}}"])  # nested mappings
    assert s.controller.rives.gain == 2.5
    assert s.controller.name == load_scenario("case_study").controller.name
    with pytest.raises(ScenarioError, match=r"unknown key 'camera.fxx'"):
        load_scenario(str(p), ["camera={fxx: 900}"])


@pytest.mark.parametrize("items, what", [
    (["camera.fx=1e-9", "camera.fy=1e-9"], "the desired marks span only 4.27e-10 px"),
    (["camera.fx=20", "camera.fy=20"], "the desired marks span only 8.53 px"),
    (["task.initial_joint_offset=[2, 0, 0, 0, 0, 0]"], "no mark is in view at the start"),
])
def test_a_run_that_cannot_run_is_refused_not_converged(capsys, tmp_path, items, what):
    argv = ["--no-meshcat", "--out", str(tmp_path)]
    for item in items:
        argv += ["--set", item]
    assert run.main(argv) == 2
    assert what in capsys.readouterr().err
    assert not list(tmp_path.rglob("metrics.json"))  # nothing was run or written
    rc = run.main(["montecarlo", "--kinematic", "--trials", "1", "--out", str(tmp_path / "m"),
                   *[x for item in items for x in ("--set", item)]])
    assert rc == 2 and what in capsys.readouterr().err


def test_the_preflight_passes_every_shipped_scenario(kin):
    from simulation.preflight import check_task_runs, desired_spread_px
    from simulation.scenario import scenario_names

    for name in scenario_names():
        task = resolve_task(load_scenario(name), kin)
        check_task_runs(task, kin, name)
        # the case-study view: 8 marks over a few hundred px (an independent bound, from
        # fx = 800 px, a 0.14 m target at about 0.3-0.5 m)
        assert 100 < desired_spread_px(task) < 640
