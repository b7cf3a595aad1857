"""Runtime faults: each ends or degrades a run with a named cause and its time, never NaN.

Closed-loop cases run the Drake loop (simulation.simulate.simulate_task) on short variants
of the case study; the references are independent (the logged visibility, the effort limits,
the joint limits, singular values of J_C, x^T F x from poses).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.base import DIAG_INDEX, Command, Fault, Observation
from controllers.ibvs import IbvsLaw
from models.puma560 import DH_TABLE, EFFORT_LIMITS, VELOCITY_LIMITS
from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario
from simulation.simulate import DIVERGENCE_RATIO, simulate_task
from vision.epipolar import fundamental_from_poses
from vision.marks import observe_marks
from vision.transforms import make_pose, rotation_from_rpy

LOGGED = ("state", "command", "diagnostics", "uv", "torque", "fundamental", "epipolar_status")


def run(name: str, overrides: list[str], kin, law=None, stop_after: float | None = 0.1,
        epipolar: bool | None = True):
    """epipolar=True: F is estimated and logged whatever the law (see build_servo_diagram)."""
    s = load_scenario(name, overrides)
    task = resolve_task(s, kin)
    law = law(task) if callable(law) else make_law(s, task, kin)
    return task, simulate_task(task, law, stop_after_converged_s=stop_after, kinematics=kin,
                               epipolar=epipolar)


def assert_no_nan(result) -> None:
    """No NaN in any log; F and its status are logged when the loop estimates F."""
    missing = {key for key in LOGGED if key not in result.logs}
    assert missing <= {"fundamental", "epipolar_status"}, missing
    for key in set(LOGGED) - missing:
        assert not np.isnan(result.logs[key]).any(), key


def flags(diagnostics: np.ndarray) -> np.ndarray:
    return diagnostics[:, DIAG_INDEX["faults"]].astype(np.int64)


# ----------------------------------------------------------------------------- visibility
def test_marks_out_of_view_at_start_run_on_the_visible_subset(kin):
    """q5 - 0.25 rad: 4 of 8 marks start outside the image; IBVS servoes on the other 4."""
    task, r = run("case_study", ["duration_s=3.0", "task.initial_joint_offset=[0,0,0,0,-0.25,0]"],
                  kin)
    _, _, vis0 = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT0, task.p_TM)
    assert vis0.sum() == 4  # independent check of the premise
    assert r.status == "converged", r.message
    assert r.metrics["faults"]["few_visible"]["first_time_s"] <= 2 * task.period_s
    diag = r.logs["diagnostics"]
    used = diag[:, DIAG_INDEX["n_visible"]]
    assert used[1] == 4 and used[-1] == 8
    assert_no_nan(r)


def test_target_leaving_the_view_stops_with_target_lost_and_its_time(kin):
    task, r = run("case_study", ["duration_s=1.5", "target.motion=linear",
                                 "target.velocity_mps=[0.0, 1.0, 0.0]"], kin)
    assert r.status == "target_lost"
    t_lost = r.metrics["faults"]["target_lost"]["first_time_s"]
    assert f"t = {r.end_time_s:.3f} s" in r.message and "marks visible" in r.message
    # Independent: the first logged frame in which fewer than 3 marks are visible.
    n_vis = r.logs["visible"].sum(axis=1)
    first = r.logs["visible_t"][np.argmax(n_vis < 3)]
    assert n_vis.min() < 3 and abs(t_lost - first) <= task.period_s + 1e-9
    assert r.end_time_s < 1.0  # stopped, not timed out
    assert_no_nan(r)


def test_marks_behind_the_camera_are_invisible_finite_and_skipped(case_task, kin):
    """Target straddling the camera plane: marks with Z < 0 are dropped, never NaN."""
    X_WC = kin.X_WC(case_task.q_desired)
    X_WT = X_WC @ make_pose(np.eye(3), np.array([0.0, 0.0, 0.02]))  # box centre 2 cm ahead
    uv, Z, vis = observe_marks(case_task.camera, X_WC, X_WT, case_task.p_TM)
    assert np.all(np.isfinite(uv)) and np.any(Z < 0)
    assert not np.any(vis[Z <= 0])
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q_desired.copy())
    cmd = law.command(obs, law.initial_memory())
    f = Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))
    assert np.all(np.isfinite(cmd.qdot)) and np.all(np.isfinite(cmd.diagnostics[:-1]) |
                                                     np.isinf(cmd.diagnostics[:-1]))
    assert Fault.FEW_VISIBLE in f
    if vis.sum() < 3:
        assert Fault.TARGET_LOST in f and not np.any(cmd.qdot)


# ----------------------------------------------------------------------------- singularities
def test_wrist_singularity_is_damped_and_logged_in_the_loop(kin):
    task, r = run("wrist_singularity", ["duration_s=3.0"], kin)
    assert r.status == "converged", r.message
    assert "singular" in r.metrics["faults"]
    diag = r.logs["diagnostics"]
    damped = diag[:, DIAG_INDEX["damping"]] > 0
    assert np.array_equal(damped, (flags(diag) & int(Fault.SINGULAR)) != 0)
    assert 0 < r.metrics["max_damping"] <= 0.05
    # The logged condition number is J_C's at the start posture (independent SVD).
    s = np.linalg.svd(kin.J_C(task.q0), compute_uv=False)
    assert r.metrics["max_jacobian_condition"] >= 0.5 * s[0] / s[-1]
    assert_no_nan(r)


@pytest.mark.parametrize("which", ["wrist", "elbow"])
def test_exact_singularities_give_bounded_damped_rates(case_task, kin, which):
    q = case_task.q_desired.copy()
    if which == "wrist":
        q[4] = 0.0
    else:  # straight elbow: links 2 and 3 + 4 in line, q3 = pi/2 + atan2(a3, d4)
        q[2] = np.pi / 2 + np.arctan2(DH_TABLE[2, 1], DH_TABLE[3, 0])
    s = np.linalg.svd(kin.J_C(q), compute_uv=False)
    assert s[-1] < 1e-6 * s[0]  # the posture really is singular
    law = IbvsLaw(case_task.camera, kin, case_task.Z_desired, 0.02, max_damping=0.05)
    uv, Z, vis = observe_marks(case_task.camera, kin.X_WC(q), case_task.X_WT0, case_task.p_TM)
    obs = Observation(uv=case_task.uv_desired + 20.0, uv_desired=case_task.uv_desired,
                      Z=case_task.Z_desired, visible=np.ones(8, bool), q=q)
    cmd = law.command(obs, law.initial_memory())
    assert np.all(np.isfinite(cmd.qdot))
    assert np.all(np.abs(cmd.qdot) <= VELOCITY_LIMITS + 1e-12)
    assert cmd.diagnostics[DIAG_INDEX["damping"]] == pytest.approx(0.05, rel=1e-3)
    assert cmd.diagnostics[DIAG_INDEX["jacobian_condition"]] > 1e5
    assert Fault.SINGULAR in Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))


# ----------------------------------------------------------------------------- limits
def test_joint_limit_is_clamped_reported_and_never_crossed(kin):
    """Goal q4 = -1.90 rad lies inside the 0.05 rad margin of the -1.92 rad limit."""
    task, r = run("case_study", ["duration_s=1.5",
                                 "task.desired_q=[0.0, 0.6, -2.9, -1.90, -0.5, 1.5708]",
                                 "task.initial_joint_offset=[0, 0, 0, 0.15, 0, 0]"], kin)
    lo = kin.joint_limits[3, 0]
    assert "joint_limit" in r.metrics["faults"]
    assert 0 < r.metrics["faults"]["joint_limit"]["first_time_s"] < 1.0
    q4 = r.logs["state"][:, 3]
    assert q4.min() > lo and not r.metrics["joint_limit_violated"]
    assert r.status == "not_converged" and "did not reach" in r.message
    assert_no_nan(r)


def test_torque_saturation_is_reported_with_time_and_fraction(kin):
    task, r = run("case_study", ["duration_s=1.0", "faults.torque_limit_scale=0.25"], kin)
    effort = 0.25 * EFFORT_LIMITS
    req = r.logs["torque_requested"]
    sat = np.any(np.abs(req) >= effort - 1e-9, axis=1)  # independent recount
    assert sat.any()
    assert r.metrics["torque_saturation_fraction"] == pytest.approx(sat.mean(), abs=1e-9)
    ev = r.metrics["faults"]["torque_saturated"]
    assert ev["fraction"] == pytest.approx(sat.mean(), abs=1e-9)
    assert ev["first_time_s"] == pytest.approx(r.logs["torque_requested_t"][np.argmax(sat)])
    assert np.all(np.abs(r.logs["torque"]) <= effort + 1e-9)  # the plant never got more
    assert_no_nan(r)


# ----------------------------------------------------------------------------- epipolar
def test_zero_baseline_at_the_goal_is_flagged_not_nan(kin):
    """As the baseline shrinks F becomes undetermined: valid = 0 and F = 0 near the goal."""
    task, r = run("case_study", ["duration_s=2.2"], kin, stop_after=None)
    assert r.status == "converged"
    st = r.logs["epipolar_status"]
    assert st[1, 0] == 1.0  # valid while displaced
    assert st[-1, 0] == 0.0 and st[-1, 1] > 0.5  # invalid, degenerate at the goal
    deg = st[1:, 1]
    assert np.all(np.diff(deg[: np.argmax(deg > 0.5)]) > 0)  # grows as the views approach
    assert not np.any(r.logs["fundamental"][-1])
    assert_no_nan(r)


@pytest.mark.parametrize("controller", ["ibvs", "rives"])
def test_near_coplanar_marks_make_f_invalid_and_the_laws_cope(kin, controller):
    """A flat target (depth 1e-6 m): no F from any pair of views, the servo still converges."""
    task, r = run("case_study", ["duration_s=3.0", "target.size_m=[0.14, 0.10, 1e-6]",
                                 f"controller.name={controller}"], kin)
    assert np.all(r.logs["epipolar_status"][:, 0] == 0.0)
    assert r.status == "converged", r.message
    if controller == "rives":  # it flags the degenerate F and hands over to IBVS (phase 3)
        assert "epipolar_degenerate" in r.metrics["faults"]
        assert np.all(r.logs["diagnostics"][1:, DIAG_INDEX["phase"]] == 3)
    assert_no_nan(r)


def test_spurious_180_degree_equilibrium_is_flagged_by_rives(case_task, kin):
    """C = Cd moved back 0.1 m along its axis and turned 180 deg about it (the baseline):
    x^T F x = 0 for every mark although the rotation is wrong."""
    from controllers.rives import RivesLaw

    X_WCd = kin.X_WC(case_task.q_desired)
    X_WC = X_WCd @ make_pose(rotation_from_rpy(np.array([0.0, 0.0, np.pi])),
                             np.array([0.0, 0.0, -0.1]))
    cam = case_task.camera
    uv, Z, vis = observe_marks(cam, X_WC, case_task.X_WT0, case_task.p_TM)
    assert vis.all()
    F = fundamental_from_poses(cam.K, cam.K, X_WC, X_WCd)  # uv_d^T F uv = 0
    h = np.column_stack([uv, np.ones(8)])
    hd = np.column_stack([case_task.uv_desired, np.ones(8)])
    assert np.allclose(np.einsum("ni,ij,nj->n", hd, F, h), 0.0, atol=1e-9)  # premise
    Kinv = cam.K_inv
    assert np.allclose(np.einsum("ni,ij,nj->n", h @ Kinv.T, cam.K.T @ F @ cam.K, h @ Kinv.T),
                       0.0, atol=1e-9)  # e_i = x^T Fn x = 0: the rotational phase is at rest
    law = RivesLaw(cam, kin, case_task.Z_desired, 0.02)
    obs = Observation(uv=uv, uv_desired=case_task.uv_desired, Z=Z, visible=vis,
                      q=case_task.q_desired.copy(), F=F, epipolar_valid=True)
    cmd = law.command(obs, law.initial_memory())
    assert Fault.SPURIOUS_EQUILIBRIUM in Fault(int(cmd.diagnostics[DIAG_INDEX["faults"]]))
    assert np.linalg.norm(cmd.qdot) > 0 and np.all(np.isfinite(cmd.qdot))  # it moves away


# ----------------------------------------------------------------------------- divergence
def test_divergence_stops_with_its_time(case_task, kin):
    task = dataclasses.replace(case_task, duration_s=2.0)
    law = IbvsLaw(task.camera, kin, task.Z_desired, task.period_s, gain=-1.0)
    r = simulate_task(task, law, kinematics=kin)
    assert r.status == "diverged"
    assert f"t = {r.end_time_s:.3f} s" in r.message and "grew for 25 frames" in r.message
    err = r.logs["diagnostics"][:, DIAG_INDEX["feature_error_px"]]
    assert np.all(np.diff(err[-25:]) > 0) and err[-1] > DIVERGENCE_RATIO * err[1]
    t_cross = r.logs["diagnostics_t"][np.argmax(err > DIVERGENCE_RATIO * err[1])]
    assert r.end_time_s - t_cross <= 0.1 + 1e-9  # stopped right away
    assert r.end_time_s < 1.5
    assert_no_nan(r)


def test_timeout_is_not_converged_with_the_duration(case_task, kin):
    task = dataclasses.replace(case_task, duration_s=0.4)
    law = IbvsLaw(task.camera, kin, task.Z_desired, task.period_s, gain=0.2)
    r = simulate_task(task, law, stop_after_converged_s=0.1, kinematics=kin)
    assert r.status == "not_converged" and "in 0.4 s" in r.message
    assert r.end_time_s == pytest.approx(0.4)


class _NanAfter:
    """IBVS that returns NaN joint rates from t_nan on (a broken law)."""

    def __init__(self, base: IbvsLaw, t_nan: float) -> None:
        self.base, self.t_nan = base, t_nan
        self.name, self.period_s = "nan_law", base.period_s

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def command(self, obs, memory) -> Command:
        c = self.base.command(obs, memory)
        if obs.t >= self.t_nan:
            c.qdot = np.full(6, np.nan)
        return c


def test_a_nonfinite_command_never_reaches_the_arm(case_task, kin):
    task = dataclasses.replace(case_task, duration_s=1.0)
    base = IbvsLaw(task.camera, kin, task.Z_desired, task.period_s)
    r = simulate_task(task, _NanAfter(base, 0.3), kinematics=kin)
    assert r.status == "nonfinite"
    assert r.metrics["faults"]["nonfinite"]["first_time_s"] == pytest.approx(0.32, abs=0.021)
    assert "t = 0.3" in r.message
    assert not np.any(r.logs["command"][-1])  # replaced by zero rates
    assert_no_nan(r)
