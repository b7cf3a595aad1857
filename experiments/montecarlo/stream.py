"""Outputs of a run: the trial stream (trials.jsonl), its fingerprint (run.json), the CSV.

Each finished trial is appended to `trials.jsonl` as one JSON line and flushed at once, so a
run killed at any moment loses only the trials in flight. The line is written with Python's
json (which keeps inf and nan as Infinity/NaN, so a row reads back exactly as it was). A
half-written last line (the kill hit the write) is dropped when the stream is read back.

`run.json` holds the run's fingerprint: everything that decides the trials' results (the
configurations, controllers, trial count, seed, loop, ...). `--resume` refuses a folder
whose fingerprint differs, and names the keys that differ.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from common.io import atomic_write_json, atomic_write_text, to_plain

STREAM_NAME = "trials.jsonl"
RUN_NAME = "run.json"
ROW_KEYS = ("config", "controller", "trial", "status")  # what every trial row has


class ResumeError(ValueError):
    """An output folder that cannot be resumed (missing, unreadable or another configuration)."""


def encode_row(row: dict) -> str:
    return json.dumps(to_plain(row), separators=(",", ":"))


class TrialStream:
    """Append-only trials.jsonl: one line per finished trial, flushed as it is written."""

    def __init__(self, path: Path, fresh: bool) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "w" if fresh else "a", encoding="utf-8")  # noqa: SIM115

    def append(self, row: dict) -> dict:
        """Write the row; return it as it reads back (the summary uses what the file holds)."""
        line = encode_row(row)
        self._f.write(line + "\n")
        self._f.flush()
        return json.loads(line)

    def close(self) -> None:
        self._f.close()


def read_stream(path: Path) -> list[dict]:
    """The rows of trials.jsonl; a torn last line is dropped (and cut from the file)."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    rows, good_end = [], 0
    for n, line in enumerate(lines):
        if not line:
            good_end += n < len(lines) - 1  # a blank line keeps its newline
            continue
        last = n == len(lines) - 1  # no newline after it: the write was cut
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            if last:
                break
            raise ResumeError(f"{path}:{n + 1}: not a JSON line ({e}); the file is damaged "
                              "beyond a torn last line") from e
        if last:
            break
        if not isinstance(row, dict):
            raise ResumeError(f"{path}:{n + 1}: not a trial row (a JSON "
                              f"{type(row).__name__}, not an object)")
        missing = [k for k in ROW_KEYS if k not in row]
        if missing:
            raise ResumeError(f"{path}:{n + 1}: not a trial row (no "
                              f"{', '.join(repr(k) for k in missing)})")
        if isinstance(row["trial"], bool) or not isinstance(row["trial"], int):
            raise ResumeError(f"{path}:{n + 1}: trial {row['trial']!r} is not a trial index")
        rows.append(row)
        good_end += len(line) + 1
    if good_end != len(text):
        atomic_write_text(path, text[:good_end])
    return rows


def drop_duplicates(path: Path, rows: list[dict], key) -> tuple[list[dict], list[str]]:
    """The rows with each trial once (its first row), and the keys that were repeated; a
    stream that held repeats is rewritten without them."""
    seen, out, repeated = set(), [], []
    for r in rows:
        k = key(r)
        if k in seen:
            repeated.append(k)
            continue
        seen.add(k)
        out.append(r)
    if repeated:
        atomic_write_text(path, "".join(encode_row(r) + "\n" for r in out))
    return out, repeated


def write_fingerprint(out_dir: Path, fingerprint: dict) -> None:
    atomic_write_json(out_dir / RUN_NAME, {"fingerprint": to_plain(fingerprint)})


def check_fingerprint(out_dir: Path, fingerprint: dict) -> None:
    """ResumeError unless out_dir was made by a run with this fingerprint."""
    path = out_dir / RUN_NAME
    if not path.is_file():
        raise ResumeError(f"--resume: {out_dir} holds no Monte Carlo run ({RUN_NAME} missing)")
    try:
        old = json.loads(path.read_text())["fingerprint"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ResumeError(f"--resume: {path} cannot be read ({e})") from e
    new = json.loads(json.dumps(to_plain(fingerprint)))
    if old != new:
        keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        detail = "; ".join(f"{k}: {_short(old.get(k))} there, {_short(new.get(k))} now"
                           for k in keys)
        raise ResumeError(f"--resume: {out_dir} was made with a different configuration "
                          f"({detail}); use another --out, or the same options")


def _short(v: Any) -> str:
    s = json.dumps(v)
    return s if len(s) <= 80 else s[:77] + "..."


CSV_FIELDS = (
    "config", "sweep_key", "sweep_value", "controller", "trial", "status", "converged",
    "initial_error_px", "final_error_px", "final_true_error_px", "iterations",
    "time_to_converge_s", "true_time_to_converge_s", "end_time_s",
    "wall_time_s", "torque_saturation_fraction", "max_jacobian_condition", "max_damping",
    "joint_limit_violated", "nan", "faults", "task_seed", "draws", "offset_norm_rad",
    "target_depth_m", "desired_q", "initial_offset", "intrinsics_error", "target_velocity_mps",
    "message",
)


def rows_to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        rr = dict(r)
        for k in ("faults", "desired_q", "initial_offset", "intrinsics_error",
                  "target_velocity_mps", "sweep_value"):
            if isinstance(rr.get(k), dict):
                rr[k] = ";".join(f"{a}@{b:.3f}" for a, b in rr[k].items())
            elif isinstance(rr.get(k), list | tuple):
                rr[k] = " ".join(f"{v:.5g}" if isinstance(v, float) else str(v) for v in rr[k])
        w.writerow(rr)
    return buf.getvalue()


# summary.json: JSON has no Infinity or NaN, and null already means "no data" (a median of
# no converged trial); a non-finite statistic (a p95 final error where more than 5 % of the
# trials never converged) is written as one of these strings, and read back as the float.
NONFINITE_TEXT = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _nonfinite_to_text(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _nonfinite_to_text(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nonfinite_to_text(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


def _text_to_nonfinite(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _text_to_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_text_to_nonfinite(v) for v in x]
    if isinstance(x, str) and x in NONFINITE_TEXT:
        return NONFINITE_TEXT[x]
    return x


def encode_summary(summary: dict) -> dict:
    """The summary as summary.json holds it: plain JSON, non-finite floats as NONFINITE_TEXT."""
    return _nonfinite_to_text(to_plain(summary))


def read_summary(path: Path) -> dict:
    """summary.json read back: the strings of NONFINITE_TEXT are floats again."""
    return _text_to_nonfinite(json.loads(Path(path).read_text(encoding="utf-8")))


def write_outputs(out_dir: Path, rows: list[dict], summary: dict, final: bool) -> None:
    from common.io import atomic_write_json, atomic_write_text
    from experiments.report_montecarlo import format_table

    rows = sorted(rows, key=lambda r: (r["config"], r["controller"], r["trial"]))
    atomic_write_text(out_dir / "trials.csv", rows_to_csv(rows))
    atomic_write_json(out_dir / "summary.json", encode_summary(summary))
    atomic_write_text(out_dir / "summary.txt", format_table(summary) + "\n")
    if final:
        from experiments.report_montecarlo import write_figures

        write_figures(out_dir, rows, summary)


