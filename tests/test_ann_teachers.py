"""Any law teaches the gain networks (controllers.ann.teachers): the networks are the inverse
maps the teacher declares, and the neural law applies them to the teacher's own task error.

The known-answer check of the whole pipeline: an AnnLaw whose every network is replaced by
the exact analytic map of its own input (the training label, experiments.training.labels,
computed independently of the teacher's code: SVD pseudo-inverses of the interaction rows,
the DLS inverse of J_C at q6 = 0) gives the teacher's joint rates to 1e-9 rad/s on every
frame of the case study, for every teacher. A wrong input layout, a wrong pixel/normalized
scaling, a missed column selection, a wrong wrist-roll factor or a wrong task error would
each break that by far more.
"""

import copy
import dataclasses

import numpy as np
import pytest
import torch

import run
from common.paths import PROJECT_ROOT as ROOT
from controllers.ann.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from controllers.ann.law import AnnLaw
from controllers.ann.network import GainNet, GainNetworks
from controllers.ann.teachers import TEACHER_NETS, TEACHERS, net_shape
from experiments.training.labels import (
    TRANS_COLUMNS,
    XY_COLUMNS,
    image_gain_labels,
    joint_gain_labels,
    point_gain_labels,
)
from experiments.training.patterns import make_teacher
from experiments.training.train import check_config, load_train_config
from models.kinematics import PumaKinematics
from simulation.build import resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario

N = 8


def test_every_law_declares_its_inverse_maps():
    """Hand-listed: J_C^-1 for all; IBVS L^+, RIVES L^+ and L_v^+, partitioned L_xy^+, 2 1/2-D
    its reference point's L_v^-1, PBVS none (L_thetau^-1 theta u = theta u)."""
    assert TEACHERS == ("rives", "ibvs", "pbvs", "ibvs2half", "partitioned")
    assert TEACHER_NETS == {"rives": {"joint", "image", "trans"}, "ibvs": {"joint", "image"},
                            "pbvs": {"joint"}, "ibvs2half": {"joint", "point"},
                            "partitioned": {"joint", "xy"}}
    assert net_shape("xy", N) == (32, 4, 16) and net_shape("point", N) == (3, 3, 3)


def _oracle(name, cam, kin, ctl):
    """The exact map of network `name` as a function of its own input (the label)."""
    fx, fy = cam.fx, cam.fy

    def image_like(x, cols):
        s, iz, m = x[:2 * N], x[2 * N:3 * N], x[3 * N:] > 0.5
        Z = np.where(m, 1.0 / np.where(m, iz, 1.0), 1.0)
        return image_gain_labels(s[None], Z[None], m[None], fx, fy, cols)[0]

    if name == "joint":
        def joint(x):
            q = np.zeros(6)
            q[1:5] = np.arctan2(x[:4], x[4:])
            return joint_gain_labels(kin, q[None], ctl.sigma_threshold, ctl.max_damping)[0]
        return joint
    if name == "image":
        return lambda x: image_like(x, None)
    if name == "xy":
        return lambda x: image_like(x, XY_COLUMNS)
    if name == "trans":
        def trans(x):
            s, iz = x[:2 * N], x[2 * N:]
            return image_gain_labels(s[None], 1.0 / iz[None], np.ones((1, N), bool), fx, fy,
                                     TRANS_COLUMNS)[0]
        return trans
    if name == "point":
        return lambda x: point_gain_labels(np.asarray(x)[None])[0]
    raise AssertionError(name)


def _model(teacher: str) -> GainNetworks:
    cfg = {k: dict(zip(("n_in", "rows", "cols"), net_shape(k, N), strict=True), hidden=[4])
           for k in sorted(TEACHER_NETS[teacher])}
    return GainNetworks(cfg).eval()


def _meta(teacher, base, period_s):
    return {"num_points": N, "teacher": teacher, "period_s": float(period_s),
            "teacher_params": dataclasses.asdict(getattr(base.controller, teacher)),
            "ood_range": {}, "provenance": {"seed": 0}}


