"""The chapter's own network (form chapter), the exact wrist-roll factor of the joint map,
the mean-gain baseline, and the trainer's CPU accounting and epoch progress."""

import os

import numpy as np
import pytest
import torch

from controllers.ann.chapter import ChapterLaw, chapter_inputs
from controllers.ann.inputs import joint_inputs, wrist_roll_map
from controllers.ann.network import CHAPTER_FORM, GainNetworks, mean_gain_model
from controllers.base import DIAG_INDEX, Fault, Observation
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera


@pytest.fixture(scope="module")
def kin():
    return PumaKinematics()


def test_wrist_roll_factor_is_exact_against_drakes_jacobian(kin):
    """J_C(q)^-1 = J_C(q with q6 = 0)^-1 wrist_roll_map(X_FC, q6), J_C from Drake's plant."""
    rng = np.random.default_rng(3)
    q = np.array([0.0, 0.6, -2.9, 0.0, -0.5, 1.5708])
    X_FC = np.linalg.inv(kin.X_WF(np.zeros(6))) @ kin.X_WC(np.zeros(6))
    for _ in range(5):
        qi = q + rng.uniform(-0.4, 0.4, 6)
        qi[5] = rng.uniform(-np.pi, np.pi)
        q0 = qi.copy()
        q0[5] = 0.0
        np.testing.assert_allclose(np.linalg.inv(kin.J_C(qi)),
                                   np.linalg.inv(kin.J_C(q0)) @ wrist_roll_map(X_FC, qi[5]),
                                   atol=1e-9)
    np.testing.assert_allclose(wrist_roll_map(X_FC, 0.0), np.eye(6), atol=1e-15)
    x = joint_inputs(q, roll_analytic=True)[0]
    np.testing.assert_allclose(x, np.r_[np.sin(q[1:5]), np.cos(q[1:5])])


def test_chapter_inputs_layout():
    dq = np.arange(6.0)
    xy = np.arange(16.0).reshape(8, 2)
    xyd = np.ones((8, 2))
    q = -np.arange(6.0)
    x = chapter_inputs(dq, xy, xyd, q)[0]
    assert x.shape == (6 + 32 + 6,)
    np.testing.assert_array_equal(x[:6], dq)
    np.testing.assert_array_equal(x[6:22], np.arange(16.0) - 1)
    np.testing.assert_array_equal(x[22:38], np.arange(16.0))
    np.testing.assert_array_equal(x[38:], q)


def test_mean_gain_model_outputs_the_mean_label_for_any_input():
    torch.manual_seed(0)
    m = GainNetworks({"joint": {"n_in": 8, "rows": 6, "cols": 6},
                      "image": {"n_in": 32, "rows": 6, "cols": 16}})
    for net in m.nets.values():
        net.out_mean.copy_(torch.randn_like(net.out_mean))
    c = mean_gain_model(m)
    for name, net in c.nets.items():
        x = np.random.default_rng(1).normal(size=(4, net.n_in))
        out = c.gain(name, x)
        expect = net.out_mean.numpy().reshape(net.rows, net.cols)
        np.testing.assert_allclose(out, np.broadcast_to(expect, out.shape), rtol=1e-6)
        assert not np.allclose(m.gain(name, x), out)  # the original is not constant


def _chapter_law(kin, fill_dq):
    """A chapter-form law whose net outputs the constant dq `fill_dq` (last layer: bias)."""
    N = 8
    m = GainNetworks({"dq": {"n_in": 4 * N + 12, "rows": 6, "cols": 1, "hidden": [8]}},
                     CHAPTER_FORM)
    last = m.nets["dq"].mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.as_tensor(fill_dq, dtype=last.bias.dtype))
    lo, hi = -np.ones(4 * N + 12), np.ones(4 * N + 12)
    meta = {"num_points": N, "period_s": 0.02, "teacher": "rives",
            "ood_range": {"dq": [lo.tolist(), hi.tolist()]}}
    cam = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    return ChapterLaw(m, meta, cam, kin, 0.02, N), cam


def test_chapter_law_commands_the_network_dq_and_needs_every_mark(kin):
    dq = np.array([1e-3, -2e-3, 0.0, 1e-3, 0.0, 2e-3])
    law, cam = _chapter_law(kin, dq)
    q = np.array([0.0, 0.6, -2.9, 0.0, -0.5, 1.5708])
    uv = np.column_stack([np.linspace(300, 340, 8), np.linspace(220, 260, 8)])
    obs = Observation(uv=uv, uv_desired=uv + 1.0, Z=np.full(8, 0.5), visible=np.ones(8, bool),
                      q=q)
    c = law.command(obs, law.initial_memory())
    np.testing.assert_allclose(c.qdot, dq / 0.02, rtol=1e-6)
    hidden = Observation(uv=uv, uv_desired=uv, Z=np.full(8, 0.5),
                         visible=np.r_[np.zeros(1, bool), np.ones(7, bool)], q=q)
    d = law.command(hidden, law.initial_memory()).diagnostics
    assert int(d[DIAG_INDEX["faults"]]) & int(Fault.TARGET_LOST)
    # q beyond the box [-1, 1] (q3 = -2.9): flagged
    assert int(c.diagnostics[DIAG_INDEX["faults"]]) & int(Fault.OUT_OF_DISTRIBUTION)


def test_worker_cpu_counts_each_other_process_once():
    from experiments.training.train import _worker_cpu

    me = os.getpid()
    jobs = [(me, 100.0), (11, 1.0), (11, 3.0), (12, 2.5), (11, 2.0)]
    assert _worker_cpu(jobs) == pytest.approx(3.0 + 2.5)


def test_fit_progress_file_round_trip(tmp_path):
    from experiments.training.fit import read_progress, write_progress

    p = tmp_path / "joint"
    assert read_progress(p) == 0
    write_progress(str(p), 7, 40)
    assert read_progress(p) == 7
    write_progress(None, 1, 2)  # no file: nothing written
