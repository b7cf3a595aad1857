"""Shared fixtures: one kinematics object and the case-study task per test session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def kin():
    from models.kinematics import PumaKinematics

    return PumaKinematics()


@pytest.fixture(scope="session")
def case_study():
    from simulation.scenario import load_scenario

    return load_scenario("case_study")


@pytest.fixture(scope="session")
def case_task(case_study, kin):
    from simulation.build import resolve_task

    return resolve_task(case_study, kin)
