"""The adaptive gain (controllers/gain_schedule.py) against ViSP's formula written out, and its
use by every analytic law (controller.gain_schedule: adaptive).

ViSP (vpAdaptiveGain::initStandard, value_const): lambda(x) = a exp(-b x) + c with
a = lambda_0 - lambda_inf, b = lambda'_0 / a, c = lambda_inf, x = ||e||_inf."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.base import Observation
from controllers.gain_schedule import GainSchedule, adaptive_gain, constant, schedule_or_constant
from controllers.ibvs import IbvsLaw
from controllers.pbvs import PbvsLaw
from controllers.rives import RivesLaw, rotation_twist
from simulation.build import make_law
from simulation.scenario import ScenarioError, load_scenario
from vision.marks import observe_marks
from vision.transforms import invert_pose

ADAPTIVE = GainSchedule("adaptive", lambda_0=4.0, lambda_inf=0.4, lambda_prime_0=30.0)


def test_adaptive_gain_matches_visps_formula_at_hand_computed_points():
    # lambda(0) = lambda_0; lambda(0.1) = 3.6 exp(-30 * 0.1 / 3.6) + 0.4 = 1.96455355...
    assert adaptive_gain(0.0, 4.0, 0.4, 30.0) == pytest.approx(4.0, abs=1e-12)
    assert adaptive_gain(0.1, 4.0, 0.4, 30.0) == pytest.approx(1.9645535506, abs=1e-9)
    assert adaptive_gain(1e3, 4.0, 0.4, 30.0) == pytest.approx(0.4, abs=1e-12)
    # The slope at zero is -lambda'_0 (central difference).
    h = 1e-6
    slope = (adaptive_gain(h, 4.0, 0.4, 30.0) - adaptive_gain(-h, 4.0, 0.4, 30.0)) / (2 * h)
    assert slope == pytest.approx(-30.0, rel=1e-6)
    # lambda_0 = lambda_inf: the constant (ViSP sets b = 0).
    assert adaptive_gain(0.7, 2.5, 2.5, 30.0) == 2.5


def test_the_schedule_reads_the_infinity_norm_and_a_constant_one_ignores_the_error():
    e = np.array([0.05, -0.1, 0.02])
    assert ADAPTIVE(e) == pytest.approx(1.9645535506, abs=1e-9)
    assert ADAPTIVE(-e) == pytest.approx(1.9645535506, abs=1e-9)
    const = GainSchedule("constant", 3.0)
    assert const(e) == 3.0 and const(100 * e) == 3.0


@pytest.mark.parametrize("kw,what", [({"kind": "fast"}, "gain schedule 'fast'"),
                                     ({"lambda_0": 0.0}, "lambda_0"),
                                     ({"lambda_inf": -1.0}, "lambda_inf"),
                                     ({"lambda_prime_0": float("nan")}, "lambda_prime_0")])
def test_bad_schedule_parameters_are_refused_by_name(kw, what):
    with pytest.raises(ValueError, match=what):
        GainSchedule(**{"kind": "adaptive", **kw})


def _obs(task, kin, q):
    uv, Z, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT0, task.p_TM)
    return Observation(uv=uv, uv_desired=task.uv_desired, Z=Z, visible=vis, q=q)


def test_ibvs_with_the_adaptive_schedule_scales_its_twist_by_lambda_of_the_image_error(
        case_task, kin):
    """Same frame, same law: V_adaptive = (lambda(x) / gain) V_constant with
    x = max |uv - uv*| / f (the normalized image error's infinity norm)."""
    obs = _obs(case_task, kin, case_task.q0)
    T, Zd, cam = case_task.period_s, case_task.Z_desired, case_task.camera
    const = IbvsLaw(cam, kin, Zd, T, gain=2.0)
    adapt = IbvsLaw(cam, kin, Zd, T, gain=2.0, gain_schedule=ADAPTIVE)
    d = np.zeros(8)
    V_c = const.twist(obs, d)
    V_a = adapt.twist(obs, d)
    x = float(np.max(np.abs(obs.uv - obs.uv_desired) / [cam.fx, cam.fy]))
    lam = 3.6 * math.exp(-30.0 * x / 3.6) + 0.4
    np.testing.assert_allclose(V_a, V_c * lam / 2.0, rtol=1e-9, atol=1e-12)
    assert 0.4 < lam < 4.0  # the case study's error is in the schedule's transition


def test_rives_phase1_and_pbvs_use_the_schedule_on_their_own_task_error(case_task, kin):
    obs = _obs(case_task, kin, case_task.q0)
    T, Zd, cam = case_task.period_s, case_task.Z_desired, case_task.camera
    # RIVES phase 1: w = -lambda(||phi1||_inf) phi1 with phi1 the rotational task (rad).
    from controllers.base import frame_observation

    fobs = frame_observation(obs.uv, obs.uv_desired, obs.Z, obs.visible, obs.q)
    law_c = RivesLaw(cam, kin, Zd, T, gain=2.0)
    law_a = RivesLaw(cam, kin, Zd, T, gain=2.0, gain_schedule=ADAPTIVE)
    V_c, _ = law_c.camera_twist(fobs, law_c.initial_memory(), np.zeros(8))
    V_a, _ = law_a.camera_twist(fobs, law_a.initial_memory(), np.zeros(8))
    phi1 = -V_c[3:] / 2.0
    lam = 3.6 * math.exp(-30.0 * float(np.max(np.abs(phi1))) / 3.6) + 0.4
    np.testing.assert_allclose(V_a, rotation_twist(phi1, lam), rtol=1e-9, atol=1e-12)
    # PBVS with the true pose: V = -lambda(||e||_inf) e, e = [p_CdC (m), theta u (rad)].
    e = np.array([0.02, -0.01, 0.03, 0.05, -0.02, 0.1])
    pobs = Observation(uv=obs.uv, uv_desired=obs.uv_desired, Z=obs.Z, visible=obs.visible,
                       q=obs.q, camera_pose_error=e)
    law = PbvsLaw(cam, kin, Zd, T, case_task.p_TM, invert_pose(case_task.X_TCd), gain=2.0,
                  pose="ground_truth", gain_schedule=ADAPTIVE)
    V, _ = law.twist(pobs, law.initial_memory(), np.zeros(8))
    lam = 3.6 * math.exp(-30.0 * 0.1 / 3.6) + 0.4
    np.testing.assert_allclose(V, -lam * e, rtol=1e-12)


@pytest.mark.parametrize("name", ["ibvs", "rives", "pbvs", "ibvs2half", "partitioned"])
def test_scenario_gain_schedule_reaches_every_analytic_law(name, kin):
    s = load_scenario("case_study", [f"controller.name={name}",
                                     "controller.gain_schedule=adaptive",
                                     "controller.adaptive.lambda_0=6",
                                     "controller.adaptive.lambda_inf=1",
                                     "controller.adaptive.lambda_prime_0=12"])
    from simulation.build import resolve_task

    law = make_law(s, resolve_task(s, kin), kin)
    sched = law.schedule
    assert sched.adaptive and (sched.lambda_0, sched.lambda_inf, sched.lambda_prime_0) == (
        6.0, 1.0, 12.0)
    const = make_law(load_scenario("case_study", [f"controller.name={name}"]),
                     resolve_task(s, kin), kin)
    assert const.schedule is None or not const.schedule.adaptive


@pytest.mark.parametrize("item,key", [("controller.gain_schedule=fast", "controller.gain_schedule"),
                                      ("controller.adaptive.lambda_0=0",
                                       "controller.adaptive.lambda_0"),
                                      ("controller.adaptive.lambda_prime_0=-1",
                                       "controller.adaptive.lambda_prime_0")])
def test_bad_schedule_keys_name_the_key(item, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario("case_study", [item])


def test_rives_phase2_scales_its_whole_twist_by_lambda_of_the_rotational_task(case_task, kin):
    """Phase 2: V = -lambda [beta grad; phi1] with lambda = lambda(||phi1||_inf)."""
    from controllers.base import frame_observation
    from controllers.rives import RivesMemory

    obs = _obs(case_task, kin, case_task.q0)
    fobs = frame_observation(obs.uv, obs.uv_desired, obs.Z, obs.visible, obs.q)
    T, Zd, cam = case_task.period_s, case_task.Z_desired, case_task.camera
    law_c = RivesLaw(cam, kin, Zd, T, gain=2.0)
    law_a = RivesLaw(cam, kin, Zd, T, gain=2.0, gain_schedule=ADAPTIVE)
    mem = law_c.initial_memory()
    RivesMemory(mem).phase = 2.0
    V_c, _ = law_c.camera_twist(fobs, mem.copy(), np.zeros(8))
    V_a, _ = law_a.camera_twist(fobs, mem.copy(), np.zeros(8))
    phi1 = -V_c[3:] / 2.0
    lam = 3.6 * math.exp(-30.0 * float(np.max(np.abs(phi1))) / 3.6) + 0.4
    np.testing.assert_allclose(V_a, V_c * lam / 2.0, rtol=1e-9, atol=1e-12)


def test_a_law_keeps_its_own_gain_unless_the_schedule_is_adaptive():
    # None and a constant schedule of another gain both mean the law's own gain (2 1/s).
    for given in (None, constant(7.0)):
        s = schedule_or_constant(given, 2.0)
        assert s.kind == "constant" and s(np.array([0.3, -5.0])) == 2.0
    assert schedule_or_constant(ADAPTIVE, 2.0) is ADAPTIVE
    assert schedule_or_constant(ADAPTIVE, 2.0)(np.array([0.1])) == pytest.approx(1.96455355)
