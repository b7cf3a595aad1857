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


@pytest.fixture(scope="session")
def ray_local():
    """ONE local Ray for the whole run (2 CPUs, 127.0.0.1, token auth), started by the first
    test that asks for it and shut down at the end. Its tests carry
    `pytest.mark.xdist_group("ray")` and the suite runs with `--dist loadgroup` (pyproject),
    so under pytest-xdist they all land in one worker process: still one Ray per run."""
    from experiments import parallel

    ray = parallel.ensure_ray(None, num_cpus=2)
    yield ray
    parallel.stop_ray()
