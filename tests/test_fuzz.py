"""Property and fuzz tests: random and adversarial input to vision/ and the scenario loader.

Every input either gives a result that passes the function's invariants or raises the
documented error (a VisionError subclass, or ScenarioError) -- never a silent NaN/inf and
never another exception type. Inputs include huge and tiny magnitudes, duplicated points,
collinear/coplanar sets and NaN/inf.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from simulation.scenario import Scenario, ScenarioError, load_scenario, validate
from vision import (
    DegenerateGeometryError,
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

# The examples are derandomized by the "ci" profile (tests/conftest.py): the same examples on
# every run, so the suite (and the strict xfails) is stable.
FUZZ = settings(max_examples=120,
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


@st.composite
def generic(draw, shape, mags=MAGNITUDES) -> np.ndarray:
    """A float array of `shape` in general position: entries of moderate size (no exact
    zeros, no duplicates, no specials) scaled by one of `mags`. Valid input on purpose."""
    seed = draw(st.integers(0, 2**32 - 1))
    a = np.random.default_rng(seed).uniform(-1.0, 1.0, shape)
    return a * draw(mags)


@st.composite
def rotations(draw) -> np.ndarray:
    """A rotation matrix, uniform over SO(3) (a seeded random quaternion)."""
    quat = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).normal(size=4)
    w, x, y, z = quat / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class Reach:
    """How many of a fuzz test's examples got past its rejection branch to the assertions.

    `tried()` at the start of every example, `reached()` after its last assertion; `check`
    (after the hypothesis run) fails the test if fewer than `at_least` of the examples got
    there, so a strategy that stops exercising the assertions is a red test, not a silent
    one. Each outcome is also a hypothesis `event` (see --hypothesis-show-statistics).
    """

    def __init__(self) -> None:
        self.n_tried = 0
        self.n_reached = 0

    def tried(self) -> None:
        self.n_tried += 1

    def reached(self, what: str = "assertions reached") -> None:
        self.n_reached += 1
        event(what)

    def rejected(self, what: str = "rejected (VisionError)") -> None:
        event(what)

    @property
    def fraction(self) -> float:
        return self.n_reached / max(self.n_tried, 1)

    def check(self, at_least: float) -> None:
        # The counts quoted in the tests are those of the "ci" profile (tests/conftest.py),
        # the same whichever test files are collected.
        if os.environ.get("REACH_REPORT"):  # REACH_REPORT=1 pytest -s: print every count
            print(f"\nREACH {os.environ.get('PYTEST_CURRENT_TEST', '').split(' ')[0]} "
                  f"{self.n_reached}/{self.n_tried}")
        assert self.n_tried >= 50, f"only {self.n_tried} examples ran"
        assert self.fraction >= at_least, (
            f"the assertions ran on {self.n_reached} of {self.n_tried} examples "
            f"({self.fraction:.0%} < {at_least:.0%}): the strategy no longer reaches them")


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


# The adversarial tests below (`arrays`: duplicates, flattened coordinates, NaN/inf/0) are
# the rejection path: any input gives a result that passes the invariants or a VisionError.
# Their `Reach` floors are what the adversarial strategy reaches by design (documented per
# test). Each has a companion `*_valid_input` test that draws valid input on purpose (poses,
# positive depths, points in general position) and must reach its assertions on (almost)
# every example.


# ----------------------------------------------------------------------------- epipolar
def _check_fundamental_estimate(est, raise_on_degenerate: bool) -> None:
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
def test_estimate_fundamental(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(5, 20), raise_on_degenerate=st.booleans())
    def run(data, n, raise_on_degenerate):
        uv1 = data.draw(arrays((n, 2), mags))
        uv2 = data.draw(arrays((n, 2), mags))
        if data.draw(st.booleans()):
            uv2 = call(lambda: uv1 + 1e-3 * uv2)  # a small displacement: near-zero baseline
        reach.tried()
        try:
            est = call(estimate_fundamental, uv1, uv2, raise_on_degenerate=raise_on_degenerate)
        except VisionError:
            reach.rejected()
            return
        assert n >= 8
        _check_fundamental_estimate(est, raise_on_degenerate)
        reach.reached()

    run()
    # Adversarial: a quarter of the examples have n < 8, a sixth a NaN/inf, half of the rest
    # a duplicate or a flattened coordinate; 28/120 and 23/120 reach the checks.
    reach.check(0.15)


# Pixel coordinates a camera can produce: 1e-3 px (a tiny target) to 1e6 px (a huge image).
# At 1e-12 px or 1e+-300 px, `estimate_fundamental` calls the points coincident (Hartley's
# spread below 1e-12 px): a documented refusal the adversarial test above covers.
PIXEL_SCALES = st.sampled_from([1e-3, 1.0, 1e3, 1e6])


def test_estimate_fundamental_valid_input():
    """>= 8 points in general position (two independent random images): always a finite,
    unit-norm, rank-2 estimate, flagged or not (raise_on_degenerate=False)."""
    mags = PIXEL_SCALES
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(8, 20))
    def run(data, n):
        uv1, uv2 = data.draw(generic((2, n, 2), mags))  # two independent random images
        reach.tried()
        est = call(estimate_fundamental, uv1, uv2, raise_on_degenerate=False)
        _check_fundamental_estimate(est, False)
        assert np.linalg.norm(est.F) == pytest.approx(1.0)  # general position: F is formed
        reach.reached()

    run()
    reach.check(1.0)


@ranges
def test_epipolar_distances_and_epipoles(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(1, 10))
    def run(data, n):
        F = data.draw(arrays((3, 3), mags))
        uv1, uv2 = data.draw(arrays((n, 2), mags)), data.draw(arrays((n, 2), mags))
        reach.tried()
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
            reach.rejected()
            return
        for e in (ep.e1, ep.e2):
            assert_finite(e)
            assert abs(np.linalg.norm(e) - 1.0) < 1e-9
        Fs = F / np.abs(F).max()  # F is defined up to scale; avoid overflow in the check
        s = np.linalg.svd(Fs, compute_uv=False)
        assert np.linalg.norm(Fs @ ep.e1) <= 1e-6 * s[0] + s[2] * 1.0001
        assert np.linalg.norm(ep.e2 @ Fs) <= 1e-6 * s[0] + s[2] * 1.0001
        reach.reached()

    run()
    # 48/120 (ordinary), 44/120 (extreme): a random F is rank 3 or has NaN/inf otherwise.
    reach.check(0.25)


@ranges
def test_decompose_essential(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data())
    def run(data):
        E = data.draw(arrays((3, 3), mags))
        reach.tried()
        try:
            sols = call(decompose_essential, E)
        except VisionError:
            reach.rejected()
            return
        assert len(sols) == 4
        for R, t in sols:
            assert_finite(R, t)
            assert is_rotation(R, tol=1e-6) and abs(np.linalg.norm(t) - 1.0) < 1e-9
        reach.reached()

    run()
    # 47/120 (ordinary), 44/120 (extreme): the rest have NaN/inf or rank < 2.
    reach.check(0.3)

@ranges
def test_decompose_essential_valid_input(mags):
    """E = s [t]x R of a real motion (unit-free scale s = `mags`): four (R, t) candidates,
    and the true (R, t/|t|) is one of them up to the sign of t (Hartley-Zisserman 9.6.2)."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), R=rotations())
    def run(data, R):
        t = data.draw(generic((3,), st.just(1.0)))
        s = data.draw(mags)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        E = call(lambda: s * (tx @ R))
        reach.tried()
        sols = call(decompose_essential, E)
        assert len(sols) == 4
        u = t / np.linalg.norm(t)
        assert any(np.allclose(Rk, R, atol=1e-6) and min(np.linalg.norm(tk - u),
                                                          np.linalg.norm(tk + u)) < 1e-6
                   for Rk, tk in sols)
        reach.reached()

    run()
    reach.check(1.0)


