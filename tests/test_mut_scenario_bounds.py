"""Every range check of `simulation.scenario.validate`, at its documented edges.

Each key's range is the one its error message and README state ("must be in (0, 1000] Hz",
"at most 5 m", ...), written here by hand: the edge values are accepted and the values just
past them are refused with a ScenarioError naming that key. A check that moves an edge by a
little, turns `<` into `<=` or names the wrong key fails here (written against surviving
mutants of simulation/, docs/mutation.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from dotted import with_fields

from simulation.scenario import Scenario, ScenarioError, validate

RAD = np.pi / 180.0
# The PUMA 560's joint limits (deg), published: Corke, "A robotics toolbox for MATLAB" (1996).
LIMITS_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]
RENDERED = {"camera.model": "rendered"}


def scenario_with(settings: dict) -> Scenario:
    return with_fields(Scenario(), settings)


# (key named by the error, [accepted settings], [refused settings]); a setting is
# {dotted key: value} on the default Scenario.
def one(key, ok, bad, extra=None, named=None):
    extra = extra or {}
    return (named or key, [{**extra, key: v} for v in ok], [{**extra, key: v} for v in bad])


CASES = [
    one("camera.fx", [1e-3, 1e5], [0.0, -1.0, 100000.5]),
    one("camera.fy", [1e-3, 1e5], [0.0, 100000.5]),
    one("camera.width", [16384], [0, 16385], named="camera.width/height"),
    one("camera.height", [16384], [0, 16385], named="camera.width/height"),
    one("camera.cx", [0.0, 640.0], [-0.001, 640.001]),
    one("camera.cy", [0.0, 480.0], [-0.001, 480.001]),
    one("camera.rate_hz", [1000.0], [1000.5, 0.0], extra={"torque_control.plant_time_step_s":
                                                          1e-4}),
    # the plant steps at least twice per frame
    one("camera.rate_hz", [500.0], [500.5], extra={"torque_control.plant_time_step_s": 1e-3}),
    one("camera.model", ["rendered", "projected"], ["analytic"]),
    one("camera.renderer", ["auto", "gl", "vtk"], ["egl"]),
    one("camera.look", ["auto", "dim", "bright"], ["dark", "DIM"]),
    one("faults.image_noise_std", [0.0, 100.0], [-0.01, 100.01], extra=RENDERED),
    one("faults.image_blur_px", [0.0, 10.0], [-0.01, 10.01], extra=RENDERED),
    one("faults.image_lighting_change", [-0.9, 2.0], [-0.901, 2.001], extra=RENDERED),
    # the image faults need an image
    one("faults.image_noise_std", [0.0], [1.0]),
    one("faults.image_blur_px", [0.0], [1.0]),
    one("faults.image_lighting_change", [0.0], [0.5]),
    one("faults.pixel_noise_px", [0.0, 100.0], [-1e-9, 100.001]),
    one("faults.latency_frames", [0, 100], [-1, 101]),
    one("faults.dropout", [0.0, 0.999], [-0.001, 1.0]),
    one("faults.intrinsics_error", [[0.499, -0.499, 0.499, -0.499]],
        [[0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -0.5], [0.0, 0.0, 0.0], [0.0] * 5]),
    one("faults.depth_error", [-0.899, 9.99], [-0.9, 10.0]),
    one("faults.torque_limit_scale", [1e-3, 10.0], [0.0, 10.001]),
    one("target.size_m", [[5.0, 5.0, 5.0], [1e-3, 0.1, 0.1]],
        [[0.0, 0.1, 0.1], [0.1, 0.1, 5.01], [0.1, 0.1], [0.1] * 4]),
    one("target.motion", ["static", "linear", "circular"], ["spin"]),
    one("target.velocity_mps", [[5.0, -5.0, 0.0]], [[0.0, 5.01, 0.0], [0.0, 0.0]]),
    one("target.period_s", [0.1, 3600.0], [0.099, 3600.1]),
    one("target.radius_m", [0.0, 2.0], [-0.01, 2.01]),
    one("task.desired_q", [], [[0.0, 0.6, -2.9, 0.0, -0.5]]),
    one("task.target_xyz_in_camera", [[10.0, -10.0, 10.0], [0.0, 0.0, 0.0501]],
        [[0.0, 0.0, 0.05], [0.0, 0.0, 10.01], [10.01, 0.0, 0.45], [0.0, -10.01, 0.45],
         [0.0, 0.45]]),
    one("task.target_rpy_deg_in_camera", [[360.0, -360.0, 0.0]],
        [[360.1, 0.0, 0.0], [0.0, 0.0, -360.1], [0.0, 0.0]]),
    one("task.initial_joint_offset", [], [[0.0] * 5]),
    one("task.initial_q", [[], [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708]], [[0.0] * 5]),
    one("controller.name", ["ibvs", "rives", "ann", "pbvs", "ibvs2half", "partitioned"],
        ["ibvs3"]),
    one("controller.intrinsics", ["true", "calibrated"], ["estimated"]),
    one("controller.sigma_threshold", [1e-6, 1.0], [0.0, 1.01]),
    one("controller.max_damping", [0.0, 1.0], [-0.01, 1.01]),
    one("controller.ibvs.gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.ibvs.secondary_gain", [0.0, 1000.0], [-0.1, 1000.1]),
    one("controller.ibvs.feedforward", [0.0, 1.0], [-0.01, 1.01]),
    one("controller.ibvs.depth_policy", ["current", "desired", "mean"], ["median"]),
    one("controller.rives.gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.rives.variant", ["vision", "egt"], ["image"]),
    one("controller.rives.switch_threshold", [1e-6, 10.0], [0.0, 10.01]),
    one("controller.rives.translation_gain", [0.0, 1000.0], [-0.1, 1000.1]),
    one("controller.rives.final_px", [0.0, 1e4], [-0.1, 10000.1]),
    one("controller.ann.checkpoint", ["x.pt"], ["", "   "]),
    one("controller.ann.ood_margin", [0.0, 100.0], [-0.1, 100.1]),
    one("controller.ann.newton_steps", [0, 3], [-1, 4]),
    one("controller.ann.on_out_of_distribution", ["continue", "teacher", "stop"], ["halt"]),
    one("controller.gain_schedule", ["constant", "adaptive"], ["linear"]),
    one("controller.adaptive.lambda_0", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.adaptive.lambda_inf", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.adaptive.lambda_prime_0", [0.0, 1e6], [-0.1, 1e6 + 1]),
    one("controller.pbvs.gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.ibvs2half.gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.partitioned.gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.partitioned.rotation_gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.partitioned.translation_gain", [1e-6, 1000.0], [0.0, 1000.1]),
    one("controller.pbvs.pose", ["estimated", "ground_truth"], ["true"]),
    one("controller.pbvs.max_rms_px", [1e-6, 1000.0], [0.0, 1000.1]),
    one("calibration.poses", [1, 100], [0, 101]),
    one("calibration.noise_px", [0.0, 100.0], [-0.1, 100.1]),
    one("calibration.method", ["lsq", "dlt"], ["svd"]),
    one("calibration.rig_distance_m", [0.2, 2.0], [0.199, 2.01]),
    one("duration_s", [1e-3, 3600.0], [0.0, 3600.1]),
    one("converge_px", [1e-3, 1000.0], [0.0, 1000.1]),
    one("torque_control.kp", [1e-3, 1e6], [0.0, 1e6 + 1], named="torque_control.kp/kd"),
    one("torque_control.kd", [0.0, 1e4], [-0.1, 1e4 + 1], named="torque_control.kp/kd"),
    one("torque_control.ki", [0.0, 1e6], [-0.1, 1e6 + 1]),
    one("torque_control.plant_time_step_s", [1e-6, 0.01], [0.0, 0.0101]),
    one("torque_control.command_filter_s", [1e-9], [0.0, -0.01]),
    one("seed", [0, 2**32 - 1], [-1, 2**32]),
    one("divergence_frames", [2, 100_000], [1, 100_001]),
    one("sensing.depth", ["true", "desired", "estimated"], ["oracle", "measured"]),
    one("sensing.depth", ["measured"], [], extra=RENDERED),
    one("sensing.pose_max_rms_px", [1e-6, 100.0], [0.0, 100.1, float("nan")]),
]

# The start and goal postures are inside the joint limits, the limits included.
for j, (lo, hi) in enumerate(LIMITS_DEG):
    q_ok_lo = [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708]
    q_ok_hi = list(q_ok_lo)
    q_bad_lo, q_bad_hi = list(q_ok_lo), list(q_ok_lo)
    q_ok_lo[j], q_ok_hi[j] = lo * RAD, hi * RAD
    q_bad_lo[j], q_bad_hi[j] = lo * RAD - 1e-6, hi * RAD + 1e-6
    CASES.append(one("task.initial_q", [q_ok_lo, q_ok_hi], [q_bad_lo, q_bad_hi]))
    zero = [0.0] * 6
    CASES.append(one("task.initial_joint_offset", [], [[
        (hi * RAD + 1e-6 - q_ok_lo[i]) if i == j else 0.0 for i in range(6)]],
        extra={"task.desired_q": list(q_ok_lo)}))
    CASES.append(one("task.desired_q", [q_ok_lo, q_ok_hi], [q_bad_lo, q_bad_hi],
                     extra={"task.initial_joint_offset": zero}))


@pytest.mark.parametrize("named,ok,bad", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_each_range_check_accepts_its_edges_and_refuses_past_them(named, ok, bad):
    for settings in ok:
        validate(scenario_with(settings), "edges.yaml")
    for settings in bad:
        with pytest.raises(ScenarioError) as e:
            validate(scenario_with(settings), "edges.yaml")
        assert e.value.key == named, (settings, e.value)
        assert str(e.value).startswith("edges.yaml: "), str(e.value)


@pytest.mark.parametrize("named,settings", [
    # IBVS with depth_policy desired and PBVS never read the received depths: a depth fault
    # or depth source there is refused as having no effect
    ("faults.depth_error", {"controller.ibvs.depth_policy": "desired",
                            "faults.depth_error": 0.1}),
    ("sensing.depth", {"controller.ibvs.depth_policy": "desired", "sensing.depth": "desired"}),
    ("faults.depth_error", {"controller.name": "pbvs", "faults.depth_error": -0.1}),
    ("sensing.depth", {"controller.name": "pbvs", "sensing.depth": "estimated"}),
])
def test_a_depth_setting_a_law_never_reads_is_refused(named, settings):
    with pytest.raises(ScenarioError) as e:
        validate(scenario_with(settings))
    assert e.value.key == named
    # the same setting with a law that reads the depths is accepted
    other = dict(settings)
    other.pop("controller.ibvs.depth_policy", None)
    other.pop("controller.name", None)
    validate(scenario_with(other))
    validate(scenario_with({**other, "controller.name": "rives"}))


def test_an_infinite_number_is_refused_naming_the_key_and_the_index():
    # intrinsics_error has its own check, but inf fails it first; a list entry of a key
    # without a range check (the default scenario has none), via _check_finite:
    s = scenario_with({"faults.intrinsics_error": [0.0, 0.0, 0.0, 0.0]})
    s.task.desired_q = [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708]
    validate(s)
    from simulation.scenario import _check_finite

    s.task.initial_joint_offset = [0.0, 0.0, float("inf"), 0.0, 0.0, 0.0]
    with pytest.raises(ScenarioError) as e:
        _check_finite(s, "f.yaml")
    assert "'task.initial_joint_offset[2]' must be finite" in str(e.value)
    assert e.value.key == "task.initial_joint_offset"
    s.task.initial_joint_offset = [0.0] * 6
    s.converge_px = float("nan")
    with pytest.raises(ScenarioError, match=r"'converge_px' must be finite"):
        _check_finite(s, "f.yaml")
