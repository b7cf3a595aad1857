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
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator

import run
from common.io import atomic_write_text
from controllers.ann.checkpoint import CheckpointError, save_checkpoint
from controllers.ann.network import GainNetworks
from controllers.ibvs import IbvsLaw
from diagrams.epipolar_estimator import EpipolarEstimator
from diagrams.feature_projector import CameraFeatureProjector
from diagrams.ports import NonFiniteInputError
from diagrams.servo_controller import VisualServoController
from models.puma560 import camera_mount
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


@pytest.mark.parametrize("port", ["body_poses", "X_WT"])
def test_projector_rejects_nonfinite_poses_naming_the_port(case_task, port):
    n_bodies = 10
    proj = CameraFeatureProjector(case_task.camera, case_task.p_TM, BodyIndex(7),
                                  camera_mount(), 50.0)
    ctx = proj.CreateDefaultContext()
    good = RigidTransform(np.array([0.0, 0.0, -0.5]))
    bad = RigidTransform(np.array([np.nan, 0.0, 0.0]))
    poses = [good] * n_bodies
    if port == "body_poses":
        poses[7] = bad
    proj.body_poses_port.FixValue(ctx, AbstractValue.Make(poses))
    proj.target_pose_port.FixValue(ctx, AbstractValue.Make(bad if port == "X_WT" else good))
    with pytest.raises(NonFiniteInputError, match=rf"camera_feature_projector: input port "
                                                  rf"'{port}' has non-finite values .* t = 0"):
        _simulate_until_update(proj, ctx)


@pytest.mark.parametrize("port, bad", [("uv", np.nan), ("uv_desired", np.inf),
                                       ("visible", -np.inf)])
def test_estimator_rejects_nonfinite_inputs_naming_the_port(case_task, port, bad):
    est = EpipolarEstimator(8, 0.02)
    ctx = est.CreateDefaultContext()
    values = {"uv": case_task.uv_desired.reshape(-1) + 5.0,
              "uv_desired": case_task.uv_desired.reshape(-1), "visible": np.ones(8)}
    values[port] = values[port].copy()
    values[port][3] = bad
    for name, v in values.items():
        est.GetInputPort(name).FixValue(ctx, v)
    with pytest.raises(NonFiniteInputError, match=rf"epipolar_estimator: input port '{port}' "
                                                  r"has non-finite values at indices \[3\]"):
        _simulate_until_update(est, ctx)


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