# ----------------------------------------------------------------------------- calibration
@ranges
def test_estimate_projection_matrix(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(3, 15), method=st.sampled_from(["lsq", "dlt"]))
    def run(data, n, method):
        p = data.draw(arrays((n, 3), mags))
        uv = data.draw(arrays((n, 2), mags))
        reach.tried()
        try:
            M = call(estimate_projection_matrix, p, uv, method=method)
        except VisionError:
            reach.rejected()
            return
        assert n >= 6 and M.shape == (3, 4)
        assert_finite(M)
        if method == "lsq":
            assert M[2, 3] == 1.0
        reach.reached()

    run()
    # Adversarial: n < 6 in a quarter, coplanar/duplicated/special sets in most of the rest.
    # Adversarial: n < 6 in a quarter, coplanar/duplicated/special sets in most of the rest
    # (8/120 ordinary; 0/120 extreme, where every set is refused as coincident or
    # overflowing). test_estimate_projection_matrix_valid_input reaches the checks always.
    reach.check(0.0 if mags is EXTREME else 0.04)


def test_estimate_projection_matrix_valid_input():
    """A real camera (random pose, 2-5 m away) seeing >= 6 points in general position, the
    world scaled by 1e-6 .. 1e6: both methods return M that reprojects the points (up to
    rounding), with M[2, 3] = 1 for lsq. (Below ~1e-12 m the Hartley normalizer calls the
    points coincident: a documented refusal, covered by the adversarial test above.)"""
    reach = Reach()
    mags = st.sampled_from([1e-6, 1e-3, 1.0, 1e3, 1e6])

    @FUZZ
    @given(data=st.data(), n=point_count(6, 15), method=st.sampled_from(["lsq", "dlt"]),
           R=rotations())
    def run(data, n, method, R):
        scale = data.draw(mags)
        p = data.draw(generic((n, 3), st.just(1.0)))
        t = np.array([0.1, -0.2, data.draw(st.floats(2.0, 5.0))])
        K = np.array([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]])
        M_true = K @ np.column_stack([R, t])
        ph = np.column_stack([p, np.ones(n)]) @ M_true.T
        uv = ph[:, :2] / ph[:, 2:]
        reach.tried()
        # Scaling the world by `scale` scales the translation too: the same pixels.
        M = call(estimate_projection_matrix, p * scale, uv, method=method)
        assert M.shape == (3, 4)
        assert_finite(M)
        if method == "lsq":
            assert M[2, 3] == 1.0
        ph = np.column_stack([p * scale, np.ones(n)]) @ M.T
        np.testing.assert_allclose(ph[:, :2] / ph[:, 2:], uv, atol=1e-6)
        reach.reached()

    run()
    reach.check(1.0)


