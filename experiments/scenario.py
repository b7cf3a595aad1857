"""The `Scenario` dataclass, loaded with `pydrake.common.yaml.yaml_load_typed`.

A run is reproducible from its scenario file and seed. Every key has a default here; a YAML
file overrides what it names. Unknown keys, wrong types and out-of-range values raise
`ScenarioError` naming the key and where it came from (file or --set).
"""


import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "case_study"
CONTROLLERS = ("ibvs", "rives", "ann")
CAMERA_MODELS = ("projected", "rendered")


class ScenarioError(ValueError):
    """A scenario file or override is unknown, malformed or out of range.

    `key` is the dotted key at fault when one is known, `detail` what is wrong with it.
    """

    def __init__(self, message: str, key: str = "", detail: str = "") -> None:
        super().__init__(message)
        self.key = key
        self.detail = detail


@dataclass
class CameraParams:
    """Pinhole intrinsics (px), image size (px), frame rate (Hz)."""

    fx: float = 800.0
    fy: float = 800.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480
    rate_hz: float = 50.0
    model: str = "projected"  # projected (analytic) | rendered (RgbdSensor + MarkDetector)
    animation: bool = False  # also write camera_view.gif (the camera's images over the run)


@dataclass
class FaultParams:
    """Injected imperfections. The projector sees the truth; the controller sees the errors."""

    pixel_noise_px: float = 0.0  # std of Gaussian pixel noise on every mark (px)
    latency_frames: int = 0  # whole frames between sampling and delivery
    dropout: float = 0.0  # probability that a frame is not delivered (last one held)
    intrinsics_error: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    # fractional error on the controller's (fx, fy, cx, cy)
    depth_error: float = 0.0  # fractional error of the depths the controller uses
    torque_limit_scale: float = 1.0  # scales the arm's effort limits
    # Rendered camera only (camera.model: rendered), applied to the image before detection:
    image_noise_std: float = 0.0  # std of Gaussian noise per pixel and channel (8-bit levels)
    image_blur_px: float = 0.0  # std of a Gaussian blur (px)
    image_lighting_change: float = 0.0  # the light's intensity is 1 + this (-0.5 = half)


@dataclass
class TargetParams:
    """The target box (its 8 corners are the marks) and its motion in W."""

    size_m: list[float] = field(default_factory=lambda: [0.14, 0.10, 0.08])
    motion: str = "static"  # static | linear | circular
    velocity_mps: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # linear
    radius_m: float = 0.0  # circular, in the world x-y plane
    period_s: float = 8.0  # circular: one turn


@dataclass
class TaskParams:
    """Where the arm must end up and where it starts.

    The arm's desired posture desired_q fixes the desired camera pose X_WCd; the target is
    placed at X_CdT = (target_xyz_in_camera, target_rpy_deg_in_camera) in front of it. The
    start is initial_q if given, else desired_q + initial_joint_offset.
    """

    desired_q: list[float] = field(default_factory=lambda: [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708])
    target_xyz_in_camera: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.45])
    target_rpy_deg_in_camera: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    initial_joint_offset: list[float] = field(
        default_factory=lambda: [-0.04, 0.05, -0.04, 0.10, 0.08, 0.30]
    )
    initial_q: list[float] = field(default_factory=list)


@dataclass
class IbvsParams:
    gain: float = 4.0  # lambda (1/s)
    depth_policy: str = "current"  # current | desired | mean
    secondary_gain: float = 0.0  # beta of the joint-limit secondary task (Eq. 37)
    feedforward: float = 0.0  # target-motion compensation filter weight in [0, 1] (0 = off)


@dataclass
class RivesParams:
    gain: float = 4.0  # lambda (1/s)
    variant: str = "vision"  # vision (image-only phase 2) | egt (ground-truth phase 2)
    switch_threshold: float = 1e-2  # ||L^+ e|| that ends phase 1 (rad)
    translation_gain: float = 1.5  # beta of phase 2
    final_px: float = 3.0  # feature error below which the final IBVS phase takes over (px)


@dataclass
class AnnParams:
    checkpoint: str = "controllers/ann/default.pt"  # relative to the project root or absolute
    ood_threshold: float = 6.0  # |z-score| of an input beyond which a frame is flagged


@dataclass
class ControllerParams:
    name: str = "ibvs"  # ibvs | rives | ann
    intrinsics: str = "true"  # true | calibrated (estimated by run.py calibrate's procedure)
    sigma_threshold: float = 0.02  # smallest singular value of J_C where damping starts
    max_damping: float = 0.05  # damping at a singularity
    ibvs: IbvsParams = field(default_factory=IbvsParams)
    rives: RivesParams = field(default_factory=RivesParams)
    ann: AnnParams = field(default_factory=AnnParams)


