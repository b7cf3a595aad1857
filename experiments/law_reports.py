"""Per-law reporting hooks: the extra metrics and figures a law's runs get.

`run_scenario` asks `law_report(name)` (name: the law's `phase_logic` if it has one, else the
controller's name) and calls what it finds, so no command branches on a controller's name. A
law without an entry gets the common metrics and figures only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from simulation.task import ServoTask
from vision.camera import PinholeCamera


@dataclass(frozen=True)
class LawReport:
    metrics: Callable[[dict, float], dict]  # (logs, period_s) -> metrics.json additions
    figures: Callable[[Path, ServoTask, dict, str, PinholeCamera], list[Path]]


def _rives() -> LawReport:
    from experiments.report_rives import rives_metrics, write_rives_figures

    return LawReport(metrics=rives_metrics, figures=write_rives_figures)


LAW_REPORTS: dict[str, Callable[[], LawReport]] = {"rives": _rives}


def law_report(name: str) -> LawReport | None:
    """The reporting hook of law `name`, or None."""
    make = LAW_REPORTS.get(name)
    return make() if make is not None else None
