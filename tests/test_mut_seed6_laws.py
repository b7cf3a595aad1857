"""The laws: the real gaps among the survivors of the fresh seed-6 and seed-7 mutation
samples (docs/mutation.md, "vision/, laws and diagrams/: fresh seed 6"): RIVES's phase-3
record of F filled in after the run equals the record of the same frame read at once
(visible subsets, the loop's estimate valid or not), 2 1/2-D's refusal of a plane it cannot
use and its joint mapping's damping, and the joint-limit shaping refusing a wrong-length
posture, against the law's documented contract and hand values."""

from __future__ import annotations

import numpy as np
import pytest
from egt_free_camera import egt_camera_pose
from references import PlantReference, project_by_hand

from controllers.base import DIAG_INDEX, EPIPOLAR_VALID, Fault, Observation, faults_of
from controllers.ibvs2half import Ibvs2HalfLaw
from controllers.joint_mapping import limit_joint_rates
from controllers.rives import MEMORY, RivesLaw
from models.target import box_corners
from vision.camera import PinholeCamera
from vision.epipolar_estimate import estimate_epipolar
from vision.transforms import rotation_from_axis_angle

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def _scene(n_extra: int = 3, seed: int = 52):
    """The 8 corners of a box (their 8-point rows span 7 dimensions: only the law's pencil
    estimate sees them) and n_extra marks off it, seen from a start and a desired pose (the
    EGT test scene's layout)."""
    d = np.pi / 180
    R0 = rotation_from_axis_angle([0, 0, 10 * d]) @ rotation_from_axis_angle([15 * d, 0, 0])
    X0 = egt_camera_pose(R0, [-0.2, -1.0, 0.2])
    Xd = egt_camera_pose(np.eye(3), [1.1, 0.5, 0.0])
    centre = np.array([1.0, 2.0, 0.7])
    extra = np.random.default_rng(seed).uniform(-1, 1, (n_extra, 3)) / 3
    p_WP = centre + np.vstack([box_corners(np.array([0.5, 0.4, 0.3])), extra])
    uv, Z = project_by_hand(CAM, X0, p_WP)
    uv_d, Z_d = project_by_hand(CAM, Xd, p_WP)
    return uv, uv_d, Z, Z_d


@pytest.mark.parametrize("hidden, estimate_valid", [
    ([], True),  # all 11 marks: the loop's F (its estimate valid)
    ([9], True),  # the loop's F, the record on the 10 visible marks only
    ([8, 9, 10], False),  # the 8 corners: the loop's 8-point is degenerate, the law's own
    # pencil estimate on the visible marks (and their uv_desired) is not
])
def test_a_deferred_phase_3_record_is_the_record_of_the_frame_read_at_once(
        hidden, estimate_valid):
    """complete_deferred_epipolar's documented contract: a phase-3 frame whose F was
    deferred gets, after the run, exactly the memory and diagnostics the same frame gets
    when its F is read at once (e_norm, phi1_norm, pencil_frames, epipolar_valid)."""
    uv, uv_d, Z, Z_d = _scene()
    n = len(uv)
    vis = np.ones(n, bool)
    vis[hidden] = False
    F, _, _, status = estimate_epipolar(uv, uv_d, vis)
    assert status[EPIPOLAR_VALID] == float(estimate_valid)
    law = RivesLaw(CAM, None, Z_d, period_s=0.02)
    before = np.array(law.initial_memory(), dtype=float)
    before[MEMORY.index("phase")] = 3.0
    before[MEMORY.index("frame")] = 40.0
    before[MEMORY.index("pencil_frames")] = 2.0
    assert not law.reads_fundamental(before)

    def frame(deferred: bool):
        obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis, q=np.zeros(6),
                          F=np.zeros((3, 3)) if deferred else F,
                          epipolar_valid=bool(status[EPIPOLAR_VALID]) and not deferred,
                          t=0.82, epipolar_deferred=deferred)
        diag = np.zeros(len(DIAG_INDEX))
        return law.camera_twist(obs, before, diag)[1], diag

    read_memory, read_diag = frame(False)
    e_norm = read_memory[MEMORY.index("e_norm")]
    assert e_norm > 1e-6 and read_diag[DIAG_INDEX["epipolar_valid"]] == 1.0
    assert read_memory[MEMORY.index("pencil_frames")] == 2.0 + (not estimate_valid)
    deferred_memory, deferred_diag = frame(True)
    assert deferred_memory[MEMORY.index("e_norm")] == 0.0
    memory = np.stack([before, deferred_memory])
    diagnostics = np.stack([np.zeros(len(DIAG_INDEX)), deferred_diag])
    law.complete_deferred_epipolar(np.stack([uv.reshape(-1)] * 2),
                                   np.stack([vis.astype(float)] * 2), uv_d,
                                   np.stack([np.zeros(9), F.reshape(9)]),
                                   np.stack([np.zeros(4), status]), memory, diagnostics)
    np.testing.assert_allclose(memory[1], read_memory, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(diagnostics[1], read_diag, rtol=1e-12, atol=1e-15)


def _ibvs2half_frame(Z):
    uv, uv_d, _, Z_d = _scene(0)
    return Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=np.ones(8, bool),
                       q=np.zeros(6)), Z_d