@ranges
def test_decompose_projection_matrix(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data())
    def run(data):
        M = data.draw(arrays((3, 4), mags))
        reach.tried()
        try:
            K, R, p = call(decompose_projection_matrix, M)
        except VisionError:
            reach.rejected()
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
        reach.reached()

    run()
    # 41/120 in both ranges: the rest are singular or have NaN/inf.
    reach.check(0.2)

@ranges
def test_decompose_projection_matrix_valid_input(mags):
    """M = s K [R | t] with a real K (positive focal lengths, skew 0): K, R and t come back
    exactly (to rounding), whatever the scale s = `mags` and its sign."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), R=rotations(), negative=st.booleans())
    def run(data, R, negative):
        K = np.array([[data.draw(st.floats(100.0, 2000.0)), 0, data.draw(st.floats(0, 640))],
                      [0, data.draw(st.floats(100.0, 2000.0)), data.draw(st.floats(0, 480))],
                      [0, 0, 1.0]])
        t = data.draw(generic((3,), st.just(1.0))) + [0.0, 0.0, 3.0]
        s = data.draw(mags) * (-1.0 if negative else 1.0)
        M = call(lambda: s * (K @ np.column_stack([R, t])))
        reach.tried()
        K2, R2, t2 = call(decompose_projection_matrix, M)
        np.testing.assert_allclose(K2, K, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(R2, R, atol=1e-9)
        np.testing.assert_allclose(t2, t, atol=1e-9)
        reach.reached()

    run()
    reach.check(1.0)


# ----------------------------------------------------------------------------- camera
def _check_camera(cam) -> None:
    assert np.isfinite(cam.fx) and cam.fx > 0 and np.isfinite(cam.cx)
    assert isinstance(cam.width, int) and cam.width > 0
    assert_finite(cam.K, cam.K_inv)


@ranges
def test_pinhole_camera_constructor(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data(),
           w=st.one_of(st.integers(-5, 5000), st.floats(0.5, 10.0), st.booleans()))
    def run(data, w):
        fx, cx = (data.draw(st.one_of(SPECIAL, st.builds(lambda a, m: a * m, MODERATE, mags)))
                  for _ in range(2))
        reach.tried()
        try:
            cam = call(PinholeCamera, fx, 500.0, cx, 240.0, w, 480)
        except VisionError:
            reach.rejected()
            return
        _check_camera(cam)
        reach.reached()

    run()
    # Adversarial: fx <= 0 or special in ~2/3, a bad width in ~2/3: ~10 % get through.
    # Adversarial: fx <= 0 or special in ~2/3, a bad width in ~2/3: 10/120 in both ranges get
    # through; the valid-input test below is the one that reaches the checks.
    reach.check(0.05)


@ranges
def test_pinhole_camera_constructor_valid_input(mags):
    """Positive fx, finite cx at scale `mags`, a positive integer width: always constructed
    (the intrinsics are kept exactly), unless K^-1 overflows (fx ~ 1e-300 with cx ~ 1e300)."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), w=st.integers(1, 5000))
    def run(data, w):
        fx = data.draw(st.floats(1e-3, 1e3)) * data.draw(mags)
        cx = data.draw(st.floats(-1e3, 1e3)) * data.draw(mags)
        reach.tried()
        try:
            cam = call(PinholeCamera, fx, 500.0, cx, 240.0, w, 480)
        except VisionError as e:
            assert "not invertible" in str(e) and not np.isfinite(cx / fx)
            reach.rejected("rejected: K^-1 overflows")
            return
        _check_camera(cam)
        assert (cam.fx, cam.cx, cam.width) == (fx, cx, w)
        reach.reached()

    run()
    # extreme: K^-1 overflows for fx ~ 1e-300 with cx ~ 1e300 (106/120 constructed).
    reach.check(1.0 if mags is MAGNITUDES else 0.8)


CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


@ranges
def test_project_and_interaction_matrix(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(1, 12))
    def run(data, n):
        p = data.draw(arrays((n, 3), mags))
        reach.tried()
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
        try:
            L = call(interaction_matrix, uv, Z, CAM)
        except VisionError:
            reach.rejected()
            return
        assert L.shape == (2 * n, 6)
        assert_finite(L)
        reach.reached()

    run()
    # Adversarial: Z has a zero or negative entry in most examples (that is the point here).
    # Adversarial: some depth is 0 or negative in almost every example (5/129 ordinary, 0/129
    # extreme reach the checks); test_interaction_matrix_valid_input reaches them always.
    reach.check(0.0)


@ranges
def test_interaction_matrix_valid_input(mags):
    """Positive depths and finite pixels at scale `mags`: L is formed, finite, and its
    translational block is exactly -f/Z, 0, (u - c)/Z as Eq. 46 says (hand formula)."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(1, 12))
    def run(data, n):
        uv = CAM.to_pixels(data.draw(generic((n, 2), st.just(1.0))))
        Z = np.abs(data.draw(generic((n,), mags))) + data.draw(mags)
        reach.tried()
        try:
            L = call(interaction_matrix, uv, Z, CAM)
        except VisionError as e:  # only an overflow of 1/Z (Z ~ 1e-300) may be refused
            assert "over- or underflowed" in str(e) and np.min(Z) < 1e-290
            reach.rejected("rejected: 1/Z overflows")
            return
        assert L.shape == (2 * n, 6)
        assert_finite(L)
        np.testing.assert_allclose(L[0::2, 0], -CAM.fx / Z, rtol=1e-12)
        np.testing.assert_allclose(L[1::2, 1], -CAM.fy / Z, rtol=1e-12)
        np.testing.assert_allclose(L[0::2, 2], (uv[:, 0] - CAM.cx) / Z, rtol=1e-9, atol=1e-300)
        assert np.all(L[0::2, 1] == 0.0) and np.all(L[1::2, 0] == 0.0)
        reach.reached()

    run()
    reach.check(1.0)  # 120/120 in both ranges


@ranges
def test_interaction_matrix_rejects_nonpositive_depth(mags):
    """The rejection path: some depth <= 0 (on the camera plane or behind it) always raises
    DegenerateGeometryError naming the first bad index; the valid depths do not matter."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), n=point_count(1, 12))
    def run(data, n):
        uv = CAM.to_pixels(data.draw(generic((n, 2), st.just(1.0))))
        Z = np.abs(data.draw(generic((n,), mags))) + data.draw(mags)
        bad = data.draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=n, unique=True))
        Z[bad] = data.draw(st.sampled_from([0.0, -0.0, -1e-300, -1.0])) * data.draw(mags)
        reach.tried()
        with pytest.raises(DegenerateGeometryError, match=f"index \\({min(bad)},\\)"):
            call(interaction_matrix, uv, Z, CAM)
        reach.reached()

    run()
    reach.check(1.0)


