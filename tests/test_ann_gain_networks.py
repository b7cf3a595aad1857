"""The neural servo's gain networks: analytic labels against independent references, the
fixed validation folds, held-out tasks disjoint from training, partial visibility."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from common.seeds import EVAL_STREAM
from controllers.ann.checkpoint import CheckpointError, load_checkpoint, validate
from controllers.ann.inputs import joint_inputs
from controllers.ann.law import AnnLaw
from controllers.ann.network import GainNet
from controllers.base import DIAG_INDEX, Fault
from experiments.training.fit import task_folds
from experiments.training.labels import TRANS_COLUMNS, image_gain_labels, joint_gain_labels
from experiments.training.patterns import TaskRanges, sample_task, task_rng
from models.kinematics import PumaKinematics, damped_pinv, dls_damping
from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario
from vision.camera import PinholeCamera
from vision.interaction import interaction_matrix

ROOT = Path(__file__).resolve().parent.parent
IBVS_TAUGHT = ROOT / "controllers" / "ann" / "ibvs_taught.pt"
DEFAULT = ROOT / "controllers" / "ann" / "default.pt"


@pytest.fixture(scope="module")
def kin():
    return PumaKinematics()


# ----------------------------------------------------------------------------- labels
def test_image_labels_are_the_pinv_of_the_visible_interaction_rows():
    rng = np.random.default_rng(0)
    cam = PinholeCamera(fx=800.0, fy=760.0, cx=320.0, cy=240.0, width=640, height=480)
    uv = rng.uniform([100, 80], [540, 400], (8, 2))
    Z = rng.uniform(0.3, 0.6, 8)
    vis = np.ones(8, bool)
    vis[[2, 5]] = False
    xy = cam.to_normalized(uv)
    M = image_gain_labels(xy[None], Z[None], vis[None], cam.fx, cam.fy)[0]
    # reference: pinv of the pixel interaction matrix of the 6 visible marks (vision module),
    # times diag(fx, fy) so that it acts on the normalized error
    L = interaction_matrix(uv[vis], Z[vis], cam)
    ref = np.linalg.pinv(L) * np.tile([cam.fx, cam.fy], 6)[None, :]
    cols = np.repeat(vis, 2)
    np.testing.assert_allclose(M[:, cols], ref, rtol=1e-9, atol=1e-9)
    assert np.all(M[:, ~cols] == 0)
    # and the twist equals IBVS's own -gain pinv(L) (s - s*) on the visible subset
    uvd = uv + rng.normal(0, 5, uv.shape)
    e_n = (xy - cam.to_normalized(uvd))
    e_n[~vis] = 0
    np.testing.assert_allclose(M @ e_n.reshape(-1),
                               np.linalg.pinv(L) @ (uv - uvd)[vis].reshape(-1), rtol=1e-9,
                               atol=1e-12)
    Mt = image_gain_labels(xy[None], Z[None], np.ones((1, 8), bool), cam.fx, cam.fy,
                           TRANS_COLUMNS)[0]
    Lv = interaction_matrix(uv, Z, cam)[:, :3]
    np.testing.assert_allclose(Mt, np.linalg.pinv(Lv) * np.tile([cam.fx, cam.fy], 8), rtol=1e-9)


def test_joint_labels_and_inputs(kin):
    q = np.array([[0.1, 0.6, -2.9, 0.2, -0.5, 1.5], [0.0, 0.5, -2.7, 0.1, -0.01, 1.2]])
    M = joint_gain_labels(kin, q, 0.02, 0.05)
    for qi, Mi in zip(q, M, strict=True):
        J = kin.J_C(qi)
        s = np.linalg.svd(J, compute_uv=False)
        np.testing.assert_allclose(Mi, damped_pinv(J, dls_damping(s[-1], 0.02, 0.05)),
                                   rtol=1e-12)
    np.testing.assert_allclose(M[0] @ kin.J_C(q[0]), np.eye(6), atol=1e-9)  # regular: J^-1
    # J_C in the camera frame does not depend on q1, which the joint network therefore omits
    q2 = q[0] + np.array([0.7, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(kin.J_C(q2), kin.J_C(q[0]), atol=1e-12)
    np.testing.assert_array_equal(joint_inputs(q2), joint_inputs(q[0]))


# ----------------------------------------------------------------------------- folds / held-out
def test_validation_fold_is_a_property_of_the_task():
    """A task (stream, index) is in the validation fold iff its own draw from
    default_rng([seed, 77, stream, index]) is below val_fraction, whatever other tasks are
    in the data and however many samples it has; never a split inside a task."""
    stream = np.repeat(np.r_[np.zeros(60, int), np.ones(40, int)], 5)
    task = np.repeat(np.r_[np.arange(60), np.arange(40)], 5)
    v = task_folds(stream, task, 0.1, seed=3)
    for s_, t in {(int(a), int(b)) for a, b in zip(stream, task, strict=True)}:
        sel = (stream == s_) & (task == t)
        want = np.random.default_rng([3, 77, s_, t]).uniform() < 0.1
        assert set(v[sel]) == {want}
    only0 = stream == 0  # the same tasks alone keep their fold
    np.testing.assert_array_equal(task_folds(stream[only0], task[only0], 0.1, 3), v[only0])
    assert 0.02 < v.mean() < 0.25


def test_held_out_tasks_are_fixed_and_disjoint_from_training(kin):
    from experiments.evaluation import EVAL_RANGES, training_streams

    base = load_scenario("rives")
    for path in (DEFAULT, IBVS_TAUGHT):  # what the shipped checkpoints were trained on
        streams = training_streams(load_checkpoint(path)[1]["provenance"])
        assert streams == {0, 1} and EVAL_STREAM not in streams
    # fixed ranges: the eval tasks do not depend on what a checkpoint was trained on
    assert EVAL_RANGES == TaskRanges()
    train = [sample_task(base, TaskRanges(), task_rng(0, s, i), kin)[1]["q_desired"]
             for s in (0, 1) for i in range(8)]
    held = [sample_task(base, EVAL_RANGES, task_rng(12345, EVAL_STREAM, i), kin)[1]
            for i in range(8)]
    for h in held:
        assert min(np.max(np.abs(h["q_desired"] - t)) for t in train) > 1e-3
        assert np.all(np.abs(h["q0"] - h["q_desired"])
                      <= np.asarray(TaskRanges().displacement_rad) + 1e-12)
    # the eval stream is the same task whatever seed trained the checkpoint
    a = sample_task(base, EVAL_RANGES, task_rng(12345, EVAL_STREAM, 0), kin)[1]
    np.testing.assert_array_equal(a["q0"], held[0]["q0"])


# ----------------------------------------------------------------------------- checkpoints
def test_factored_checkpoint_checks_network_shapes():
    d = torch.load(IBVS_TAUGHT, weights_only=True)
    assert d["form"] == "factored"
    validate(d, "ok")
    bad = dict(d, network={"form": "factored", "nets": dict(d["network"]["nets"])})
    bad["network"]["nets"]["image"] = dict(bad["network"]["nets"]["image"], n_in=31)
    with pytest.raises(CheckpointError, match="network 'image' has"):
        validate(bad, "bad")
    no_joint = dict(d, network={"form": "factored",
                                "nets": {"image": d["network"]["nets"]["image"]}})
    with pytest.raises(CheckpointError, match="needs the networks"):
        validate(no_joint, "bad")
    old = dict(d, form="structured")  # a checkpoint of the removed direct/structured forms
    with pytest.raises(CheckpointError, match="form 'structured'"):
        validate(old, "old")
    odd = dict(d, network={"form": "factored", "nets": dict(d["network"]["nets"])})
    odd["network"]["nets"]["image"] = dict(odd["network"]["nets"]["image"], odd_inputs=[0])
    with pytest.raises(CheckpointError, match="odd inputs"):
        validate(odd, "odd")


# ----------------------------------------------------------------------------- in the loop
class HideMarks:
    """Wraps a law: the marks in `hidden` are reported not visible (partial visibility)."""

    def __init__(self, law, hidden):
        self.law, self.hidden = law, list(hidden)
        self.name, self.period_s = law.name, law.period_s

    def memory_size(self):
        return self.law.memory_size()

    def initial_memory(self):
        return self.law.initial_memory()

    def command(self, obs, memory):
        vis = obs.visible.copy()
        vis[self.hidden] = False
        return self.law.command(dataclasses.replace(obs, visible=vis), memory)


@pytest.mark.parametrize("scenario", ["ann_ibvs", "ann"])
def test_servoes_with_six_of_eight_marks(kin, scenario):
    """With marks 1 and 6 hidden for the whole run, both shipped networks reach the goal
    pose (6 marks in general position fix it): all 8 true marks end below 1 px."""
    from vision.marks import observe_marks

    s = load_scenario(scenario)
    task = resolve_task(s, kin)
    law = HideMarks(make_law(s, task, kin), [1, 6])
    r = rollout(task, law, kin, steps=int(task.duration_s / task.period_s))
    flags = np.bitwise_or.reduce(r.diagnostics[:, DIAG_INDEX["faults"]].astype(int))
    assert r.status != "target_lost" and not flags & int(Fault.TARGET_LOST)
    q_end = r.q[-1] + r.qdot[-1] * task.period_s
    uv, _, _ = observe_marks(task.camera, kin.X_WC(q_end), task.X_WT0, task.p_TM)
    err = np.sqrt(np.mean(np.sum((uv - task.uv_desired) ** 2, axis=1)))
    assert err < 1.0, f"true error with 6 of 8 marks {err:.3f} px"


def test_default_is_rives_taught():
    _, meta = load_checkpoint(DEFAULT, num_points=8)
    assert meta["teacher"] == "rives" and meta["form"] == "factored"
    assert {"joint", "image", "trans"} <= set(meta["network"]["nets"])


def test_gain_fit_is_deterministic_and_fits_an_exact_map():
    """Two fits of the same job give the same weights (the initial weights are seeded), and
    a small net learns a smooth gain map far better than the zero gain."""
    from experiments.training.fit import FitJob, run_fit_job
    from experiments.training.train import NetworkParams

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (2000, 3))
    y = np.stack([np.sin(x), np.cos(x)], axis=1)  # (B, 2, 3) gain
    val = rng.uniform(size=len(x)) < 0.1
    cfg = GainNet(3, 2, 3, (32, 32)).config()
    job = FitJob("t", cfg, x, y, val, NetworkParams(batch_size=128, lr=3e-3), 20, 5)
    a, b = run_fit_job(job), run_fit_job(job)
    for k in a[2]:
        assert torch.equal(a[2][k], b[2][k]), k
    assert a[3]["val_rel_rmse"] < 0.1


@pytest.mark.parametrize("path", ["controllers/ann/default.pt", "controllers/ann/ibvs_taught.pt"])
def test_numpy_forward_pass_matches_torch_for_every_shipped_gain_network(path):
    """The law's one-sample path (NumpyGain) against the torch module it was built from."""
    from common.paths import project_path
    from controllers.ann.network import NumpyGain

    model, _ = load_checkpoint(project_path(path))
    rng = np.random.default_rng(7)
    for name, net in model.nets.items():
        g = NumpyGain(net)
        for _ in range(20):
            x = net.in_mean.numpy() + net.in_std.numpy() * rng.normal(size=net.n_in)
            ref = model.gain(name, x)[0]
            assert g(x).shape == ref.shape == (net.rows, net.cols)
            # float32 arithmetic in both, different summation order: ~1e-7 of the scale.
            np.testing.assert_allclose(g(x), ref, rtol=0, atol=2e-6 * np.max(np.abs(ref)))


