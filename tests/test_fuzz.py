"""Property and fuzz tests: random and adversarial input to vision/ and the scenario loader.

Every input either gives a result that passes the function's invariants or raises the
documented error (a VisionError subclass, or ScenarioError) -- never a silent NaN/inf and
never another exception type. Inputs include huge and tiny magnitudes, duplicated points,
collinear/coplanar sets and NaN/inf.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from simulation.scenario import Scenario, ScenarioError, load_scenario, validate
from vision import (
    PinholeCamera,
    VisionError,
    axis_angle_from_rotation,
    decompose_essential,
    decompose_projection_matrix,
    epipoles,
    estimate_fundamental,
    estimate_projection_matrix,
    interaction_matrix,
    invert_pose,
    is_rotation,
    rotation_from_axis_angle,
    rotation_from_rpy,
    sampson_distance,
    symmetric_epipolar_distance,
)

# derandomize: the same examples every run, so the suite (and the strict xfails) is stable.
FUZZ = settings(max_examples=120, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# Floats across many magnitudes, with the specials mixed in now and then. EXTREME adds the
# ends of the double range (see test_extreme_magnitudes at the end).
MAGNITUDES = st.sampled_from([1e-12, 1e-6, 1e-3, 1.0, 1e3, 1e6, 1e12])
EXTREME = st.sampled_from([1e-300, 1e-150, 1e150, 1e300])
MODERATE = st.one_of(st.just(0.0), st.floats(1e-3, 1e3), st.floats(-1e3, -1e-3))
SPECIAL = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0])


@st.composite
def arrays(draw, shape, mags=MAGNITUDES, allow_special: bool = True) -> np.ndarray:
    """A float array of `shape`: a base of moderate values scaled by one of `mags`, perhaps
    with a duplicated row, a flattened coordinate and a NaN/inf/0."""
    a = draw(hnp.arrays(np.float64, shape, elements=MODERATE))
    a = a * draw(mags)
    if len(shape) == 2 and shape[0] > 1 and draw(st.booleans()):
        i, j = draw(st.integers(0, shape[0] - 1)), draw(st.integers(0, shape[0] - 1))
        a[i] = a[j]  # duplicate a point
    if len(shape) == 2 and shape[0] > 2 and draw(st.integers(0, 4)) == 0:
        a[:, -1] = a[0, -1]  # flatten one coordinate: collinear / coplanar sets
    if allow_special and draw(st.integers(0, 5)) == 0:
        idx = tuple(draw(st.integers(0, s - 1)) for s in shape)
        a[idx] = draw(SPECIAL)
    return a


def ranges(test):
    """Run `test` over the ordinary range (1e-12 .. 1e12) and over the double's extremes
    (1e+-150, 1e+-300); EXTREME_XFAIL lists the functions that do not yet hold there."""
    marks = ()
    if test.__name__ in EXTREME_XFAIL:
        marks = pytest.mark.xfail(strict=True, reason=EXTREME_XFAIL[test.__name__])
    return pytest.mark.parametrize("mags", [
        pytest.param(MAGNITUDES, id="ordinary"),
        pytest.param(EXTREME, id="extreme", marks=marks),
    ])(test)


# Known gaps at the ends of the double range, reported to vision/'s owner (strict: an XPASS
# fails, so the entry must be removed once fixed).
EXTREME_XFAIL: dict[str, str] = {}


def call(f, *args, **kwargs):
    """f(*args, **kwargs) with numpy's floating-point warnings off: intermediate overflow at
    1e300 is allowed, only the result (or the exception type) is judged."""
    with np.errstate(all="ignore"):
        return f(*args, **kwargs)


def point_count(lo: int, hi: int):
    return st.integers(lo, hi)


def assert_finite(*xs) -> None:
    for x in xs:
        assert np.all(np.isfinite(np.asarray(x, float))), x


# ----------------------------------------------------------------------------- epipolar
@ranges
@FUZZ
@given(data=st.data(), n=point_count(5, 20), raise_on_degenerate=st.booleans())
def test_estimate_fundamental(data, n, raise_on_degenerate, mags):
    uv1 = data.draw(arrays((n, 2), mags))
    uv2 = data.draw(arrays((n, 2), mags))
    if data.draw(st.booleans()):
        uv2 = call(lambda: uv1 + 1e-3 * uv2)  # a small displacement: near-zero baseline
    try:
        est = call(estimate_fundamental, uv1, uv2, raise_on_degenerate=raise_on_degenerate)
    except VisionError:
        return
    assert n >= 8
    assert_finite(est.F, est.singular_values, est.degeneracy, est.residual)
    assert 0.0 <= est.degeneracy <= 1.0 and est.residual >= 0.0
    norm = np.linalg.norm(est.F)
    assert norm == 0.0 or abs(norm - 1.0) < 1e-9
    if norm:
        s = np.linalg.svd(est.F, compute_uv=False)
        assert s[2] <= 1e-6 * s[0]  # rank 2
    assert est.degenerate == bool(est.reason)
    if raise_on_degenerate:
        assert not est.degenerate


@ranges
@FUZZ
@given(data=st.data(), n=point_count(1, 10))
def test_epipolar_distances_and_epipoles(data, n, mags):
    F = data.draw(arrays((3, 3), mags))
    uv1, uv2 = data.draw(arrays((n, 2), mags)), data.draw(arrays((n, 2), mags))
    for f in (sampson_distance, symmetric_epipolar_distance):
        try:
            d = call(f, F, uv1, uv2)
        except VisionError:
            continue
        assert d.shape == (n,) and np.all(d >= 0)
        assert_finite(d)
    try:
        ep = call(epipoles, F)
    except VisionError:
        return
    for e in (ep.e1, ep.e2):
        assert_finite(e)
        assert abs(np.linalg.norm(e) - 1.0) < 1e-9
    Fs = F / np.abs(F).max()  # F is defined up to scale; avoid overflow in the check
    s = np.linalg.svd(Fs, compute_uv=False)
    assert np.linalg.norm(Fs @ ep.e1) <= 1e-6 * s[0] + s[2] * 1.0001
    assert np.linalg.norm(ep.e2 @ Fs) <= 1e-6 * s[0] + s[2] * 1.0001


@ranges
@FUZZ
@given(data=st.data())
def test_decompose_essential(data, mags):
    E = data.draw(arrays((3, 3), mags))
    try:
        sols = call(decompose_essential, E)
    except VisionError:
        return
    assert len(sols) == 4
    for R, t in sols:
        assert_finite(R, t)
        assert is_rotation(R, tol=1e-6) and abs(np.linalg.norm(t) - 1.0) < 1e-9


# ----------------------------------------------------------------------------- calibration
@ranges
@FUZZ
@given(data=st.data(), n=point_count(3, 15), method=st.sampled_from(["lsq", "dlt"]))
def test_estimate_projection_matrix(data, n, method, mags):
    p = data.draw(arrays((n, 3), mags))
    uv = data.draw(arrays((n, 2), mags))
    try:
        M = call(estimate_projection_matrix, p, uv, method=method)
    except VisionError:
        return
    assert n >= 6 and M.shape == (3, 4)
    assert_finite(M)
    if method == "lsq":
        assert M[2, 3] == 1.0


@ranges
@FUZZ
@given(data=st.data())
def test_decompose_projection_matrix(data, mags):
    M = data.draw(arrays((3, 4), mags))
    try:
        K, R, p = call(decompose_projection_matrix, M)
    except VisionError:
        return
    assert_finite(K, R, p)
    assert np.allclose(np.tril(K, -1), 0.0) and np.all(np.diag(K) > 0) and K[2, 2] == 1.0
    assert is_rotation(R, tol=1e-6)
    m = np.abs(M).max()
    P = K @ np.column_stack([R, p])  # M up to scale: compared with M / m, no overflow
    Mn = M / m
    scale = Mn[2, :3] @ P[2, :3] / (P[2, :3] @ P[2, :3])  # Mn = scale P
    s = np.linalg.svd(Mn[:, :3], compute_uv=False)
    tol = 1e-9 * s[0] / s[2]  # rounding grows with cond(M[:, :3])
    assert call(lambda: np.allclose(scale * P, Mn, rtol=1e-6, atol=tol))


# ----------------------------------------------------------------------------- camera
@ranges
@FUZZ
@given(data=st.data(), w=st.one_of(st.integers(-5, 5000), st.floats(0.5, 10.0), st.booleans()))
def test_pinhole_camera_constructor(data, mags, w):
    fx, cx = (data.draw(st.one_of(SPECIAL, st.builds(lambda a, m: a * m, MODERATE, mags)))
              for _ in range(2))
    try:
        cam = call(PinholeCamera, fx, 500.0, cx, 240.0, w, 480)
    except VisionError:
        return
    assert np.isfinite(cam.fx) and cam.fx > 0 and np.isfinite(cam.cx)
    assert isinstance(cam.width, int) and cam.width > 0
    assert_finite(cam.K, cam.K_inv)


CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


@ranges
@FUZZ
@given(data=st.data(), n=point_count(1, 12))
def test_project_and_interaction_matrix(data, n, mags):
    p = data.draw(arrays((n, 3), mags))
    try:
        uv, Z = call(CAM.project, p)
    except VisionError:
        pass
    else:
        assert_finite(uv, Z)
        vis = CAM.visible(uv, Z)
        assert np.all(Z[vis] > 0)
        assert np.all((uv[vis] >= 0) & (uv[vis] < [CAM.width, CAM.height]))
    uv = data.draw(arrays((n, 2), mags))
    Z = data.draw(arrays((n,), mags))
    if data.draw(st.booleans()):
        Z = np.abs(Z)  # mostly in front, so the matrix is formed
    try:
        L = call(interaction_matrix, uv, Z, CAM)
    except VisionError:
        return
    assert L.shape == (2 * n, 6)
    assert_finite(L)


# ----------------------------------------------------------------------------- transforms
@ranges
@FUZZ
@given(data=st.data())
def test_rotations(data, mags):
    rpy, w = data.draw(arrays((3,), mags)), data.draw(arrays((3,), mags))
    try:
        R = call(rotation_from_rpy, rpy)
    except VisionError:
        pass
    else:
        assert_finite(R)
        assert is_rotation(R, tol=1e-6)
    try:
        R = call(rotation_from_axis_angle, w)
    except VisionError:
        return
    assert_finite(R)
    assert is_rotation(R, tol=1e-6)
    theta_u = axis_angle_from_rotation(R)
    assert_finite(theta_u)
    assert np.linalg.norm(theta_u) <= np.pi + 1e-9
    assert np.allclose(call(rotation_from_axis_angle, theta_u), R, atol=1e-6)


@ranges
@FUZZ
@given(data=st.data())
def test_invert_pose(data, mags):
    X = data.draw(arrays((4, 4), mags))
    try:
        Xi = call(invert_pose, X)
    except VisionError:
        return
    assert_finite(Xi)
    assert call(lambda: np.allclose(Xi @ X, np.eye(4), atol=1e-6 * (1 + np.abs(X).max())))


def test_camera_with_unrepresentable_intrinsics_is_rejected_or_finite():
    try:
        cam = call(PinholeCamera, 8.077092467974935e-298, 500.0, 145201336794.0, 240.0, 1, 480)
    except VisionError:
        return
    assert_finite(cam.K, cam.K_inv)


# ----------------------------------------------------------------------------- scenarios
KEYS = {
    "camera": ["fx", "fy", "cx", "cy", "width", "height", "rate_hz", "zoom"],
    "faults": ["pixel_noise_px", "latency_frames", "dropout", "intrinsics_error", "depth_error",
               "torque_limit_scale"],
    "target": ["size_m", "motion", "velocity_mps", "radius_m", "period_s"],
    "task": ["desired_q", "target_xyz_in_camera", "initial_joint_offset", "initial_q"],
    "controller": ["name", "intrinsics", "sigma_threshold"],
    "calibration": ["poses", "noise_px", "method"],
    "": ["duration_s", "converge_px", "seed", "description", "bogus"],
}
SCALARS = st.one_of(
    st.floats(0.0, 2.0), st.integers(0, 5),  # often in range: the loaded path is exercised
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["", "abc", "1e-6", "ibvs",
                                                                     "static", "[", ":", "{x"]),
)
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=7), st.dictionaries(
    st.sampled_from(["fx", "a", "name"]), SCALARS, max_size=2))


def _yaml(v) -> str:
    """A YAML flow value (the loader's own dumper is not used: we want odd text too)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return ".nan" if np.isnan(v) else (".inf" if v > 0 else "-.inf") if np.isinf(v) else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_yaml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_yaml(x)}" for k, x in v.items()) + "}"
    return str(v) if isinstance(v, int) else repr(v) if v in ("", "[", ":", "{x") else v


def assert_loaded_or_scenario_error(load) -> None:
    try:
        s = load()
    except ScenarioError as e:
        assert str(e)
        return
    assert isinstance(s, Scenario)
    validate(s)  # what loaded passes the range checks


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(entries=st.lists(st.tuples(st.sampled_from(sorted(KEYS)), st.data()), max_size=5),
       garbage=st.sampled_from(["", "\t", "%%%", "--- [", "x: y: z"]))
def test_scenario_files(entries, garbage):
    lines: dict[str, list[str]] = {}
    for section, data in entries:
        key = data.draw(st.sampled_from(KEYS[section]))
        lines.setdefault(section, []).append(f"{key}: {_yaml(data.draw(VALUES))}")
    text = ""
    for sec, ks in lines.items():
        if sec:
            text += f"{sec}:\n" + "".join(f"  {k}\n" for k in ks)
        else:
            text += "".join(f"{k}\n" for k in ks)
    text += garbage
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.yaml"
        p.write_text(text)
        assert_loaded_or_scenario_error(lambda: load_scenario(str(p)))


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(section=st.sampled_from(sorted(KEYS)), data=st.data(),
       raw=st.one_of(st.text(max_size=12), VALUES.map(_yaml)))
def test_set_overrides(section, data, raw):
    key = data.draw(st.sampled_from(KEYS[section]))
    dotted = f"{section}.{key}" if section else key
    sep = data.draw(st.sampled_from(["=", "=", " = ", ":", ""]))
    assert_loaded_or_scenario_error(lambda: load_scenario("case_study", [f"{dotted}{sep}{raw}"]))