@pytest.fixture(scope="module")
def case():
    kin = PumaKinematics()
    base = load_scenario("case_study")
    return base, kin, resolve_task(base, kin)


def _oracle_law(teacher, case, newton_steps=0):
    base, kin, task = case
    law = AnnLaw(_model(teacher), _meta(teacher, base, task.period_s), task.camera, kin,
                 task.period_s, N, teacher_law=make_teacher(base, teacher, task, kin),
                 newton_steps=newton_steps)
    law.gains = {k: _oracle(k, task.camera, kin, base.controller) for k in law.gains}
    return law


class HideMarks:
    """Wraps a law: the marks in `hidden` are reported not visible (partial visibility)."""

    def __init__(self, law, hidden):
        self.law, self.hidden = law, list(hidden)
        self.name, self.period_s = law.name, law.period_s
        self.needs_fundamental = law.needs_fundamental

    def memory_size(self):
        return self.law.memory_size()

    def initial_memory(self):
        return self.law.initial_memory()

    def obs(self, obs):
        vis = obs.visible.copy()
        vis[self.hidden] = False
        return dataclasses.replace(obs, visible=vis)

    def command(self, obs, memory):
        return self.law.command(self.obs(obs), memory)


@pytest.mark.parametrize("hidden", [[], [1, 6]], ids=["all marks", "marks 1, 6 hidden"])
@pytest.mark.parametrize("teacher", TEACHERS)
def test_exact_maps_give_the_teachers_commands(case, teacher, hidden):
    base, kin, task = case
    law = HideMarks(_oracle_law(teacher, case), hidden)
    ref = make_teacher(base, teacher, task, kin)
    mem = [ref.initial_memory()]
    worst, frames, moving = [0.0], [0], [0]

    def on_frame(k, obs, cmd):
        c = ref.command(law.obs(obs), mem[0])
        mem[0] = c.memory
        worst[0] = max(worst[0], float(np.max(np.abs(cmd.qdot - c.qdot))))
        frames[0] += 1
        moving[0] += bool(np.linalg.norm(c.qdot) > 1e-3)

    rollout(task, law, kin, steps=120, on_frame=on_frame, epipolar=law.needs_fundamental)
    assert frames[0] == 120 and moving[0] > 30  # the teacher commands real motion
    assert worst[0] < 1e-9, (teacher, worst[0])


def test_a_wrong_map_is_seen(case):
    """The check above can fail: the xy map with its columns in normalized instead of pixel
    units (not divided by fx, fy) moves the command by far more than 1e-9."""
    base, kin, task = case
    law = _oracle_law("partitioned", case)
    ref = make_teacher(base, "partitioned", task, kin)
    exact = law.gains["xy"]
    law.gains["xy"] = lambda x: exact(x) * task.camera.fx
    obs = _first_observation(task, kin)
    assert np.max(np.abs(law.command(obs, law.initial_memory()).qdot
                         - ref.command(obs, ref.initial_memory()).qdot)) > 1e-3


def _first_observation(task, kin):
    from simulation.task import observe

    return observe(task, kin, task.q0, 0, np.zeros(6), epipolar=False)


def test_a_pbvs_taught_law_keeps_the_teachers_memory(case):
    """PBVS's memory (the previous PnP pose, 13 entries) is the law's."""
    law = _oracle_law("pbvs", case)
    assert law.memory_size() == 13
    obs = _first_observation(case[2], case[1])
    cmd = law.command(obs, law.initial_memory())
    assert cmd.memory.shape == (13,) and cmd.memory[12] == 1.0


@pytest.mark.parametrize("teacher", ["pbvs", "ibvs2half", "partitioned"])
def test_the_task_side_teachers_need_their_analytic_law(case, teacher):
    base, kin, task = case
    with pytest.raises(ValueError, match=f"a {teacher}-taught network runs its teacher's own "
                       "twist"):
        AnnLaw(_model(teacher), _meta(teacher, base, task.period_s), task.camera, kin,
               task.period_s, N)
    with pytest.raises(ValueError, match="got 'ibvs'"):
        AnnLaw(_model(teacher), _meta(teacher, base, task.period_s), task.camera, kin,
               task.period_s, N, teacher_law=make_teacher(base, "ibvs", task, kin))