def test_rives_taught_law_is_rives_with_the_networks_in_its_inverse_maps(kin, monkeypatch):
    """On every frame of a RIVES rollout of the network's training scenario, the RIVES-taught
    law updates the memory exactly as RivesLaw does (its phase logic, run once), never calls
    RIVES's analytic inverse maps (IBVS's L^+ twist, the L_v^+ translation gradient), and its
    camera twist is, by phase: 1 (0, -g phi1) and 2 -g (beta M_tr e, phi1) with phi1 from
    RivesLaw, 3 -g M_img e, with M from the networks' torch forward passes."""
    import controllers.rives as rives
    from controllers.ann.inputs import image_inputs, trans_inputs
    from controllers.base import empty_diagnostics
    from controllers.ibvs import IbvsLaw
    from controllers.rives import RivesMemory
    from experiments.training.patterns import make_teacher

    model, meta = load_checkpoint(DEFAULT)
    base = load_scenario(meta["provenance"]["config"]["scenario"])
    task = resolve_task(base, kin)
    teacher = make_teacher(base, "rives", task, kin)
    ann = AnnLaw(model, meta, task.camera, kin, task.period_s, task.num_points)
    frames, prev = [], [teacher.initial_memory()]

    def record(k, o, c):
        frames.append((o, prev[0]))
        prev[0] = c.memory

    rollout(task, teacher, kin, steps=250, on_frame=record)
    cam, g, beta = task.camera, ann.gain, ann.beta
    phases = set()
    for o, m in frames:
        V_ref, mem_ref = teacher.camera_twist(o, m, empty_diagnostics())
        with monkeypatch.context() as mp:
            def analytic(*a, **k):
                raise AssertionError("the learned law called an analytic inverse map")
            mp.setattr(IbvsLaw, "twist", analytic)
            mp.setattr(rives, "vision_translation_gradient", analytic)
            V, mem = ann.twist(o, m, empty_diagnostics())
        np.testing.assert_array_equal(mem, mem_ref)
        phase = int(RivesMemory(mem_ref).phase)
        phases.add(phase)
        xy, xyd = cam.to_normalized(o.uv), cam.to_normalized(o.uv_desired)
        e = (xy - xyd).reshape(-1)
        if phase == 1:
            np.testing.assert_array_equal(V, V_ref)  # both (0, -g phi1)
        elif phase == 2:
            np.testing.assert_array_equal(V[3:], V_ref[3:])  # -g phi1
            M = model.gain("trans", trans_inputs(xy[None], o.Z[None]))[0]
            # float32 forward passes in two summation orders: ~1e-6 of the scale
            np.testing.assert_allclose(V[:3], -g * beta * M @ e, rtol=1e-4,
                                       atol=1e-6 * np.abs(V_ref[:3]).max())
        else:
            M = model.gain("image", image_inputs(xy[None], o.Z[None], o.visible[None]))[0]
            np.testing.assert_allclose(V, -g * M @ e, rtol=1e-4, atol=1e-6 * np.abs(V).max())
    assert phases == {1, 2, 3}


