"""RIVES's deferred phase-3 frame (no F read: issue 25's lean loop) keeps the faults and
the choice of the non-deferred frame (written from the laws' seed-6 mutation sample,
docs/mutation.md): a spurious equilibrium being recovered from is flagged whether F was
read or not, and `base.reads_fundamental` is the law's own answer when it has one."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import DIAG_INDEX, Fault, Observation, faults_of, reads_fundamental
from controllers.ibvs import IbvsLaw
from controllers.rives import MEMORY
from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario


@pytest.fixture(scope="module")
def rives(kin):
    s = load_scenario("rives")
    task = resolve_task(s, kin)
    return make_law(s, task, kin), task


def _phase3_memory(law, recovering: float) -> np.ndarray:
    memory = np.array(law.initial_memory(), dtype=float)
    memory[MEMORY.index("phase")] = 3.0
    memory[MEMORY.index("recovering")] = recovering
    memory[MEMORY.index("frame")] = 40.0
    return memory


def _obs(task, deferred: bool) -> Observation:
    n = task.num_points
    return Observation(uv=task.uv_desired + 3.0, uv_desired=task.uv_desired,
                       Z=np.full(n, 0.5), visible=np.ones(n, bool), q=task.q0,
                       epipolar_deferred=deferred)


@pytest.mark.parametrize("recovering, flagged", [(1.0, True), (0.0, False)])
def test_a_deferred_phase_3_frame_flags_a_spurious_equilibrium_as_a_read_one_does(
        rives, recovering, flagged):
    law, task = rives
    memory = _phase3_memory(law, recovering)
    assert not law.reads_fundamental(memory)
    out = {}
    for deferred in (True, False):
        diag = np.zeros(len(DIAG_INDEX))
        twist, new_memory = law.camera_twist(_obs(task, deferred), memory, diag)
        out[deferred] = (twist, new_memory, diag)
        assert bool(faults_of(diag) & Fault.SPURIOUS_EQUILIBRIUM) is flagged
        assert diag[DIAG_INDEX["phase"]] == 3
        assert new_memory[MEMORY.index("frame")] == 41.0
    # phase 3 is IBVS: the same twist whether or not F was read (F is all zeros here)
    np.testing.assert_allclose(out[True][0], out[False][0], rtol=0, atol=1e-12)


def test_reads_fundamental_is_the_laws_own_answer_else_whether_it_needs_f(rives, kin):
    law, task = rives
    assert reads_fundamental(law, law.initial_memory()) is True  # phase 1 reads F
    assert reads_fundamental(law, _phase3_memory(law, 0.0)) is False
    s = load_scenario("case_study")
    ibvs = make_law(s, resolve_task(s, kin), kin)
    assert isinstance(ibvs, IbvsLaw)
    assert not hasattr(ibvs, "reads_fundamental")
    assert reads_fundamental(ibvs, np.zeros(1)) is False  # IBVS never reads F
