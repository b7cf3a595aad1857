"""The case study's joint trajectories match the reference frozen before the speed work.

tests/data/case_study_reference.npz was written by tests/data/make_case_study_reference.py
from the code before issue 12's refactor (Drake loop and kinematic fast path, IBVS and RIVES,
noiseless and with pixel noise). A faster per-frame path must not change them: 1e-9 rad.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"
TOL_RAD = 1e-9


def _generator():
    spec = importlib.util.spec_from_file_location(
        "make_case_study_reference", DATA / "make_case_study_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def now() -> dict[str, np.ndarray]:
    return _generator().reference()


@pytest.fixture(scope="module")
def stored() -> dict[str, np.ndarray]:
    with np.load(DATA / "case_study_reference.npz") as f:
        return {k: f[k] for k in f.files}


def test_reference_has_every_trajectory(now, stored):
    assert sorted(now) == sorted(stored)
    for key in stored:
        assert now[key].shape == stored[key].shape, key


@pytest.mark.parametrize("controller", ["ibvs", "rives"])
@pytest.mark.parametrize("run", ["drake_q", "kinematic_q", "kinematic_noisy_q"])
def test_joint_trajectory_unchanged(now, stored, controller, run):
    key = f"{controller}_{run}"
    assert np.all(np.isfinite(now[key]))
    assert np.max(np.abs(now[key] - stored[key])) <= TOL_RAD, key


@pytest.mark.parametrize("controller", ["ibvs", "rives"])
def test_camera_rate_commands_unchanged(now, stored, controller):
    key = f"{controller}_drake_command"
    scale = max(1.0, float(np.max(np.abs(stored[key]))))
    assert np.max(np.abs(now[key] - stored[key])) <= TOL_RAD * scale, key


def test_trajectories_move(stored):
    """The reference is a real servo run, not a frozen arm (guards a vacuous comparison)."""
    for controller in ("ibvs", "rives"):
        q = stored[f"{controller}_drake_q"]
        assert np.max(np.abs(q[-1] - q[0])) > 0.05