def test_step_error_summary_per_joint_against_hand_values():
    """summarize_tasks on two hand-made tasks: the first 60 iterations only, RMS / median /
    fraction within 4e-6 per joint, and the trajectory difference, computed by hand."""
    from experiments.evaluation import summarize_tasks

    def task(dq_diff, n=70):
        dq_t = np.zeros((n, 6))
        dq_n = dq_t.copy()
        dq_n[:60] = dq_diff
        dq_n[60:] = 1.0  # beyond the chapter's 60-iteration window: ignored
        q = np.cumsum(dq_n, axis=0)
        return {"dq_net": dq_n, "dq_teacher": dq_t, "q_net": q, "q_teacher": np.zeros((n, 6)),
                "err_net": np.array([5.0, 0.5]), "err_teacher": np.array([5.0, 0.5]),
                "status_net": "converged", "status_teacher": "converged", "converge_px": 1.0,
                "label_err": np.zeros((0, 6)), "ood_max": 0.0}

    a = np.array([1e-6, 3e-6, 5e-6, -2e-6, 0.0, 1e-5])  # per joint, every iteration
    b = np.array([1e-6, -5e-6, 5e-6, 2e-6, 0.0, -1e-5])
    m = summarize_tasks([task(a), task(b)])
    by = m["dq_step_error_by_joint"]
    np.testing.assert_allclose(by["rms_rad"], np.sqrt((a**2 + b**2) / 2))
    np.testing.assert_allclose(by["median_abs_rad"], [1e-6, 4e-6, 5e-6, 2e-6, 0.0, 1e-5])
    np.testing.assert_allclose(by["within_chapter_fraction"], [1, 0.5, 0, 1, 1, 0])
    assert m["dq_step_error_within_chapter_fraction"] == pytest.approx(3.5 / 6)
    assert m["dq_step_error_max_rad"] == pytest.approx(1e-5)
    # max |q_net - q_teacher| over the window: 60 steps of the largest |diff|
    assert m["joint_traj_diff_median_rad"] == pytest.approx(60 * 1e-5)
    assert m["convergence_rate"] == 1.0


