"""compare's Figs. 13 and 14 (experiments.report_ann.figure_targets, figure_joint_diff): two
panels each, both drawn (a third, empty panel had crept into both with Fig. 10's per-joint
panel), the curves against hand values."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from experiments.report_ann import figure_joint_diff, figure_targets  # noqa: E402


def test_fig14_has_two_drawn_panels_and_the_median_task_curve():
    n = 80

    def run(d):  # the network's joints drift from the teacher's by d rad per iteration
        return {"q_net": np.outer(np.arange(n), np.full(6, d)), "q_teacher": np.zeros((n, 6))}

    fig = figure_joint_diff(run(1e-6), [run(1e-6), run(2e-6), run(4e-6)], "rives")
    assert len(fig.axes) == 2 and all(ax.has_data() for ax in fig.axes)
    assert len(fig.axes[0].get_lines()) == 7  # q1..q6 and the 60-iteration mark
    median = fig.axes[1].get_lines()[0]
    y = median.get_ydata()
    np.testing.assert_allclose(y[1:], 2e-6 * np.arange(1, n), rtol=1e-12)
    assert y[0] == 1e-12  # zero, floored for the log axis


def test_fig13_has_two_drawn_panels_one_curve_per_task():
    n = 30
    res = [{"err_net": np.full(n, 10.0 / (i + 1)), "pose_net": np.full((n, 6), 0.01 * (i + 1))}
           for i in range(3)]
    fig = figure_targets(res, max_tasks=2)
    assert len(fig.axes) == 2 and all(ax.has_data() for ax in fig.axes)
    err = [ln.get_ydata() for ln in fig.axes[0].get_lines()[:2]]
    np.testing.assert_allclose(err, [np.full(n, 10.0), np.full(n, 5.0)])
    pose = fig.axes[1].get_lines()
    assert len(pose) == 2  # max_tasks of them
    np.testing.assert_allclose(pose[1].get_ydata(), np.full(n, 0.02 * np.sqrt(6)), rtol=1e-12)
