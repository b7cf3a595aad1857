"""compare's Fig. 14 (experiments.report_ann.figure_joint_diff): two panels, both drawn (a
third, empty panel had crept in with Fig. 10's per-joint panel), the median curve against
hand values."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from experiments.report_ann import figure_joint_diff  # noqa: E402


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
