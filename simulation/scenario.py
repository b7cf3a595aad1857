"""The `Scenario` dataclass, loaded with `pydrake.common.yaml.yaml_load_typed`.

A run is reproducible from its scenario file and seed. Every key has a default here; a YAML
file overrides what it names. Unknown keys, a key given twice (with its line), wrong types and
out-of-range values raise `ScenarioError` naming the key and where it came from (file or
--set). A --set whose value is a mapping merges into that section
(`--set 'camera={fx: 900}'` is `--set camera.fx=900`; the section's other keys stay).
"""


import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed

from common.seeds import SEED_LIMIT
from common.yaml_check import YamlError, check_yaml_mapping
from models.target import target_marks
from vision.camera import PinholeCamera
from vision.depth_source import DEPTH_SOURCES
from vision.errors import VisionError
from vision.pose_estimation import check_pose_model

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "case_study"
CONTROLLERS = ("ibvs", "rives", "ann", "pbvs", "ibvs2half", "partitioned")
GAIN_SCHEDULES = ("constant", "adaptive")
POSE_SOURCES = ("estimated", "ground_truth")
CAMERA_MODELS = ("projected", "rendered")
CAMERA_RENDERERS = ("auto", "gl", "vtk")  # camera.renderer (simulation.render_camera)
CAMERA_LOOKS = ("auto", "dim", "bright")  # camera.look (simulation.render_camera.scene_look)


class ScenarioError(ValueError):
    """A scenario file or override is unknown, malformed or out of range.

    `key` is the dotted key at fault when one is known, `detail` what is wrong with it.
    """

    def __init__(self, message: str, key: str = "", detail: str = "") -> None:
        super().__init__(message)
        self.key = key
        self.detail = detail


# The parameter dataclasses below are lists of named defaults; runs of `name: type = value`
# lines look alike (to the `duplicates` tool, e.g. vision.mark_detection.DetectorParams) in form
# only.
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
    # rendered only: the render engine, auto | gl (RenderEngineGl, needs an X display; a
    # virtual one is started when there is none) | vtk (RenderEngineVtk, headless)
    renderer: str = "auto"
    # rendered only: the target's paint and light, auto (dim without image faults, bright
    # with any) | dim (every pixel's luma < 1/16: VTK's FXAA never acts, gl = vtk) | bright
    # (the marks at HSV value 0.8: the look to sweep image faults from zero with)
    look: str = "auto"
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
class SensingParams:
    """What the controller receives besides the features (vision.depth_source).

    depth: true (the simulator's exact depths: an oracle, no monocular camera measures them)
    | desired (the marks' depths at the desired pose) | estimated (from the image alone: the
    target pose by PnP on the known marks, vision.pose_estimation) | measured (the rendered
    camera's depth image at the detected mark; needs camera.model: rendered). The network's
    1/Z input uses the same depths.
    """

    depth: str = "true"
    # estimated: largest RMS reprojection error of an accepted pose (px). A 5 % calibration
    # error with fx and fy off in opposite senses leaves ~7 px on the case study's view (no
    # rigid pose explains it): 20 px, as PBVS's gate, so such a camera still gets estimates.
    pose_max_rms_px: float = 20.0


@dataclass
class TargetParams:
    """The target box (its 8 marks sit near its corners, models.target.target_marks) and its
    motion in W."""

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
    ood_margin: float = 0.05  # an input beyond its training box by this share of its span: OOD
    on_out_of_distribution: str = "continue"  # continue | teacher (analytic law) | stop
    newton_steps: int = 1  # Newton steps on the joint network's map with the forward J_C (0..3)


@dataclass
class PbvsParams:
    """Position-based servo (controllers/pbvs.py), features (c*t_c, theta u)."""

    gain: float = 4.0  # lambda (1/s)
    pose: str = "estimated"  # estimated (PnP on the marks) | ground_truth (a reference)
    max_rms_px: float = 20.0  # largest RMS reprojection error of an accepted pose (px)


@dataclass
class Ibvs2HalfParams:
    """2 1/2-D visual servoing (controllers/ibvs2half.py)."""

    gain: float = 4.0  # lambda (1/s)


@dataclass
class PartitionedParams:
    """XY/Z-partitioned IBVS (controllers/partitioned.py)."""

    gain: float = 4.0  # lambda of (v_x, v_y, w_x, w_y) (1/s)
    rotation_gain: float = 4.0  # gamma of w_z on the segment angle (1/s)
    translation_gain: float = 2.0  # gamma of v_z on ln(sigma*/sigma) (m/s)


