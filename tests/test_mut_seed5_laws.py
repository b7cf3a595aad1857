"""The laws: the real gaps among the survivors of the fresh seed-5 mutation sample
(docs/mutation.md, "vision/, laws and diagrams/: fresh seed 5"): which laws declare that
they need no ground-truth pose error, the adaptive gain of an empty error, the task error
2 1/2-D hands to an adaptive schedule, and the inverse maps a taught network passes to the
2 1/2-D and partitioned twists (their arguments and their use), against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.base import DIAG_INDEX, Observation, needs_pose_error
from controllers.gain_schedule import GainSchedule
from controllers.ibvs import IbvsLaw
from controllers.ibvs2half import Ibvs2HalfLaw, point_translation_inverse
from controllers.partitioned import XY_COLUMNS, Z_COLUMNS, PartitionedLaw
from vision.interaction import interaction_matrix
from vision.marks import observe_marks
from vision.transforms import make_pose


def _frame(case_task, X_TC):
    """The case study's marks seen from X_TC and from the desired pose (all visible)."""
    cam, p = case_task.camera, case_task.p_TM
    uv, Z, vis = observe_marks(cam, X_TC, np.eye(4), p)
    uv_d, Z_d, _ = observe_marks(cam, case_task.X_TCd, np.eye(4), p)
    assert vis.all()
    return Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis, q=np.zeros(6)), Z_d


def _diag():
    return np.zeros(len(DIAG_INDEX))


def _lam(x, l0, linf, lp0):
    """ViSP's lambda(x), written out."""
    return (l0 - linf) * math.exp(-lp0 * x / (l0 - linf)) + linf


def test_laws_that_declare_no_pose_error_are_given_none(case_task, kin):
    cam, Z = case_task.camera, np.full(8, 0.5)
    for law in (IbvsLaw(cam, kin, Z, 0.02), Ibvs2HalfLaw(cam, kin, Z, 0.02),
                PartitionedLaw(cam, kin, Z, 0.02)):
        assert needs_pose_error(law) is False, law.name

    class Undeclared:  # a law that says nothing is given the pose error
        name = "undeclared"

    assert needs_pose_error(Undeclared()) is True


def test_the_adaptive_gain_of_an_empty_error_is_lambda_0():
    """||e||_inf of no components is 0 (the max over an empty set of |e_i| >= 0), so the
    gain is lambda(0) = lambda_0 = 4, not lambda(1) ~ 0.40."""
    s = GainSchedule("adaptive", lambda_0=4.0, lambda_inf=0.4, lambda_prime_0=30.0)
    assert s(np.zeros(0)) == pytest.approx(4.0, abs=1e-15)
    assert s(np.zeros((0, 2))) == pytest.approx(4.0, abs=1e-15)
    assert s(np.array([0.0, -1.0])) == pytest.approx(_lam(1.0, 4.0, 0.4, 30.0), rel=1e-12)


def test_ibvs2half_feeds_its_schedule_the_log_depth_ratio(case_task, kin):
    """A pure retreat of 0.25 m along the optical axis: theta u = 0, and the largest task
    error component is the reference mark's log(Z / Z*) (~0.4, by hand below). The twist is
    linear in the gain, so the adaptive law's twist is lambda(||e||_inf) times the twist of
    the constant law with gain 1."""
    X_TC = case_task.X_TCd @ make_pose(np.eye(3), np.array([0.0, 0.0, -0.25]))
    obs, Z_d = _frame(case_task, X_TC)
    cam = case_task.camera
    xy, xy_d = cam.to_normalized(obs.uv), cam.to_normalized(obs.uv_desired)
    r = int(np.argmin(np.linalg.norm(xy_d - xy_d.mean(axis=0), axis=1)))
    log_ratio = math.log(obs.Z[r] / Z_d[r])
    x_inf = max(abs(log_ratio), *np.abs(xy[r] - xy_d[r]))
    assert x_inf == abs(log_ratio) > 0.2  # the depth term is the one that counts here
    l0, linf, lp0 = 4.0, 0.4, 3.0
    sched = GainSchedule("adaptive", lambda_0=l0, lambda_inf=linf, lambda_prime_0=lp0)
    V = Ibvs2HalfLaw(cam, kin, Z_d, case_task.period_s, gain_schedule=sched).twist(obs, _diag())
    V1 = Ibvs2HalfLaw(cam, kin, Z_d, case_task.period_s, gain=1.0).twist(obs, _diag())
    assert np.linalg.norm(V1[:3]) > 0.1
    np.testing.assert_allclose(V, _lam(x_inf, l0, linf, lp0) * V1, rtol=1e-9, atol=1e-12)


def _rotated_pose(case_task):
    R = Rotation.from_rotvec([0.08, -0.12, 0.3]).as_matrix()
    return case_task.X_TCd @ make_pose(R, np.array([0.02, -0.015, -0.05]))


def test_ibvs2half_hands_the_point_map_the_reference_marks_x_y_z(case_task, kin):
    """point_map(x, y, Z) of the reference mark (by hand: the mark nearest the desired
    centroid); the map it returns is the L_v^-1 applied, so twice the analytic map gives
    twice the translation and the same rotation."""
    obs, Z_d = _frame(case_task, _rotated_pose(case_task))
    cam = case_task.camera
    xy, xy_d = cam.to_normalized(obs.uv), cam.to_normalized(obs.uv_desired)
    r = int(np.argmin(np.linalg.norm(xy_d - xy_d.mean(axis=0), axis=1)))
    calls = []

    def point_map(*args):
        calls.append(args)
        return 2.0 * point_translation_inverse(*args)

    law = Ibvs2HalfLaw(cam, kin, Z_d, case_task.period_s, gain=1.5)
    V = law.twist(obs, _diag(), point_map)
    assert len(calls) == 1 and len(calls[0]) == 3
    np.testing.assert_allclose(calls[0], [xy[r, 0], xy[r, 1], obs.Z[r]], rtol=1e-12)
    V0 = law.twist(obs, _diag())
    np.testing.assert_allclose(V[:3], 2.0 * V0[:3], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(V[3:], V0[3:], rtol=1e-12, atol=1e-15)


def test_partitioned_applies_the_xy_map_it_is_given(case_task, kin):
    """xy_map(obs) -> M (4, 2M) replaces L_xy^+ on the compensated error: M = 0.5 L_xy^+
    (numpy's pseudo-inverse of the hand-checked interaction matrix's xy columns) halves the
    four xy components and leaves (v_z, w_z)."""
    obs, Z_d = _frame(case_task, _rotated_pose(case_task))
    cam = case_task.camera
    law = PartitionedLaw(cam, kin, Z_d, case_task.period_s)
    L_xy = interaction_matrix(obs.uv, obs.Z, cam)[:, XY_COLUMNS]
    seen = []

    def xy_map(o):
        seen.append(o)
        return 0.5 * np.linalg.pinv(L_xy)

    V = law.twist(obs, _diag(), xy_map)
    V0 = law.twist(obs, _diag())
    assert len(seen) == 1 and seen[0] is obs
    assert np.abs(V0[XY_COLUMNS]).max() > 1e-3
    np.testing.assert_allclose(V[XY_COLUMNS], 0.5 * V0[XY_COLUMNS], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(V[Z_COLUMNS], V0[Z_COLUMNS], rtol=1e-12, atol=1e-15)