def test_ibvs2half_flags_a_plane_it_cannot_use_as_pose_unavailable():
    """Depths of zero for the visible marks: the virtual plane's depth ratios Z / Z* are not
    > 0, so no rotation can be taken from it: no twist, and the frame says why."""
    obs, Z_d = _ibvs2half_frame(np.zeros(8))
    law = Ibvs2HalfLaw(CAM, None, Z_d, 0.02)
    diag = np.zeros(len(DIAG_INDEX))
    assert law.twist(obs, diag) is None
    assert faults_of(diag) & Fault.POSE_UNAVAILABLE
    assert not faults_of(diag) & Fault.TARGET_LOST


def test_ibvs2half_hands_its_max_damping_to_its_joint_mapping(case_task, kin):
    """max_damping 0.1 near the wrist singularity (q5 = 0.02, s_min ~ 0.01 of Drake's J_C):
    d = 0.1 sqrt(1 - (s_min / 0.02)^2), not the 0.05 of IBVS's default."""
    q = case_task.q_desired.copy()
    q[4] = 0.02
    s_min = np.linalg.svd(PlantReference().set(q).J_C(), compute_uv=False)[-1]
    assert 0.002 < s_min < 0.018
    law = Ibvs2HalfLaw(case_task.camera, kin, case_task.Z_desired, 0.02, max_damping=0.1)
    obs = Observation(uv=case_task.uv_desired, uv_desired=case_task.uv_desired,
                      Z=case_task.Z_desired, visible=np.ones(8, bool), q=q)
    diag = np.zeros(len(DIAG_INDEX))
    law.joints.to_joint_rates(obs, np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0]), diag)
    assert diag[DIAG_INDEX["damping"]] == pytest.approx(
        0.1 * np.sqrt(1.0 - (s_min / 0.02) ** 2), rel=1e-6)


@pytest.mark.parametrize("qdot0", [0.0, 100.0])  # within the limits / clamped at joint 1
def test_joint_limit_shaping_refuses_a_posture_of_the_wrong_length(qdot0):
    """Six joints, six limits: a posture of seven entries is refused (ValueError), not cut
    to six, whether or not a rate is clamped."""
    limits = np.array([[-2.0, 2.0]] * 6)
    qdot = np.zeros(6)
    qdot[0] = qdot0
    out, clamped = limit_joint_rates(np.zeros(6), qdot, limits, 0.02)
    assert clamped is (qdot0 > 0)
    assert out[0] == pytest.approx(min(qdot0, (2.0 - 0.05) / 0.02))  # stops at the margin
    with pytest.raises(ValueError):
        limit_joint_rates(np.zeros(7), qdot, limits, 0.02)