@dataclass
class AdaptiveGainParams:
    """ViSP's adaptive gain lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf, x the
    infinity norm of the law's task error (normalized image coordinates, m, rad); defaults
    from ViSP's documentation example vpAdaptiveGain(4, 0.4, 30)."""

    lambda_0: float = 4.0  # gain at zero error (1/s)
    lambda_inf: float = 0.4  # gain at infinite error (1/s)
    lambda_prime_0: float = 30.0  # |slope| of the gain at zero error


@dataclass
class ControllerParams:
    name: str = "ibvs"  # ibvs | rives | ann | pbvs | ibvs2half | partitioned
    intrinsics: str = "true"  # true | calibrated (estimated by run.py calibrate's procedure)
    sigma_threshold: float = 0.02  # smallest singular value of J_C where damping starts
    max_damping: float = 0.05  # damping at a singularity
    gain_schedule: str = "constant"  # constant (each law's gain) | adaptive (see adaptive)
    adaptive: AdaptiveGainParams = field(default_factory=AdaptiveGainParams)
    ibvs: IbvsParams = field(default_factory=IbvsParams)
    rives: RivesParams = field(default_factory=RivesParams)
    ann: AnnParams = field(default_factory=AnnParams)
    pbvs: PbvsParams = field(default_factory=PbvsParams)
    ibvs2half: Ibvs2HalfParams = field(default_factory=Ibvs2HalfParams)
    partitioned: PartitionedParams = field(default_factory=PartitionedParams)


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
    sensing: SensingParams = field(default_factory=SensingParams)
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
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"cannot read scenario file {path}: {e}") from e
    if not text.strip():
        raise ScenarioError(f"scenario file {path} is empty")
    try:
        data = yaml_load(data=text) or {}
    except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
        raise ScenarioError(f"scenario file {path} is not valid YAML: {e}") from e
    try:
        check_yaml_mapping(text, f"scenario file {path}")  # a key given twice, with its line
    except YamlError as e:
        raise ScenarioError(str(e)) from None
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
        if overrides and _valid_without_overrides(name_or_path):
            # Another key's check failed because of the overrides (e.g. --set camera.width=1
            # puts the file's camera.cx outside the image): name them all.
            given = ", ".join(f"--set {item!r}" for item in overrides)
            raise ScenarioError(f"{given} (on {path}): '{e.key}' {e.detail}", e.key,
                                e.detail) from e
        raise
    return scenario


def _valid_without_overrides(name_or_path: str) -> bool:
    try:
        load_scenario(name_or_path)
    except ScenarioError:
        return False
    return True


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
        value = data[key] = _word(value, _field_type(schema, key))
        _check_value(value, _field_type(schema, key), source, dotted)


def _word(value, ftype):
    """YAML 1.1 reads the words true / false as booleans; a string key that takes them as
    values (sensing.depth: true, controller.intrinsics: true) gets the word back."""
    if ftype is str and isinstance(value, bool):
        return "true" if value else "false"
    return value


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
            raise ScenarioError(f"{source}: unknown key '{'.'.join(parts[: i + 1])}' "
                                f"(valid here: {sorted(fields)})")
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
    value = _word(value, ftype)
    _check_value(value, ftype, source, key)
    if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
        # A mapping merges into the section (documented): --set 'camera={fx: 1}' is
        # --set camera.fx=1, the section's other keys stay as the file gave them.
        _merge(node[parts[-1]], value)
    else:
        node[parts[-1]] = value
    try:
        yaml_load_typed(schema=Scenario, data=yaml_dump(data))
    except (RuntimeError, ValueError, TypeError) as e:
        raise ScenarioError(f"{source}: {e}") from e


def _merge(into: dict, new: dict) -> None:
    """Deep-merge mapping `new` into `into` (mappings merge, everything else replaces)."""
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def _require(cond: bool, source: str, key: str, msg: str) -> None:
    if not cond:
        raise ScenarioError(f"{source}: '{key}' {msg}", key, msg)


def _check_finite(obj, source: str, prefix: str = "") -> None:
    """Every number in the scenario is finite (inf and nan are refused, naming the key)."""
    for f in dataclasses.fields(obj):
        key, v = f"{prefix}{f.name}", getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            _check_finite(v, source, key + ".")
            continue
        items = enumerate(v) if isinstance(v, list) else [(None, v)]
        for i, x in items:
            if isinstance(x, float) and not np.isfinite(x):
                k = key if i is None else f"{key}[{i}]"
                raise ScenarioError(f"{source}: '{k}' must be finite, got {x}", key,
                                    f"must be finite, got {x}")


