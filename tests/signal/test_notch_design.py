"""Notch design in the PX4, Betaflight and ArduPilot forms, their responses, and fasttrig."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from qlog.signal import fasttrig as ft
from qlog.signal.notch import (
    ardupilot_bank,
    ardupilot_q,
    bank_metrics,
    design_comparison,
    design_notch,
    notch_metrics,
    notch_response,
)

FS = 2000.0


@pytest.mark.parametrize("f0", [30.0, 100.0, 333.3, 500.0, 800.0, 990.0])
@pytest.mark.parametrize("q", [0.7, 5.0, 30.0])
def test_px4_form_equals_scipy_iirnotch(f0, q):
    b, a = signal.iirnotch(f0, q, fs=FS)
    sos = design_notch(f0, FS, q, form="px4")
    np.testing.assert_allclose(sos[:3], b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sos[3:], a, rtol=0, atol=1e-12)


@pytest.mark.parametrize("form", ["px4", "betaflight", "px4_fast", "betaflight_fast"])
def test_zero_at_f0_and_unit_gain_far_away(form):
    for f0 in (60.0, 250.0, 700.0):
        sos = design_notch(f0, FS, 5.0, form=form)
        h = np.abs(notch_response(sos, [f0, 0.0, FS / 2 * 0.999999], FS))
        tol = 1e-10 if "fast" not in form else 1e-5  # the polynomial cos moves the zero slightly
        assert h[0] < tol
        assert abs(h[1] - 1) < 1e-9 and abs(h[2] - 1) < 1e-4


@pytest.mark.parametrize("f0", [100.0, 400.0, 900.0])
def test_minus_3db_points(f0):
    q = 5.0
    w = 2 * math.pi * f0 / FS
    m = notch_metrics(design_notch(f0, FS, q, "px4"), f0, FS)
    # PX4 / iirnotch: the -3 dB width is exactly f0 / Q
    assert m["width_3db_hz"] == pytest.approx(f0 / q, rel=1e-6)
    h = np.abs(notch_response(design_notch(f0, FS, q, "px4"), [m["f_lo_hz"], m["f_hi_hz"]], FS))
    np.testing.assert_allclose(h ** 2, 0.5, atol=1e-7)
    # Betaflight: tan(B/2) = sin(w) / 2Q
    mb = notch_metrics(design_notch(f0, FS, q, "betaflight"), f0, FS)
    assert mb["width_3db_hz"] == pytest.approx(2 * math.atan(math.sin(w) / (2 * q)) * FS / (2 * math.pi), rel=1e-6)


def test_betaflight_narrows_towards_nyquist_at_fixed_q():
    rows = design_comparison([100, 500, 800, 900], FS, 5.0, forms=("px4", "betaflight"))
    bf = [r["betaflight"]["width_3db_hz"] for r in rows]
    px = [r["px4"]["width_3db_hz"] for r in rows]
    # the numbers the reference gives for fs = 2 kHz, Q = 5: 19.7, ~60, 37, 20 Hz
    np.testing.assert_allclose(bf, [19.7, 63.4, 37.4, 19.7], atol=0.1)
    np.testing.assert_allclose(px, [20, 100, 160, 180], rtol=1e-6)
    assert rows[-1]["betaflight"]["width_3db_hz"] < rows[-1]["nominal_width_hz"] / 9
    aliased = design_comparison([1200.0], FS, 5.0)[0]
    assert aliased["aliased"] and "px4" not in aliased


def test_design_errors():
    for bad in (FS / 2, FS, -1.0, 0.0):
        with pytest.raises(ValueError):
            design_notch(bad, FS, 5.0)
    with pytest.raises(ValueError):
        design_notch([100.0, 1500.0], FS, 5.0)
    with pytest.raises(ValueError):
        design_notch(100.0, FS, 0.0)
    with pytest.raises(ValueError):
        design_notch(100.0, FS, 5.0, form="cheby")
    with pytest.raises(ValueError):
        design_notch(100.0, FS, 5.0, form="px4", depth_db=20.0)
    with pytest.raises(ValueError):
        design_notch(100.0, FS, 0.5, form="ardupilot")


def test_vectorised_design_matches_scalar():
    f0 = np.array([[50.0, 120.0], [300.0, 777.0]])
    sos = design_notch(f0, FS, 4.0, form="betaflight")
    assert sos.shape == (2, 2, 6)
    np.testing.assert_array_equal(sos[1, 0], design_notch(300.0, FS, 4.0, form="betaflight"))


def test_ardupilot_q_and_depth():
    # ArduPilot's documented default BW = FREQ / 2 gives Q ~ 1.71
    assert float(ardupilot_q(80.0, 40.0)) == pytest.approx(12 / 7, rel=1e-12)
    assert float(ardupilot_q(10.0, 40.0)) == 0.0
    for att in (10.0, 40.0):
        sos = design_notch(200.0, FS, 2.0, form="ardupilot", depth_db=att)
        depth = 20 * math.log10(abs(notch_response(sos, [200.0], FS)[0]))
        assert depth == pytest.approx(-att, abs=1e-9)
    # the same alpha as Betaflight's RBJ form with Q' = 12/7 when the depth is infinite-ish
    sos = design_notch(200.0, FS, 2.0, form="ardupilot", depth_db=300.0)
    np.testing.assert_allclose(sos, design_notch(200.0, FS, 12 / 7, form="betaflight"), atol=1e-12)


def test_ardupilot_bank_composites():
    base, bw = 80.0, 40.0
    spread = bw / (32 * base)
    single = ardupilot_bank(base, 1000.0, bw, 40.0, (1, 2, 3), composite=1)
    double = ardupilot_bank(base, 1000.0, bw, 40.0, (1, 2, 3), composite=2)
    triple = ardupilot_bank(base, 1000.0, bw, 40.0, (1, 2, 3, 7), composite=3)
    assert single.shape == (3, 6) and double.shape == (6, 6)
    assert triple.shape == (9, 6)  # harmonic 7 (560 Hz) >= 0.48 fs is dropped
    # zeros of the double notch sit at h f (1 -+ spread): cos(w) = -b1 / (2 b0) for A -> 0
    w = np.arccos(np.clip(-double[:2, 1] / (double[:2, 0] + double[:2, 2]), -1, 1))
    np.testing.assert_allclose(w * 1000.0 / (2 * np.pi), [base * (1 - spread), base * (1 + spread)], rtol=1e-9)


def test_bank_metrics_phase_lag():
    sos = design_notch(np.array([110.0, 220.0]), FS, 5.0)
    m = bank_metrics(sos, FS, (10.0, 30.0))
    h = notch_response(sos, [30.0], FS)[0]
    assert m["phase_lag_deg"]["30"] == pytest.approx(-math.degrees(np.angle(h)), abs=1e-9)
    assert 0 < m["phase_lag_deg"]["10"] < m["phase_lag_deg"]["30"]
    assert m["group_delay_ms"]["10"] > 0


# --- fasttrig ---------------------------------------------------------------------------------

def test_fast_trig_error_bounds():
    x = np.linspace(-30, 30, 400001)
    assert np.max(np.abs(ft.sin_approx(x) - np.sin(x))) <= ft.SIN_APPROX_MAX_ABS_ERROR
    assert np.max(np.abs(ft.cos_approx(x) - np.cos(x))) <= ft.SIN_APPROX_MAX_ABS_ERROR
    x32 = np.linspace(-np.pi, np.pi, 200001).astype(np.float32)
    ref = x32.astype(np.float64)
    assert ft.sin_approx(x32).dtype == np.float32
    assert np.max(np.abs(ft.sin_approx(x32) - np.sin(ref))) <= ft.SIN_APPROX_MAX_ABS_ERROR_F32
    assert np.max(np.abs(ft.cos_approx(x32) - np.cos(ref))) <= ft.SIN_APPROX_MAX_ABS_ERROR_F32
    t = np.linspace(1e-3, 1.3, 10001)
    assert np.max(np.abs(ft.tan_approx(t) / np.tan(t) - 1)) <= ft.TAN_APPROX_MAX_REL_ERROR


def test_fast_trig_guard_and_scalar_versions_agree():
    assert ft.sin_approx(33.0) == 0.0 and ft.sin_approx(-40.0) == 0.0 and ft.sin_approx(np.nan) == 0.0
    assert ft.sin_approx(32.9) != 0.0
    xs = np.linspace(-35, 35, 701)
    v32 = ft.sin_approx(xs.astype(np.float32))
    s32 = np.array([ft.sin_approx_f32(v) for v in xs.astype(np.float32)], dtype=np.float32)
    np.testing.assert_array_equal(s32, v32)  # bit-identical float32 arithmetic
    c64 = np.array([ft.cos_approx_f64(v) for v in xs])
    np.testing.assert_array_equal(c64, ft.cos_approx(xs))
    t = np.linspace(0.01, 1.2, 50)
    np.testing.assert_allclose([ft.tan_approx_f64(v) for v in t], ft.tan_approx(t), rtol=1e-15)
    assert len(ft.SIN_APPROX_COEFFS) == 4 and ft.SIN_APPROX_COEFFS[0] == pytest.approx(-1 / 6, rel=1e-4)