@dataclass
class TorqueControlParams:
    """Computed-torque (InverseDynamicsController) gains and the plant step."""

    kp: float = 400.0  # 1/s^2
    kd: float = 40.0  # 1/s
    ki: float = 0.0
    plant_time_step_s: float = 1e-3
    command_filter_s: float = 0.02  # first-order filter on the joint-rate command (s)


@dataclass
class CalibrationParams:
    """The in-the-loop calibration behind controller.intrinsics: calibrated (run.py calibrate).

    The arm's camera views a rig of known non-coplanar marks from `poses` random postures
    near task.desired_q; the projection matrix of each view is estimated (method lsq | dlt)
    from pixels with Gaussian noise of std noise_px, and the intrinsics are the median of the
    views' decompositions. Seeded by the scenario's seed.
    """

    poses: int = 8
    noise_px: float = 0.5
    method: str = "lsq"  # lsq (chapter Eq. 20-23, m34 = 1) | dlt (normalized SVD)
    rig_distance_m: float = 0.5  # depth of the rig's corner in front of the desired camera


@dataclass
class Scenario:
    description: str = ""
    camera: CameraParams = field(default_factory=CameraParams)
    target: TargetParams = field(default_factory=TargetParams)
    task: TaskParams = field(default_factory=TaskParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    faults: FaultParams = field(default_factory=FaultParams)
    torque_control: TorqueControlParams = field(default_factory=TorqueControlParams)
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    duration_s: float = 5.0
    converge_px: float = 1.0  # RMS feature error counted as converged (px)
    divergence_frames: int = 25  # stop as diverged after the error grew this many frames
    seed: int = 0
    output_dir: str = "out"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def resolve_scenario_path(name_or_path: str) -> Path:
    """A name from scenarios/ or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ScenarioError(f"scenario file {p} does not exist")
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    raise ScenarioError(
        f"unknown scenario {name_or_path!r}: expected one of {scenario_names()} or a .yaml path"
    )


def load_scenario(name_or_path: str, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Load and validate a scenario; overrides are 'dotted.key=yaml_value' strings (--set)."""
    path = resolve_scenario_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(f"cannot read scenario file {path}: {e}") from e
    if not text.strip():
        raise ScenarioError(f"scenario file {path} is empty")
    try:
        data = yaml_load(data=text) or {}
    except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
        raise ScenarioError(f"scenario file {path} is not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario file {path}: top level must be a mapping of keys")
    _check_keys(data, Scenario, str(path), "")
    for item in overrides:
        _apply_override(data, item)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=yaml_dump(data))
    except (RuntimeError, ValueError, TypeError) as e:
        raise ScenarioError(f"scenario {path}: {e}") from e
    try:
        validate(scenario, str(path))
    except ScenarioError as e:  # name the --set that gave the bad value, if one did
        for item in overrides:
            key = item.split("=", 1)[0].strip()
            if any(k == key or k.startswith(key + ".") for k in _named_keys(e.key)):
                raise ScenarioError(f"--set {item!r}: '{e.key}' {e.detail}", e.key,
                                    e.detail) from e
        raise
    return scenario


def _named_keys(key: str) -> list[str]:
    """'torque_control.kp/kd' -> ['torque_control.kp', 'torque_control.kd'] ('' -> [])."""
    if not key:
        return []
    head, _, last = key.rpartition(".")
    return [f"{head}.{k}" if head else k for k in last.split("/")]