# Upper bounds that keep every key physically sensible (a value past them is a typo).
MAX_FOCAL_PX = 1e5
MAX_IMAGE_PX = 16384
MAX_DURATION_S = 3600.0
MAX_GAIN = 1e3  # 1/s


def _in(x: float, lo: float, hi: float) -> bool:
    return bool(lo <= x <= hi)


def validate(s: Scenario, source: str = "<scenario>") -> None:
    """Range checks, each naming the key; then every other number must be finite."""
    c = s.camera
    for k in ("fx", "fy"):
        _require(0 < getattr(c, k) <= MAX_FOCAL_PX, source, f"camera.{k}",
                 f"must be a positive focal length in px, at most {MAX_FOCAL_PX:g}, "
                 f"got {getattr(c, k)}")
    _require(0 < c.width <= MAX_IMAGE_PX and 0 < c.height <= MAX_IMAGE_PX, source,
             "camera.width/height", f"must be in [1, {MAX_IMAGE_PX}] px")
    for k, size in (("cx", c.width), ("cy", c.height)):
        _require(_in(getattr(c, k), 0.0, size), source, f"camera.{k}",
                 f"must lie in the image, [0, {size}] px, got {getattr(c, k)}")
    _require(np.isfinite(c.rate_hz) and 0 < c.rate_hz <= 1000, source, "camera.rate_hz",
             f"must be in (0, 1000] Hz, got {c.rate_hz}")
    _require(c.model in CAMERA_MODELS, source, "camera.model",
             f"must be one of {CAMERA_MODELS}, got {c.model!r}")
    _require(c.renderer in CAMERA_RENDERERS, source, "camera.renderer",
             f"must be one of {CAMERA_RENDERERS}, got {c.renderer!r}")
    _require(c.look in CAMERA_LOOKS, source, "camera.look",
             f"must be one of {CAMERA_LOOKS}, got {c.look!r}")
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
    _require(f.pixel_noise_px <= 100, source, "faults.pixel_noise_px", "must be <= 100 px")
    _require(0 <= f.latency_frames <= 100, source, "faults.latency_frames",
             "must be in [0, 100] frames")
    _require(0 <= f.dropout < 1, source, "faults.dropout", "must be in [0, 1)")
    _require(len(f.intrinsics_error) == 4 and all(abs(x) < 0.5 for x in f.intrinsics_error),
             source, "faults.intrinsics_error", "must be 4 fractions (fx, fy, cx, cy) below 0.5")
    _require(-0.9 < f.depth_error < 10, source, "faults.depth_error", "must be in (-0.9, 10)")
    _require(0 < f.torque_limit_scale <= 10, source, "faults.torque_limit_scale",
             "must be in (0, 10]")
    t = s.target
    _validate_sensing(s, source)
    _require(len(t.size_m) == 3 and all(0 < x <= 5 for x in t.size_m), source, "target.size_m",
             "must be 3 positive edge lengths (m), at most 5 m")
    _require(t.motion in ("static", "linear", "circular"), source, "target.motion",
             f"must be static, linear or circular, got {t.motion!r}")
    _require(len(t.velocity_mps) == 3 and all(abs(x) <= 5 for x in t.velocity_mps), source,
             "target.velocity_mps", "must have 3 entries of at most 5 m/s")
    _require(_in(t.period_s, 0.1, MAX_DURATION_S), source, "target.period_s",
             f"must be in [0.1, {MAX_DURATION_S:g}] s")
    _require(_in(t.radius_m, 0.0, 2.0), source, "target.radius_m", "must be in [0, 2] m")
    k = s.task
    _require(len(k.desired_q) == 6, source, "task.desired_q", "must have 6 joint angles (rad)")
    _require(len(k.target_xyz_in_camera) == 3 and 0.05 < k.target_xyz_in_camera[2] <= 10
             and all(abs(x) <= 10 for x in k.target_xyz_in_camera), source,
             "task.target_xyz_in_camera", "must be 3 values in m with 0.05 < z <= 10 (in front)")
    _require(len(k.target_rpy_deg_in_camera) == 3
             and all(abs(x) <= 360 for x in k.target_rpy_deg_in_camera), source,
             "task.target_rpy_deg_in_camera", "must have 3 angles within +-360 deg")
    _require(len(k.initial_joint_offset) == 6, source, "task.initial_joint_offset",
             "must have 6 entries (rad)")
    _require(len(k.initial_q) in (0, 6), source, "task.initial_q", "must be empty or 6 angles")
    ctl = s.controller
    _require(ctl.name in CONTROLLERS, source, "controller.name",
             f"must be one of {CONTROLLERS}, got {ctl.name!r}")
    _require(ctl.intrinsics in ("true", "calibrated"), source, "controller.intrinsics",
             "must be true or calibrated")
    _require(0 < ctl.sigma_threshold <= 1, source, "controller.sigma_threshold",
             "must be in (0, 1]")
    _require(0 <= ctl.max_damping <= 1, source, "controller.max_damping", "must be in [0, 1]")
    _require(0 < ctl.ibvs.gain <= MAX_GAIN, source, "controller.ibvs.gain",
             f"must be in (0, {MAX_GAIN:g}] 1/s")
    _require(0 <= ctl.ibvs.secondary_gain <= MAX_GAIN, source, "controller.ibvs.secondary_gain",
             f"must be in [0, {MAX_GAIN:g}]")
    _require(0 <= ctl.ibvs.feedforward <= 1, source, "controller.ibvs.feedforward",
             "must be in [0, 1]")
    _require(ctl.ibvs.depth_policy in ("current", "desired", "mean"), source,
             "controller.ibvs.depth_policy", "must be current, desired or mean")
    _require(0 < ctl.rives.gain <= MAX_GAIN, source, "controller.rives.gain",
             f"must be in (0, {MAX_GAIN:g}] 1/s")
    _require(ctl.rives.variant in ("vision", "egt"), source, "controller.rives.variant",
             "must be vision or egt")
    _require(bool(ctl.ann.checkpoint.strip()), source, "controller.ann.checkpoint",
             "must be a checkpoint path (relative to the project root or absolute)")
    _require(0 <= ctl.ann.ood_margin <= 100, source, "controller.ann.ood_margin",
             f"must be in [0, 100] (a share of each input's training span), got "
             f"{ctl.ann.ood_margin}")
    _require(0 <= ctl.ann.newton_steps <= 3, source, "controller.ann.newton_steps",
             f"must be in [0, 3], got {ctl.ann.newton_steps}")
    _require(ctl.ann.on_out_of_distribution in ("continue", "teacher", "stop"), source,
             "controller.ann.on_out_of_distribution",
             f"must be continue, teacher or stop, got {ctl.ann.on_out_of_distribution!r}")
    _require(0 < ctl.rives.switch_threshold <= 10, source, "controller.rives.switch_threshold",
             "must be in (0, 10] rad")
    _require(0 <= ctl.rives.translation_gain <= MAX_GAIN, source,
             "controller.rives.translation_gain", f"must be in [0, {MAX_GAIN:g}]")
    _require(0 <= ctl.rives.final_px <= 1e4, source, "controller.rives.final_px",
             "must be in [0, 1e4] px")
    _require(ctl.gain_schedule in GAIN_SCHEDULES, source, "controller.gain_schedule",
             f"must be one of {GAIN_SCHEDULES}, got {ctl.gain_schedule!r}")
    for key in ("lambda_0", "lambda_inf"):
        v = getattr(ctl.adaptive, key)
        _require(0 < v <= MAX_GAIN, source, f"controller.adaptive.{key}",
                 f"must be in (0, {MAX_GAIN:g}] 1/s, got {v}")
    _require(0 <= ctl.adaptive.lambda_prime_0 <= 1e6, source, "controller.adaptive.lambda_prime_0",
             f"must be in [0, 1e6], got {ctl.adaptive.lambda_prime_0}")
    for key, v in (("pbvs.gain", ctl.pbvs.gain), ("ibvs2half.gain", ctl.ibvs2half.gain),
                   ("partitioned.gain", ctl.partitioned.gain),
                   ("partitioned.rotation_gain", ctl.partitioned.rotation_gain),
                   ("partitioned.translation_gain", ctl.partitioned.translation_gain)):
        _require(0 < v <= MAX_GAIN, source, f"controller.{key}",
                 f"must be in (0, {MAX_GAIN:g}], got {v}")
    _require(ctl.pbvs.pose in POSE_SOURCES, source, "controller.pbvs.pose",
             f"must be one of {POSE_SOURCES}, got {ctl.pbvs.pose!r}")
    _require(0 < ctl.pbvs.max_rms_px <= 1e3, source, "controller.pbvs.max_rms_px",
             f"must be in (0, 1000] px, got {ctl.pbvs.max_rms_px}")
    cal = s.calibration
    _require(1 <= cal.poses <= 100, source, "calibration.poses", "must be in [1, 100]")
    _require(0 <= cal.noise_px <= 100, source, "calibration.noise_px", "must be in [0, 100] px")
    _require(cal.method in ("lsq", "dlt"), source, "calibration.method", "must be lsq or dlt")
    _require(0.2 <= cal.rig_distance_m <= 2.0, source, "calibration.rig_distance_m",
             "must be in [0.2, 2] m")
    _require(0 < s.duration_s <= MAX_DURATION_S, source, "duration_s",
             f"must be > 0 and at most {MAX_DURATION_S:g} s, got {s.duration_s}")
    _require(0 < s.converge_px <= 1000, source, "converge_px", "must be in (0, 1000] px")
    tc = s.torque_control
    _require(0 < tc.kp <= 1e6 and 0 <= tc.kd <= 1e4, source, "torque_control.kp/kd",
             "must be positive (kp <= 1e6 1/s^2, kd <= 1e4 1/s)")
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
    _require(0 <= s.seed < SEED_LIMIT, source, "seed", f"must be in [0, 2^32), got {s.seed}")
    _require(2 <= s.divergence_frames <= 100_000, source, "divergence_frames",
             "must be in [2, 100000] frames")
    _require(0 <= s.torque_control.ki <= 1e6, source, "torque_control.ki", "must be in [0, 1e6]")
    _check_finite(s, source)


