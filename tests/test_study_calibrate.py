"""`run.py calibrate`, end to end: an estimate displaced from the truth by a known amount
reports exactly that amount, in the unit each output states (relative intrinsics in
calibration.json, per cent in calibration.txt, rotation in degrees, position in mm).

Without pixel noise the projection-matrix estimate is exact (to rounding), so each view's
decomposition is moved by a known displacement before the study compares it with the truth:
fx x 1.02, cy - 6 px, the orientation turned by 1.5 deg, the position moved by (3, 0, -4) mm
in the world frame (5 mm)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import run
import simulation.calibration as calibration
from simulation.scenario import load_scenario, true_camera

FX_SCALE, CY_SHIFT_PX = 1.02, -6.0
ROT_DEG, AXIS = 1.5, np.array([1.0, 2.0, 2.0]) / 3.0
DELTA_W_M = np.array([0.003, 0.0, -0.004])  # 5 mm


def _displaced(decompose):
    R_e = Rotation.from_rotvec(np.deg2rad(ROT_DEG) * AXIS).as_matrix()

    def wrapped(M):
        K, R_CW, p_CW = decompose(M)
        p_WC = -R_CW.T @ p_CW  # the estimated camera position (exact here)
        K = K.copy()
        K[0, 0] *= FX_SCALE
        K[1, 2] += CY_SHIFT_PX
        R2 = R_e @ R_CW
        return K, R2, -R2 @ (p_WC + DELTA_W_M)

    return wrapped


@pytest.fixture(scope="module")
def displaced_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "cal"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(calibration, "decompose_projection_matrix",
                   _displaced(calibration.decompose_projection_matrix))
        assert run.main(["calibrate", "--poses", "3", "--trials", "1", "--noise", "0",
                         "--seed", "4", "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "calibration.json").read_text()), (out / "calibration.txt")


def test_a_known_displacement_gives_its_known_errors_in_the_stated_units(displaced_run):
    d, _ = displaced_run
    cam = true_camera(load_scenario("case_study"))
    assert d["noise_px"] == 0.0 and len(d["views"]) == 3
    for v in d["views"]:
        assert v["fx_rel"] == pytest.approx(FX_SCALE - 1.0, abs=1e-7)  # a fraction
        assert v["fy_rel"] == pytest.approx(0.0, abs=1e-7)
        assert v["cx_rel"] == pytest.approx(0.0, abs=1e-7)
        assert v["cy_rel"] == pytest.approx(CY_SHIFT_PX / cam.cy, abs=1e-7)
        assert v["rotation_deg"] == pytest.approx(ROT_DEG, abs=1e-5)  # degrees
        assert v["position_mm"] == pytest.approx(5.0, abs=1e-4)  # millimetres
        assert v["reprojection_px"] == pytest.approx(0.0, abs=1e-6)  # M itself is exact
    e = d["errors"]
    assert e["position_mm"]["median_abs"] == pytest.approx(5.0, abs=1e-4)
    assert e["rotation_deg"]["max_abs"] == pytest.approx(ROT_DEG, abs=1e-5)
    assert d["calibrated_camera"]["fx"] == pytest.approx(FX_SCALE * cam.fx, rel=1e-7)
    assert d["calibrated_camera"]["cy"] == pytest.approx(cam.cy + CY_SHIFT_PX, abs=1e-5)
    assert d["true_camera"]["fx"] == cam.fx
    # the sweep's noise-free level, for both methods: the same known errors
    for method in ("lsq", "dlt"):
        st = d["sweep"][method]["0.0"]
        assert st["position_mm"]["median_abs"] == pytest.approx(5.0, abs=1e-4)
        assert st["rotation_deg"]["p90_abs"] == pytest.approx(ROT_DEG, abs=1e-5)
        assert st["fx_rel"]["median_abs"] == pytest.approx(0.02, abs=1e-7)
        assert st["fx_rel_median_camera"]["median_abs"] == pytest.approx(0.02, abs=1e-7)


def test_the_text_report_states_per_cent_degrees_and_millimetres(displaced_run):
    _, txt = displaced_run
    lines = txt.read_text().splitlines()
    head = lines[1].split()
    assert head == ["view", "fx", "%", "fy", "%", "cx", "%", "cy", "%", "rot", "deg", "pos",
                    "mm", "reproj", "px"]
    cy = true_camera(load_scenario("case_study")).cy
    for row in lines[2:5]:
        v = [float(x) for x in row.split()]
        assert v[1] == pytest.approx(2.0, abs=1e-3)  # fx in per cent
        assert v[4] == pytest.approx(100 * CY_SHIFT_PX / cy, abs=1e-3)
        assert v[5] == pytest.approx(1.5, abs=1e-3) and v[6] == pytest.approx(5.0, abs=1e-2)
    sweep = [x.split() for x in lines if x.startswith(("lsq ", "dlt "))]
    zero = [r for r in sweep if float(r[1]) == 0.0]
    assert len(zero) == 2
    for r in zero:  # fx %, fy %, cx %, cy %, rot deg, pos mm at the noise-free level
        assert float(r[2]) == pytest.approx(2.0, abs=1e-3)
        assert float(r[6]) == pytest.approx(1.5, abs=1e-3)
        assert float(r[7]) == pytest.approx(5.0, abs=1e-2)