def test_rives_taught_runs_report_rives_phases_and_ibvs_taught_ones_do_not(kin):
    """The RIVES-taught law declares RIVES's phase logic, so its runs get RIVES's phase
    metrics (read from its memory and diagnostics, the same layout); the IBVS-taught one has
    none."""
    from controllers.rives import MEMORY, RivesLaw
    from experiments.law_reports import law_report

    s = load_scenario("case_study")
    task = resolve_task(s, kin)
    laws = {}
    for path in (DEFAULT, IBVS_TAUGHT):
        laws[path] = AnnLaw.from_checkpoint(path, task.camera, kin, task.period_s, 8)
    assert laws[DEFAULT].phase_logic == "rives" and laws[IBVS_TAUGHT].phase_logic is None
    assert law_report(laws[DEFAULT].phase_logic) is not None
    assert laws[DEFAULT].memory_size() == len(MEMORY) == RivesLaw(
        task.camera, None, task.Z_desired, task.period_s).memory_size()


def test_one_sample_inputs_are_the_batch_rows_and_the_written_out_layout():
    """The law's per-frame builders give the batch builders' rows, and the layout written out
    by hand: [s, 1/Z, mask] with hidden marks zeroed, [s, 1/Z], [sin q2..q6, cos q2..q6]."""
    from controllers.ann.inputs import (
        image_input,
        image_inputs,
        joint_input,
        trans_input,
        trans_inputs,
    )

    rng = np.random.default_rng(4)
    xy, Z, q = rng.normal(size=(8, 2)), rng.uniform(0.3, 0.8, 8), rng.normal(size=6)
    vis = np.ones(8, bool)
    np.testing.assert_array_equal(image_input(xy, Z, vis, True),
                                  image_inputs(xy[None], Z[None], vis[None])[0])
    np.testing.assert_array_equal(image_input(xy, Z, vis, True),
                                  np.r_[xy.reshape(-1), 1.0 / Z, np.ones(8)])
    vis[[2, 5]] = False
    part = image_input(xy, Z, vis, False)
    np.testing.assert_array_equal(part, image_inputs(xy[None], Z[None], vis[None])[0])
    hand = np.r_[np.where(vis[:, None], xy, 0.0).reshape(-1), np.where(vis, 1.0 / Z, 0.0),
                 vis.astype(float)]
    np.testing.assert_array_equal(part, hand)
    np.testing.assert_array_equal(trans_input(xy, Z), trans_inputs(xy[None], Z[None])[0])
    np.testing.assert_array_equal(trans_input(xy, Z), np.r_[xy.reshape(-1), 1.0 / Z])
    np.testing.assert_array_equal(joint_input(q), joint_inputs(q)[0])
    np.testing.assert_array_equal(joint_input(q), np.r_[np.sin(q[1:]), np.cos(q[1:])])