@ranges
def test_pinhole_camera_rejects_bad_focal_length(mags):
    """The rejection path: fx <= 0, NaN or inf always raises VisionError naming fx."""
    reach = Reach()

    @FUZZ
    @given(data=st.data())
    def run(data):
        fx = data.draw(st.one_of(st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf]),
                                 st.floats(-1e3, -1e-3))) * data.draw(mags)
        reach.tried()
        with pytest.raises(VisionError, match="fx"):
            call(PinholeCamera, fx, 500.0, 320.0, 240.0, 640, 480)
        reach.reached()

    run()
    reach.check(1.0)


# ----------------------------------------------------------------------------- transforms
@ranges
def test_rotations(mags):
    reach = Reach()

    @FUZZ
    @given(data=st.data())
    def run(data):
        rpy, w = data.draw(arrays((3,), mags)), data.draw(arrays((3,), mags))
        reach.tried()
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
            reach.rejected()
            return
        assert_finite(R)
        assert is_rotation(R, tol=1e-6)
        theta_u = axis_angle_from_rotation(R)
        assert_finite(theta_u)
        assert np.linalg.norm(theta_u) <= np.pi + 1e-9
        assert np.allclose(call(rotation_from_axis_angle, theta_u), R, atol=1e-6)
        reach.reached()

    run()
    # 78/120 (ordinary) and 75/120 (extreme): the rest have a NaN/inf or overflow.
    reach.check(0.45)


@ranges
def test_invert_pose(mags):
    """The rejection path: random 4x4 arrays are (almost) never poses, and must be refused."""
    reach = Reach()

    @FUZZ
    @given(data=st.data())
    def run(data):
        X = data.draw(arrays((4, 4), mags))
        pose = (np.all(np.isfinite(X)) and np.array_equal(X[3], [0.0, 0.0, 0.0, 1.0])
                and np.allclose(X[:3, :3] @ X[:3, :3].T, np.eye(3), atol=1e-6))
        reach.tried()
        try:
            Xi = call(invert_pose, X)
        except VisionError:
            assert not pose
            reach.reached("rejected a non-pose")
            return
        assert pose
        assert_finite(Xi)
        assert call(lambda: np.allclose(Xi @ X, np.eye(4), atol=1e-6 * (1 + np.abs(X).max())))
        reach.reached("inverted a pose")

    run()
    reach.check(1.0)


@ranges
def test_invert_pose_valid_input(mags):
    """Valid poses (a uniform random rotation, a translation at scale `mags`): the inverse
    is R^T, -R^T p, and X^-1 X = I (relative to the translation's size)."""
    reach = Reach()

    @FUZZ
    @given(data=st.data(), R=rotations())
    def run(data, R):
        p = data.draw(generic((3,), mags))
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, p
        reach.tried()
        Xi = call(invert_pose, X)
        assert_finite(Xi)
        np.testing.assert_array_equal(Xi[:3, :3], R.T)
        np.testing.assert_allclose(Xi[:3, 3], -R.T @ p, rtol=1e-12, atol=1e-15 * np.abs(p).max())
        np.testing.assert_array_equal(Xi[3], [0.0, 0.0, 0.0, 1.0])
        residual = call(lambda: Xi @ X - np.eye(4))
        assert np.max(np.abs(residual[:3, :3])) < 1e-12
        assert np.max(np.abs(residual[:3, 3])) <= 1e-12 * np.abs(p).max()
        reach.reached()

    run()
    reach.check(1.0)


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


@settings(max_examples=80)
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


@settings(max_examples=80)
@given(section=st.sampled_from(sorted(KEYS)), data=st.data(),
       raw=st.one_of(st.text(max_size=12), VALUES.map(_yaml)))
def test_set_overrides(section, data, raw):
    key = data.draw(st.sampled_from(KEYS[section]))
    dotted = f"{section}.{key}" if section else key
    sep = data.draw(st.sampled_from(["=", "=", " = ", ":", ""]))
    assert_loaded_or_scenario_error(lambda: load_scenario("case_study", [f"{dotted}{sep}{raw}"]))