def _check_keys(data: dict, schema: type, source: str, prefix: str) -> None:
    """Reject keys the dataclass does not have, naming the full dotted key."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if key not in fields:
            raise ScenarioError(
                f"{source}: unknown key '{dotted}' (valid here: {sorted(fields)})"
            )
        _check_value(value, _field_type(schema, key), source, dotted)


def _check_value(value, ftype, source: str, dotted: str) -> None:
    """Reject a value of the wrong type for its field, naming the key (mappings recursively)."""
    import typing

    if dataclasses.is_dataclass(ftype):
        if not isinstance(value, dict):
            raise ScenarioError(f"{source}: key '{dotted}' must be a mapping, got {value!r}",
                                dotted, "must be a mapping")
        _check_keys(value, ftype, source, dotted + ".")
        return
    if typing.get_origin(ftype) is list:
        (item_type,) = typing.get_args(ftype)
        if not isinstance(value, list):
            raise ScenarioError(f"{source}: key '{dotted}' must be a list of "
                                f"{item_type.__name__}, got {value!r}", dotted, "must be a list")
        for i, v in enumerate(value):
            _check_value(v, item_type, source, f"{dotted}[{i}]")
        return
    ok = True
    if ftype is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if isinstance(value, str):  # YAML 1.1 reads 1e-6 as a string; the loader converts it
            try:
                float(value)
                ok = True
            except ValueError:
                ok = False
    elif ftype is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif ftype is str:
        ok = isinstance(value, str)
    elif ftype is bool:
        ok = isinstance(value, bool)
    if not ok:
        what = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}
        raise ScenarioError(f"{source}: key '{dotted}' must be {what[ftype]}, got {value!r}",
                            dotted, f"must be {what[ftype]}")


def _field_type(schema: type, name: str):
    import typing

    return typing.get_type_hints(schema)[name]


def _apply_override(data: dict, item: str) -> None:
    source = f"--set {item!r}"
    if "=" not in item:
        raise ScenarioError(f"{source}: expected key=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    schema: type = Scenario
    node = data
    for i, part in enumerate(parts):
        fields = {f.name for f in dataclasses.fields(schema)}
        if part not in fields:
            raise ScenarioError(f"{source}: unknown key '{'.'.join(parts[: i + 1])}'")
        ftype = _field_type(schema, part)
        if i < len(parts) - 1:
            if not dataclasses.is_dataclass(ftype):
                raise ScenarioError(f"{source}: '{'.'.join(parts[: i + 1])}' has no sub-keys")
            node = node.setdefault(part, {})
            schema = ftype
    try:
        value = yaml_load(data=f"v: {raw}")["v"] if raw.strip() else ""
    except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
        raise ScenarioError(f"{source}: value {raw!r} does not parse: {e}") from e
    _check_value(value, ftype, source, key)
    node[parts[-1]] = value
    try:
        yaml_load_typed(schema=Scenario, data=yaml_dump(data))
    except (RuntimeError, ValueError, TypeError) as e:
        raise ScenarioError(f"{source}: {e}") from e


def _require(cond: bool, source: str, key: str, msg: str) -> None:
    if not cond:
        raise ScenarioError(f"{source}: '{key}' {msg}", key, msg)


def validate(s: Scenario, source: str = "<scenario>") -> None:
    """Range checks, each naming the key."""
    c = s.camera
    for k in ("fx", "fy"):
        _require(np.isfinite(getattr(c, k)) and getattr(c, k) > 0, source, f"camera.{k}",
                 f"must be a positive focal length in px, got {getattr(c, k)}")
    for k in ("cx", "cy"):
        _require(np.isfinite(getattr(c, k)), source, f"camera.{k}", "must be finite")
    _require(c.width > 0 and c.height > 0, source, "camera.width/height", "must be positive")
    _require(np.isfinite(c.rate_hz) and 0 < c.rate_hz <= 1000, source, "camera.rate_hz",
             f"must be in (0, 1000] Hz, got {c.rate_hz}")
    _require(c.model in CAMERA_MODELS, source, "camera.model",
             f"must be one of {CAMERA_MODELS}, got {c.model!r}")
    f = s.faults
    for key, hi in (("image_noise_std", 100.0), ("image_blur_px", 10.0)):
        v = getattr(f, key)
        _require(np.isfinite(v) and 0 <= v <= hi, source, f"faults.{key}",
                 f"must be in [0, {hi:g}], got {v}")
    _require(np.isfinite(f.image_lighting_change) and -0.9 <= f.image_lighting_change <= 2.0,
             source, "faults.image_lighting_change", f"must be in [-0.9, 2], got "
             f"{f.image_lighting_change}")
    for key in ("image_noise_std", "image_blur_px", "image_lighting_change"):
        _require(not (getattr(f, key) and c.model != "rendered"), source, f"faults.{key}",
                 "needs camera.model: rendered (the projected camera has no image)")
    _require(f.pixel_noise_px >= 0, source, "faults.pixel_noise_px", "must be >= 0")
    _require(f.latency_frames >= 0, source, "faults.latency_frames", "must be >= 0")
    _require(0 <= f.dropout < 1, source, "faults.dropout", "must be in [0, 1)")
    _require(len(f.intrinsics_error) == 4 and all(abs(x) < 0.5 for x in f.intrinsics_error),
             source, "faults.intrinsics_error", "must be 4 fractions (fx, fy, cx, cy) below 0.5")
    _require(-0.9 < f.depth_error < 10, source, "faults.depth_error", "must be in (-0.9, 10)")
    _require(0 < f.torque_limit_scale <= 10, source, "faults.torque_limit_scale",
             "must be in (0, 10]")
    t = s.target
    _require(len(t.size_m) == 3 and all(x > 0 for x in t.size_m), source, "target.size_m",
             "must be 3 positive edge lengths (m)")
    _require(t.motion in ("static", "linear", "circular"), source, "target.motion",
             f"must be static, linear or circular, got {t.motion!r}")
    _require(len(t.velocity_mps) == 3, source, "target.velocity_mps", "must have 3 entries")
    _require(t.period_s > 0, source, "target.period_s", "must be > 0")
    k = s.task
    _require(len(k.desired_q) == 6, source, "task.desired_q", "must have 6 joint angles (rad)")
    _require(len(k.target_xyz_in_camera) == 3 and k.target_xyz_in_camera[2] > 0.05, source,
             "task.target_xyz_in_camera", "must be 3 values with z > 0.05 m (in front)")
    _require(len(k.target_rpy_deg_in_camera) == 3, source, "task.target_rpy_deg_in_camera",
             "must have 3 entries")
    _require(len(k.initial_joint_offset) == 6, source, "task.initial_joint_offset",
             "must have 6 entries (rad)")
    _require(len(k.initial_q) in (0, 6), source, "task.initial_q", "must be empty or 6 angles")
    ctl = s.controller
    _require(ctl.name in CONTROLLERS, source, "controller.name",
             f"must be one of {CONTROLLERS}, got {ctl.name!r}")
    _require(ctl.intrinsics in ("true", "calibrated"), source, "controller.intrinsics",
             "must be true or calibrated")
    _require(ctl.ibvs.gain > 0, source, "controller.ibvs.gain", "must be > 0")
    _require(0 <= ctl.ibvs.feedforward <= 1, source, "controller.ibvs.feedforward",
             "must be in [0, 1]")
    _require(ctl.ibvs.depth_policy in ("current", "desired", "mean"), source,
             "controller.ibvs.depth_policy", "must be current, desired or mean")
    _require(ctl.rives.gain > 0, source, "controller.rives.gain", "must be > 0")
    _require(ctl.rives.variant in ("vision", "egt"), source, "controller.rives.variant",
             "must be vision or egt")
    _require(bool(ctl.ann.checkpoint.strip()), source, "controller.ann.checkpoint",
             "must be a checkpoint path (relative to the project root or absolute)")
    _require(np.isfinite(ctl.ann.ood_threshold) and ctl.ann.ood_threshold > 0, source,
             "controller.ann.ood_threshold", f"must be > 0, got {ctl.ann.ood_threshold}")
    _require(ctl.rives.switch_threshold > 0, source, "controller.rives.switch_threshold",
             "must be > 0 (rad)")
    _require(ctl.rives.translation_gain >= 0, source, "controller.rives.translation_gain",
             "must be >= 0")
    _require(ctl.rives.final_px >= 0, source, "controller.rives.final_px", "must be >= 0 (px)")
    cal = s.calibration
    _require(1 <= cal.poses <= 100, source, "calibration.poses", "must be in [1, 100]")
    _require(np.isfinite(cal.noise_px) and cal.noise_px >= 0, source, "calibration.noise_px",
             "must be >= 0 px")
    _require(cal.method in ("lsq", "dlt"), source, "calibration.method", "must be lsq or dlt")
    _require(0.2 <= cal.rig_distance_m <= 2.0, source, "calibration.rig_distance_m",
             "must be in [0.2, 2] m")
    _require(s.duration_s > 0, source, "duration_s", "must be > 0")
    _require(s.converge_px > 0, source, "converge_px", "must be > 0")
    tc = s.torque_control
    _require(tc.kp > 0 and tc.kd >= 0, source, "torque_control.kp/kd", "must be positive")
    _require(0 < tc.plant_time_step_s <= 0.01, source, "torque_control.plant_time_step_s",
             "must be in (0, 0.01] s")
    _require(tc.command_filter_s > 0, source, "torque_control.command_filter_s", "must be > 0")
    _require(tc.plant_time_step_s <= 0.5 / c.rate_hz, source, "camera.rate_hz",
             "must be at most half the plant rate")
    from models.puma560 import JOINT_LIMITS_RAD

    start = k.initial_q or (np.asarray(k.desired_q) + np.asarray(k.initial_joint_offset)).tolist()
    start_key = "task.initial_q" if k.initial_q else "task.initial_joint_offset"
    for key, q in (("task.desired_q", k.desired_q), (start_key, start)):
        qa = np.asarray(q)
        _require(bool(np.all((qa >= JOINT_LIMITS_RAD[:, 0]) & (qa <= JOINT_LIMITS_RAD[:, 1]))),
                 source, key, f"puts the arm outside the joint limits: {np.round(qa, 3).tolist()}")
    _require(s.seed >= 0, source, "seed", f"must be >= 0, got {s.seed}")
    _require(s.divergence_frames >= 2, source, "divergence_frames", "must be >= 2 frames")
    _require(s.target.radius_m >= 0, source, "target.radius_m", "must be >= 0 m")
    _require(s.torque_control.ki >= 0, source, "torque_control.ki", "must be >= 0")
