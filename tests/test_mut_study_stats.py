"""The studies' small statistics and argument types against hand values and scipy.

`compare`'s per-task summary (experiments.evaluation.summarize_tasks) on two tasks built by
hand, its Wilson interval against scipy's, the RIVES switch frames, and the bounded
command-line types of experiments.cli at their edges. Written against surviving mutants of
experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from scipy.stats import binomtest

from experiments.cli import float_in, int_in, workers_arg
from experiments.evaluation import (
    converged,
    summarize_tasks,
    switch_frame,
    switch_mismatch,
    wilson_interval,
)


@pytest.mark.parametrize("k,n", [(0, 10), (8, 10), (10, 10), (37, 200), (1, 1)])
def test_the_wilson_interval_is_scipys(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(wilson_interval(k, n), (ref.low, ref.high), atol=1e-6)
    with pytest.raises(ValueError, match="n must be > 0"):
        wilson_interval(0, 0)


def test_converged_needs_a_final_error_below_the_threshold_and_no_fatal_status():
    assert converged(np.array([5.0, 0.4]), "not_converged", 0.5)
    assert not converged(np.array([5.0, 0.5]), "converged", 0.5)  # strictly below
    assert not converged(np.array([]), "converged", 0.5)
    for status in ("target_lost", "nonfinite", "out_of_distribution"):
        assert not converged(np.array([0.1]), status, 0.5)


def test_the_switch_frame_is_the_first_frame_in_phase_two():
    assert switch_frame(None) == -1
    assert switch_frame(np.array([1.0, 1.0, 2.0, 3.0])) == 2
    assert switch_frame(np.array([1.0, 1.4])) == -1
    assert switch_frame(np.array([1.0, 1.5])) == 1  # the 1 -> 2 switch, latched at >= 1.5
    net = {"phase_net": [1, 1, 2, 2], "phase_teacher": [1, 2, 2, 2]}
    assert switch_mismatch(net, n_iter=10)
    assert not switch_mismatch({"phase_net": [1, 2, 2], "phase_teacher": [1, 2, 2]}, 10)
    # both switch after the window: no mismatch inside it
    assert not switch_mismatch(net, n_iter=1)
    # one inside, one at the window's edge (frame n_iter is outside)
    assert switch_mismatch(net, n_iter=2) and not switch_mismatch(net, n_iter=1)
    # a network without RIVES phases never mismatches
    assert not switch_mismatch({"phase_net": [0, 0], "phase_teacher": [1, 2]})
    assert not switch_mismatch({})


def result(index, err_net, err_teacher, dq_net, dq_teacher, q_net, q_teacher, **kw):
    r = {"index": index, "err_net": np.array(err_net), "err_teacher": np.array(err_teacher),
         "status_net": "not_converged", "status_teacher": "not_converged", "converge_px": 1.0,
         "dq_net": np.array(dq_net, float), "dq_teacher": np.array(dq_teacher, float),
         "q_net": np.array(q_net, float), "q_teacher": np.array(q_teacher, float),
         "label_err": np.array([0.0]), "ood_max": 0.0}
    r.update(kw)
    return r


def test_the_task_summary_of_two_hand_made_tasks():
    # task 0: the network converges; its steps differ by (3, 4) 1e-6 then 0
    r0 = result(0, [9.0, 0.5], [9.0, 0.2], [[3e-6, 0], [0, 0]], [[0, 4e-6], [0, 0]],
                [[0, 0], [0.1, 0]], [[0, 0], [0.1, -0.3]], label_err=np.array([1e-3, -3e-3]),
                ood_max=0.2, ood_frames=0)
    # task 1: it does not (final 2 px), the teacher does; 3 steps of the network, 2 of the
    # teacher's: 2 compared
    r1 = result(1, [9.0, 2.0], [9.0, 0.9], [[1e-5, 0], [0, 0], [1.0, 1.0]], [[0, 0], [0, 0]],
                [[0, 0], [0, 0.2], [5.0, 5.0]], [[0, 0], [0, 0]], ood_max=1.5, ood_frames=3,
                label_err=np.array([]))
    m = summarize_tasks([r0, r1])
    assert m["tasks"] == 2
    assert m["convergence_rate"] == 0.5 and m["teacher_convergence_rate"] == 1.0
    # the step errors: (3e-6, -4e-6), (0, 0), (1e-5, 0), (0, 0)
    E = np.array([[3e-6, -4e-6], [0, 0], [1e-5, 0], [0, 0]])
    assert m["dq_step_error_rms_rad"] == pytest.approx(np.sqrt((9 + 16 + 100) * 1e-12 / 8))
    assert m["dq_step_error_max_rad"] == pytest.approx(1e-5)
    assert m["dq_step_error_median_abs_rad"] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(m["dq_step_error_by_joint"]["rms_rad"],
                               np.sqrt((E ** 2).mean(axis=0)))
    np.testing.assert_allclose(m["dq_step_error_by_joint"]["median_abs_rad"], [1.5e-6, 0.0])
    # within the chapter's 4e-6: 3e-6, 0, 0 of joint 0 (1e-5 is not); 4e-6 (at the bound), 0,
    # 0, 0 of joint 1
    np.testing.assert_allclose(m["dq_step_error_by_joint"]["within_chapter_fraction"],
                               [0.75, 1.0])
    assert m["dq_step_error_within_chapter_fraction"] == pytest.approx(7 / 8)
    assert m["dq_label_error_rms_rad"] == pytest.approx(np.sqrt(5e-6))
    assert m["dq_label_error_max_rad"] == pytest.approx(3e-3)
    # trajectories: max |q_net - q_teacher| over the compared frames: 0.3 and 0.2
    assert m["joint_traj_diff_median_rad"] == pytest.approx(0.25)
    assert m["joint_traj_diff_max_rad"] == pytest.approx(0.3)
    assert m["final_error_px_median"] == pytest.approx(1.25)
    assert m["ood_max"] == 1.5 and m["ood_tasks"] == 1
    assert m["switch_mismatches"] == 0
    assert m["failed_tasks"] == [1]


def test_bounded_integers_and_numbers_accept_their_edges_only():
    parse = int_in(2, 5)
    assert parse("2") == 2 and parse("5") == 5
    for bad in ("1", "6", "2.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)
    closed, opened = float_in(0.0, 1.0), float_in(0.0, 1.0, lo_open=True)
    assert closed("0") == 0.0 and closed("1") == 1.0 and opened("1e-9") == 1e-9
    for parse, bad in ((closed, "-1e-9"), (closed, "1.0000001"), (opened, "0"),
                       (closed, "nan"), (closed, "inf"), (opened, "x")):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)
    with pytest.raises(argparse.ArgumentTypeError, match=r"in \(0, 1\]"):
        opened("0")
    with pytest.raises(argparse.ArgumentTypeError, match=r"in \[0, 1\]"):
        closed("2")
    with pytest.raises(argparse.ArgumentTypeError, match=r"must be in \[2, 5\], got 6"):
        int_in(2, 5)("6")
    assert workers_arg("1") == 1 and workers_arg("1024") == 1024
    for bad in ("0", "1025"):
        with pytest.raises(argparse.ArgumentTypeError):
            workers_arg(bad)