@pytest.mark.parametrize("teacher", ["ann", "pbvz", ""])
def test_a_training_config_with_an_unknown_teacher_is_refused_by_name(teacher):
    cfg = load_train_config(ROOT / "scenarios" / "training" / "smoke.yaml")
    cfg.teacher = teacher
    with pytest.raises(ValueError, match=f"teacher '{teacher}'.*is not one of \\['rives', "
                       "'ibvs', 'pbvs', 'ibvs2half', 'partitioned'\\]") as err:
        check_config(cfg, "smoke.yaml")
    assert "smoke.yaml" in str(err.value)
    if teacher == "ann":
        assert "cannot teach itself" in str(err.value)


def test_the_train_cli_refuses_an_ann_teacher(capsys):
    with pytest.raises(SystemExit) as e:
        run.main(["train", "--teacher", "ann", "--config",
                  str(ROOT / "scenarios" / "training" / "smoke.yaml")])
    assert e.value.code == 2
    assert "--teacher: invalid choice: 'ann'" in capsys.readouterr().err


@pytest.mark.parametrize("teacher", ["pbvs", "ibvs2half", "partitioned"])
def test_a_checkpoint_of_each_new_teacher_saves_and_loads_strictly(tmp_path, case, teacher):
    base, _, task = case
    model = _model(teacher)
    path = save_checkpoint(tmp_path / "t.pt", model, _meta(teacher, base, task.period_s))
    m, meta = load_checkpoint(path, num_points=N)
    assert meta["teacher"] == teacher and set(m.nets) == TEACHER_NETS[teacher]
    d = torch.load(path, weights_only=True)
    wrong = copy.deepcopy(d)  # the maps of another teacher under this one's name
    other = {"pbvs": "ibvs2half", "ibvs2half": "partitioned", "partitioned": "pbvs"}[teacher]
    wrong["teacher"] = other
    torch.save(wrong, tmp_path / "w.pt")
    with pytest.raises(CheckpointError, match=f"teacher '{other}'"):
        load_checkpoint(tmp_path / "w.pt", num_points=N)
    if teacher != "pbvs":  # a map of the wrong shape is named
        name = next(iter(TEACHER_NETS[teacher] - {"joint"}))
        bad = copy.deepcopy(d)
        n_in, rows, cols = net_shape(name, N)
        bad["network"]["nets"][name]["rows"] = rows + 1
        torch.save(bad, tmp_path / "b.pt")
        with pytest.raises(CheckpointError, match=f"network '{name}' has \\(inputs, rows, "
                           f"cols\\) \\({n_in}, {rows + 1}, {cols}\\)"):
            load_checkpoint(tmp_path / "b.pt", num_points=N)


def test_gain_net_shapes_follow_net_shape():
    for name in ("image", "trans", "xy", "point", "joint"):
        n_in, rows, cols = net_shape(name, N)
        assert GainNet(n_in, rows, cols, [4])(torch.zeros(2, n_in)).shape == (2, rows, cols)


@pytest.mark.parametrize("teacher, nets", [("pbvs", {"joint"}), ("ibvs2half", {"joint", "point"}),
                                           ("partitioned", {"joint", "xy"})])
def test_the_pipeline_trains_each_new_teacher_and_the_scenario_runs_it(tmp_path, teacher,
                                                                      nets):
    """A seconds-long training of each new teacher (the smoke config's sizes): the networks
    are the teacher's maps, the checkpoint records the teacher, and a scenario's
    controller.ann section runs it (the registry gives the law the task's analytic teacher)."""
    from experiments.training.train import NetworkParams, TrainConfig, train_pipeline
    from simulation.build import make_law

    cfg = TrainConfig(scenario="case_study", teacher=teacher, patterns=6, steps=20,
                      networks=NetworkParams(hidden=[8], joint_hidden=[8], joint_samples=500,
                                             epochs=2, joint_epochs=2),
                      seed=3, workers=1)
    summary = train_pipeline(cfg, tmp_path, workers=1, progress=False)
    assert set(summary["nets"]) == nets
    model, meta = load_checkpoint(summary["checkpoint"], num_points=N)
    assert meta["teacher"] == teacher and set(meta["ood_range"]) == nets
    assert meta["teacher_params"] == dataclasses.asdict(
        getattr(load_scenario("case_study").controller, teacher))
    s = load_scenario("case_study")
    s = dataclasses.replace(s, controller=dataclasses.replace(
        s.controller, name="ann", ann=dataclasses.replace(s.controller.ann,
                                                          checkpoint=summary["checkpoint"])))
    kin = PumaKinematics()
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    assert isinstance(law, AnnLaw) and law.inner.name == teacher
    r = rollout(task, law, kin, steps=5, epipolar=False)
    assert np.all(np.isfinite(r.dq)) and np.any(np.abs(r.dq) > 0)


