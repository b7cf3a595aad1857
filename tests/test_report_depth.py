"""experiments/report_depth.py on hand-made Monte Carlo rows: the table's numbers by hand."""

from __future__ import annotations

import json

from experiments.report_depth import main


def _folder(tmp_path, name, rows):
    d = tmp_path / name
    d.mkdir()
    (d / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return d


def _row(controller, src, converged, p50, p95, it=50, status="converged"):
    return {"controller": controller, "sweep_value": src, "converged": converged,
            "status": status, "depth_rel_err_p50": p50, "depth_rel_err_p95": p95,
            "iterations": it, "final_true_error_px": 0.3}


def test_table_pools_folders_by_label_and_renames_controllers(tmp_path, capsys):
    a = _folder(tmp_path, "a", [_row("ibvs", True, True, 0.0, 0.0),
                                _row("ibvs", "estimated", True, 0.01, 0.02),
                                _row("ibvs", "estimated", False, 0.03, 0.08, None,
                                     "target_lost")])
    b = _folder(tmp_path, "b", [_row("ann", "estimated", True, 0.002, 0.004, 60)])
    out = tmp_path / "fig.png"
    assert main([str(out), f"{a}:combined", f"{b}:combined:ann_ibvs"]) == 0
    text = capsys.readouterr().out
    # ibvs estimated: 1 of 2 converged; medians of (0.01, 0.03) and (0.02, 0.08); worst 0.08.
    assert ("| combined | ibvs | estimated | 2 | 50.0 % (target_lost) | 0.300 | 50 | "
            "2.00 % / 5.00 % / 8.00 % |") in text
    assert ("| combined | ann_ibvs | estimated | 1 | 100.0 % | 0.300 | 60 | "
            "0.20 % / 0.40 % / 0.40 % |") in text
    assert out.stat().st_size > 1000


def test_usage_and_missing_folder_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "x.png")]) == 2
    assert main([str(tmp_path / "x.png"), str(tmp_path / "nope")]) == 2
    assert "trials.jsonl does not exist" in capsys.readouterr().err
