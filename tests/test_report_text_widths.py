"""Printed study lines that must say what ran: the Monte Carlo table's columns stay aligned
for any controller name, and compare's step-error window is the rollout's when --steps is
shorter than the chapter's 60 iterations (found by a README audit, 2026-12-17)."""

from __future__ import annotations

from experiments.report_ann import format_compare
from experiments.report_montecarlo import COLUMNS, format_rows
from tests.test_gaps_compare_training import _compare_metrics


def _stats(converged: int) -> dict:
    return {"trials": 10, "converged": converged, "convergence_rate": converged / 10,
            "failures": {}, "fault_flags": {}}


def test_every_row_of_the_table_starts_its_cells_where_the_header_does():
    lines = format_rows({"ibvs": _stats(9), "partitioned": _stats(10), "ibvs2half": _stats(8)})
    head, rows = lines[0], lines[1:]
    first_cell = head.index(COLUMNS[0][0])  # the first column's title, right-aligned
    name_w = len("partitioned") + 1  # the longest name and a space
    assert head.startswith("controller".ljust(name_w)) and first_cell >= name_w
    for row, name in zip(rows, ("ibvs", "partitioned", "ibvs2half"), strict=True):
        assert row.startswith(name.ljust(name_w))
        assert row.endswith("  none")  # no failures: the failures column follows the cells
        assert len(row) - len("  none") == len(head) - len("  failures")


def test_a_short_table_keeps_the_ten_character_name_column():
    head = format_rows({"ibvs": _stats(9)})[0]
    assert head.startswith("controller" + COLUMNS[0][0].rjust(13))


def test_compare_says_the_window_it_measured():
    def step_line(m):
        return next(x for x in format_compare(m).split("\n") if x.startswith("dq step error  "))

    assert step_line(_compare_metrics()).endswith("over 60 iterations (chapter: 4e-6)")
    assert step_line({**_compare_metrics(), "rollout_steps": 30}).endswith(
        "over 30 iterations (chapter: 4e-6)")
    assert step_line({**_compare_metrics(), "rollout_steps": 250}).endswith(
        "over 60 iterations (chapter: 4e-6)")
