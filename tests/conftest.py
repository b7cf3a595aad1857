"""Shared fixtures: one kinematics object and the case-study task per test session.

Hypothesis runs under the "ci" profile unless HYPOTHESIS_PROFILE names another: derandomized
(the same examples on every run and on every machine, so a red test is reproducible and a
green one stays green), no example database, no deadline (the machine is shared). The "dev"
profile draws fresh random examples: `HYPOTHESIS_PROFILE=dev pytest tests/test_fuzz.py`;
"mutation" (tools/mutation.py) runs 5 examples per property. Tests with their own
max_examples take min(theirs, the profile's), see test_vision_scenes.SETTINGS.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("MPLBACKEND", "Agg")

settings.register_profile(
    "ci", derandomize=True, database=None, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, suppress_health_check=[HealthCheck.too_slow])
# tools/mutation.py: derandomized like "ci", but few examples, since every mutant reruns them.
settings.register_profile("mutation", parent=settings.get_profile("ci"), max_examples=5)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Hypothesis also mixes literals found in the loaded local modules (the project's and the
# test files) into its draws, so even derandomized examples depend on which test files were
# collected: `pytest tests/test_fuzz.py` and the whole suite (or a mutation run) would test
# different examples. Keep only its built-in constants, so an example is a function of the
# test alone. (Private API: if it moves, this silently does nothing and only that
# reproducibility across selections is lost.)
try:
    from hypothesis.internal.conjecture import providers as _providers

    _providers._get_local_constants = lambda: _providers._local_constants
except (ImportError, AttributeError):  # pragma: no cover
    pass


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

    ray = parallel.ensure_ray("local", num_cpus=2)  # never a head `ray start` left running
    yield ray
    parallel.stop_ray()