def depth_source_unusable(law: str, depth: str) -> str | None:
    """Why the law named law (a controller.name, or a network's teacher) cannot servo on the
    depth source depth (a sensing.depth value), or None. 2 1/2-D's depth feature
    log(Z / Z*) and its virtual plane's depth ratios are identically 0 and 1 with the desired
    depths (Z = Z*): it never corrects the depth error (0 of 20 trials converged, kinematic
    loop, seed 0, no faults)."""
    if law == "ibvs2half" and depth == "desired":
        return ("desired cannot serve controller ibvs2half: its depth error log(Z / Z*) is then "
                "always 0, so it never servoes the distance (use estimated or true)")
    return None


def _validate_sensing(s: Scenario, source: str) -> None:
    d = s.sensing.depth
    _require(d in DEPTH_SOURCES, source, "sensing.depth",
             f"must be one of {DEPTH_SOURCES}, got {d!r}")
    _require(not (d == "measured" and s.camera.model != "rendered"), source, "sensing.depth",
             "measured needs camera.model: rendered (the projected camera has no depth image)")
    _require(np.isfinite(s.sensing.pose_max_rms_px) and 0 < s.sensing.pose_max_rms_px <= 100,
             source, "sensing.pose_max_rms_px", "must be in (0, 100] px")
    if s.controller.name == "ibvs" and s.controller.ibvs.depth_policy == "desired":
        # That law builds L from the desired view alone and never reads the received depths.
        for key, on in (("faults.depth_error", s.faults.depth_error != 0.0),
                        ("sensing.depth", d != "true")):
            _require(not on, source, key, "has no effect with controller.ibvs.depth_policy: "
                     "desired (L is built from the desired features and depths alone)")
    if s.controller.name == "pbvs":
        # PBVS servoes on the pose it estimates from the marks' pixels (or the true pose for
        # pose: ground_truth); it never reads the received depths.
        for key, on in (("faults.depth_error", s.faults.depth_error != 0.0),
                        ("sensing.depth", d != "true")):
            _require(not on, source, key, "has no effect with controller.name: pbvs (the law "
                     "estimates the target's pose from the pixels and never reads the depths)")
    reason = depth_source_unusable(s.controller.name, d)
    _require(reason is None, source, "sensing.depth", reason or "")
    if d == "estimated":
        t = s.target
        if len(t.size_m) == 3 and all(np.isfinite(x) and x > 0 for x in t.size_m):
            try:
                check_pose_model(target_marks(np.asarray(t.size_m, float)), "target marks")
            except VisionError as e:
                _require(False, source, "target.size_m",
                         f"cannot give a pose for sensing.depth: estimated ({e})")


def scenario_yaml(s: Scenario) -> str:
    """The resolved scenario as YAML (every key, defaults included): load_scenario(path) of
    this text gives the same Scenario back, so a run's output folder reproduces it."""
    return yaml_dump(dataclasses.asdict(s))


def true_camera(s: Scenario) -> PinholeCamera:
    """The scenario's true camera (the projector's and the renderer's intrinsics)."""
    c = s.camera
    return PinholeCamera(c.fx, c.fy, c.cx, c.cy, c.width, c.height)