def test_the_partitioned_taught_checkpoint_servoes_the_case_study():
    """The shipped partitioned-taught network (scenario ann_partitioned) in the kinematic loop:
    the case study's 99.5 px start to below 1 px, within 2 frames of its teacher's time."""
    from simulation.build import make_law

    kin = PumaKinematics()
    out = {}
    for name in ("ann_partitioned", "partitioned"):
        s = load_scenario(name)
        task = resolve_task(s, kin)
        law = make_law(s, task, kin)
        err = rollout(task, law, kin, steps=150, epipolar=False).feature_error_px()
        assert err[0] > 90.0 and err[-1] < 1e-2, (name, err[0], err[-1])
        out[name] = int(np.argmax(err < 1.0))
    assert abs(out["ann_partitioned"] - out["partitioned"]) <= 2, out


@pytest.mark.parametrize(("teacher", "pose", "reads"), [
    ("pbvs", "ground_truth", True), ("pbvs", "estimated", False),
    ("ibvs", None, False), ("rives", None, False), ("partitioned", None, False),
])
def test_a_network_reads_the_pose_error_only_through_a_ground_truth_pbvs_teacher(
        case, teacher, pose, reads):
    """The Drake loop adds CameraPoseError only for a law that reads it: a PBVS-taught network
    runs PBVS's own twist, so it reads it exactly when its PBVS teacher does."""
    from controllers.base import needs_pose_error

    base, kin, task = case
    if pose is not None:
        base = load_scenario("case_study", [f"controller.pbvs.pose={pose}"])
    teacher_law = (make_teacher(base, teacher, task, kin)
                   if teacher in ("pbvs", "ibvs2half", "partitioned") else None)
    law = AnnLaw(_model(teacher), _meta(teacher, base, task.period_s), task.camera, kin,
                 task.period_s, N, teacher_law=teacher_law)
    assert needs_pose_error(law) is reads


@pytest.mark.parametrize("depth, refused", [("desired", True), ("estimated", False),
                                            ("true", False)])
def test_a_2half_taught_network_is_refused_the_desired_depths_as_its_teacher_is(
        case, tmp_path, depth, refused):
    """2 1/2-D's log(Z / Z*) is identically 0 on the desired depths (0 of 20 converged):
    the scenario refuses controller ibvs2half with them, and the build refuses a network
    whose teacher is ibvs2half the same way, naming the checkpoint and the key."""
    from simulation.build import make_law
    from simulation.scenario import ScenarioError

    base, kin, task = case
    path = save_checkpoint(tmp_path / "half.pt", _model("ibvs2half"),
                           _meta("ibvs2half", base, task.period_s))
    s = load_scenario("case_study", ["controller.name=ann", f"controller.ann.checkpoint={path}",
                                     f"sensing.depth={depth}"])
    if not refused:
        assert make_law(s, task, kin).teacher == "ibvs2half"
        return
    with pytest.raises(ScenarioError) as e:
        make_law(s, task, kin)
    assert e.value.key == "sensing.depth" and str(path) in str(e.value)
    assert "cannot serve controller ibvs2half" in str(e.value)
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", ["controller.name=ibvs2half", "sensing.depth=desired"])
    assert e.value.key == "sensing.depth" and "cannot serve controller ibvs2half" in str(e.value)
