"""compare's evaluation statistics: held-out streams, per-stream and pooled figures, 95 %
intervals against hand values, switch-frame mismatches; the rotation family."""

import numpy as np
import pytest

from common import seeds
from experiments.evaluation import (
    ROTATION_DEG,
    held_out_streams,
    summarize_streams,
    switch_frame,
    switch_mismatch,
    wilson_interval,
)
from experiments.training.patterns import TaskRanges, sample_task, task_rng
from models.kinematics import PumaKinematics
from simulation.scenario import load_scenario

Z2 = 1.959964**2


def test_wilson_interval_hand_values():
    # all successes: the lower bound is n / (n + z^2); none: the upper is z^2 / (n + z^2)
    assert wilson_interval(50, 50)[0] == pytest.approx(50 / (50 + Z2), rel=1e-9)
    assert wilson_interval(50, 50)[1] == pytest.approx(1.0, abs=1e-12)
    assert wilson_interval(0, 150) == pytest.approx((0.0, Z2 / (150 + Z2)), rel=1e-9)
    # k = 5, n = 10: centre 0.5, half-width z sqrt(0.025 + z^2/400) / (1 + z^2/10)
    h = 1.959964 * np.sqrt(0.025 + Z2 / 400) / (1 + Z2 / 10)
    assert wilson_interval(5, 10) == pytest.approx((0.5 - h, 0.5 + h), rel=1e-9)


def test_held_out_streams_are_disjoint_from_training_and_each_other():
    prov = {"train_tasks": {"streams": [0, 1]}}
    s = held_out_streams(3, prov)
    assert s == [1000, 1001, 1002]
    assert len(set(s)) == 3 and not set(s) & {0, 1}
    with pytest.raises(ValueError, match="was trained on stream 1001, the held-out"):
        held_out_streams(3, {"train_tasks": {"streams": [0, 1001]}})
    with pytest.raises(ValueError, match="stream index"):
        seeds.eval_stream(seeds.MAX_EVAL_STREAMS)


def _task(stream, index, dq_diff, conv=True, phase_shift=0):
    n = 70
    dq_t = np.zeros((n, 6))
    dq_n = np.full((n, 6), dq_diff)
    ph_t = np.where(np.arange(n) < 30, 1.0, 2.0)
    ph_n = np.where(np.arange(n) < 30 + phase_shift, 1.0, 2.0)
    return {"stream": stream, "index": index, "dq_net": dq_n, "dq_teacher": dq_t,
            "q_net": np.cumsum(dq_n, axis=0), "q_teacher": np.zeros((n, 6)),
            "err_net": np.array([5.0, 0.5 if conv else 2.0]), "err_teacher": np.array([5, .5]),
            "status_net": "converged", "status_teacher": "converged", "converge_px": 1.0,
            "label_err": np.zeros((0, 6)), "ood_max": 0.0, "phase_net": ph_n,
            "phase_teacher": ph_t}


def test_per_stream_pooled_and_worst_stream_against_hand_values():
    res = [_task(1000, 0, 1e-5), _task(1000, 1, 1e-5),
           _task(1001, 0, 3e-5, conv=False, phase_shift=-1), _task(1001, 1, 1e-5)]
    m = summarize_streams(res, seed=0, resamples=200)
    a, b = m["streams"]
    assert (a["stream"], b["stream"]) == (1000, 1001)
    assert a["convergence_rate"] == 1.0 and b["convergence_rate"] == 0.5
    assert b["failed_tasks"] == [0] and b["switch_mismatches"] == 1 and a["switch_mismatches"] == 0
    assert a["dq_step_error_rms_rad"] == pytest.approx(1e-5)
    assert b["dq_step_error_rms_rad"] == pytest.approx(np.sqrt((9e-10 + 1e-10) / 2))
    # trajectory: max over 60 iterations of |cumsum| = 60 x the step difference
    assert b["joint_traj_diff_median_rad"] == pytest.approx(60 * 2e-5)
    w = m["worst_stream"]
    assert w["convergence_rate"] == 0.5 and w["switch_mismatches"] == 1
    assert w["dq_step_error_rms_rad"] == pytest.approx(b["dq_step_error_rms_rad"])
    p = m["pooled"]
    assert p["tasks"] == 4 and p["convergence_rate"] == 0.75
    assert p["ci95"]["convergence_rate"] == pytest.approx(list(wilson_interval(3, 4)))
    lo, hi = p["ci95"]["dq_step_error_rms_rad"]
    assert 1e-5 - 1e-12 <= lo <= p["dq_step_error_rms_rad"] <= hi <= 3e-5 + 1e-12


def test_per_joint_median_per_stream_and_worst_stream_against_hand_values():
    # each task's step difference is constant per joint over its 60-iteration window, so a
    # stream's per-joint median is the median over its tasks' constants (two tasks: the mean)
    a1, a2 = np.array([1, 2, 3, 4, 5, 6]) * 1e-6, np.array([3, 2, 1, 8, 5, 2]) * 1e-6
    b1 = np.array([2, 1, 1, 1, 9, 1]) * 1e-6
    res = [_task(1000, 0, a1), _task(1000, 1, a2), _task(1001, 0, b1), _task(1001, 1, b1)]
    m = summarize_streams(res, seed=0, resamples=20)
    a, b = (st["dq_step_error_by_joint"]["median_abs_rad"] for st in m["streams"])
    assert a == pytest.approx((a1 + a2) / 2, rel=1e-12)
    assert b == pytest.approx(b1, rel=1e-12)
    worst = m["worst_stream"]["dq_step_error_median_abs_by_joint_rad"]
    assert worst == pytest.approx(np.array([2, 2, 2, 6, 9, 4]) * 1e-6, rel=1e-12)


def test_switch_frame_and_mismatch():
    assert switch_frame(np.array([1, 1, 1, 2, 2, 3.0])) == 3
    assert switch_frame(np.zeros(5)) == -1  # an IBVS law
    r = _task(1000, 0, 0.0, phase_shift=1)
    assert switch_mismatch(r)
    assert not switch_mismatch(_task(1000, 0, 0.0))
    assert not switch_mismatch(r, n_iter=20)  # both switch after the window


def test_rotation_family_turns_the_start_about_the_optical_axis():
    kin = PumaKinematics()
    base = load_scenario("rives")
    for i in range(4):
        task, d = sample_task(base, TaskRanges(), task_rng(12345, 1000, i), kin,
                              optical_turn_deg=ROTATION_DEG)
        R_CdC = kin.X_WC(task.q_desired)[:3, :3].T @ kin.X_WC(task.q0)[:3, :3]
        # the relative rotation is about the optical axis up to the other joints' offsets:
        # its angle about Z is within the family's range give or take the small offsets
        yaw = np.degrees(abs(np.arctan2(R_CdC[1, 0], R_CdC[0, 0])))
        assert ROTATION_DEG[0] - 12 <= yaw <= ROTATION_DEG[1] + 12
        assert abs(np.degrees(abs(d["q0"][5] - d["q_desired"][5]))) >= ROTATION_DEG[0]
