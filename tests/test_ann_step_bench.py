"""benchmarks/ann_step.py's network core times the map the law applies: the shipped joint
network on q2..q5 with the exact wrist roll G(q6) and the law's Newton step, against the
analytic map it stands for (J_C^-1 L^+ e) and the law's own command."""

import dataclasses

import numpy as np
import pytest

from benchmarks.ann_step import analytic_core, network_cores
from common.paths import PROJECT_ROOT
from controllers.ann.law import AnnLaw
from experiments.training.patterns import make_teacher
from models.kinematics import PumaKinematics
from simulation.build import resolve_task
from simulation.kinematic_loop import rollout
from simulation.scenario import load_scenario


@pytest.fixture(scope="module")
def setting():
    kin = PumaKinematics()
    base = load_scenario("case_study")
    task = resolve_task(base, kin)
    teacher = make_teacher(base, "ibvs", task, kin)
    frames = []
    rollout(task, teacher, kin, steps=12, on_frame=lambda k, o, c: frames.append(o))
    path = PROJECT_ROOT / "controllers/ann/ibvs_taught.pt"
    laws = {n: AnnLaw.from_checkpoint(path, task.camera, kin, task.period_s, task.num_points,
                                      newton_steps=n) for n in (0, 1)}
    return kin, task, frames, laws


@pytest.mark.parametrize("dq6", [0.0, 0.3])
def test_network_core_is_the_laws_map_and_near_the_analytic_one(setting, dq6):
    kin, task, frames, laws = setting
    o = frames[10]
    o = dataclasses.replace(o, q=o.q + np.array([0, 0, 0, 0, 0, dq6]))
    assert abs(o.q[5]) > 1.0  # the wrist roll factor G(q6) is far from the identity here
    ref = analytic_core(o, kin, task.camera, laws[1].gain)  # J_C^-1 L^+ e, rad/s
    for law in laws.values():
        one, batch = network_cores(law, law.model, task.camera, law.gain, o, [frames[3], o])
        a = one()
        # the image network's ~1 % error; without G(q6) or with q6 learned it is > 50 %
        assert np.linalg.norm(a - ref) < 0.03 * np.linalg.norm(ref)
        np.testing.assert_allclose(batch()[1], a, rtol=1e-4, atol=1e-8)  # torch vs numpy
        # the law's command (no limit clamps at this frame) is the same map
        np.testing.assert_allclose(law.command(o, law.initial_memory()).qdot, a,
                                   rtol=1e-9, atol=1e-12)
    a0 = network_cores(laws[1], laws[1].model, task.camera, laws[1].gain, o, [o],
                       newton_steps=0)[0]()
    assert np.allclose(a0, laws[0].command(o, laws[0].initial_memory()).qdot, rtol=1e-9,
                       atol=1e-12)
    assert not np.allclose(a0, laws[1].command(o, laws[1].initial_memory()).qdot, rtol=1e-6,
                           atol=0)  # the Newton step changes the command


def test_time_laws_runs_a_partitioned_taught_checkpoint_by_its_teachers_phase():
    """A partitioned-taught network runs its teacher's own twist (the law needs the analytic
    teacher); its steps are grouped under the teacher's name, and it has no IBVS core."""
    from benchmarks.ann_step import time_laws

    base = load_scenario("partitioned")
    t = time_laws(str(PROJECT_ROOT / "controllers/ann/partitioned_taught.pt"), base,
                  "partitioned", batch=4, repeats=3)
    assert list(t["step_time_by_phase"]) == ["partitioned"]
    ph = t["step_time_by_phase"]["partitioned"]
    assert ph["frames"] == 250 and ph["ann_us"] > 0 and ph["teacher_us"] > 0
    assert t["newton_steps"] == base.controller.ann.newton_steps == 1
    assert "core_time_ann_us" not in t
