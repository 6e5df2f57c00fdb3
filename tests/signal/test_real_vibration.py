"""The vibration pipeline on real third-party logs (../shared/data/real, see SOURCES.md).

None of these logs has RPM: the Betaflight ones get rotor frequencies estimated from the
spectrum. Every number asserted here was measured on the file first (values in the comments),
with tolerances wide enough for harmless changes of the estimator and tight enough to catch a
wrong track (an octave, an alias twin, a resonance, the flight's own motion).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import qlog.io
from qlog.errors import MissingDataError
from qlog.signal.spectrum import welch_psd
from qlog.timebase import contiguous_runs
from qlog.vibration.bf_replay import replay_betaflight_gyro
from qlog.vibration.notch_eval import notch_report
from qlog.vibration.rotor_estimate import estimate_rotor_frequencies, with_estimated_motors
from qlog.vibration.spectrogram import spectrogram_report

BF420 = "betaflight/bf420_kakutef7_AR8_1khz_LOG00037.BFL"
BF428 = "betaflight/bf428_aikonf7_Gecko_500hz_btfl_002.bbl"
AP462 = "ardupilot/arducopter462_pixhawk4_quad_truncated80k_backend_log_80k.bin"


def _real_dir() -> Path:
    # as tests/conftest.py's REAL; a module-scoped fixture cannot use the function-scoped ``real``
    env = os.environ.get("QLOG_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


@pytest.fixture(scope="module")
def bf420():
    """(flight, estimate, flight with estimated motors) of the 1 kHz Betaflight log, loaded once."""
    path = _real_dir() / BF420
    if not path.exists():
        pytest.skip(f"real log {BF420} not present under {path.parent.parent}")
    flight = qlog.io.load(path)
    est = estimate_rotor_frequencies(flight)
    return flight, est, with_estimated_motors(flight, est)


def test_bf420_rates_and_streams(bf420):
    flight, _, _ = bf420
    assert flight.meta.params["debug_mode_name"] == "GYRO_SCALED"
    assert len(flight.meta.params["blackbox_logs"]) == 1
    for name in ("imu", "imu_filtered", "motors"):
        s = flight.get(name)
        assert s.rate_hz == pytest.approx(1000.0, abs=1.0) and len(s) == 16774  # 17.0 s at 1 kHz
    assert flight.motors.rpm is None  # Betaflight 4.2: no eRPM in the log


def test_bf420_rotor_frequencies_estimated_from_the_pre_filter_gyro(bf420):
    _, est, out = bf420
    q = est.quality
    # measured: label good, 71 % of 267 frames confirmed; fundamental detected in 93 %, 2f in 77 %,
    # 3f in 83 % (2f and 3f are weak on this craft: 3-8 dB over the background)
    assert q["label"] in ("good", "fair") and q["confirmed_fraction"] >= 0.6
    det = q["harmonic_detected_fraction"]
    assert det["1"] >= 0.85 and det["2"] >= 0.65 and det["3"] >= 0.7
    assert not q["search"]["alias_ambiguous"]
    # measured: fundamental 30 / 123 / 203 Hz (p1 / median / p99); in the hover (8.5-16.5 s) two pairs,
    # motors 1-2 at ~132-135 Hz and 3-4 at ~119 Hz, as the spectrogram shows two lines 117-124 and 130-140 Hz
    lo, med, hi = est.to_dict()["fundamental_hz_p1_p50_p99"]
    assert 110 <= med <= 135 and 170 <= hi <= 240 and lo < 60
    hover = (est.t_s > 8.5) & (est.t_s < 16.5)
    pair = np.nanmedian(est.rotor_hz[hover], axis=0)
    assert pair[:2].min() > pair[2:].max() + 8.0
    assert 125 <= pair[:2].mean() <= 140 and 112 <= pair[2:].mean() <= 125
    # measured map: f = (10.7 + 304.5 c - 0.1 c^2) * (V / 21.83 V), residual 0.7 %
    cmap = est.command_map
    assert cmap.v_ref_v == pytest.approx(21.8, abs=0.5)
    slope = cmap.apply(0.5) - cmap.apply(0.3)
    assert 250 * 0.2 <= slope <= 350 * 0.2 and cmap.residual_rel < 0.02
    json.dumps(est.to_dict(), allow_nan=False)
    assert out.motors.attrs["rpm_source"] == "estimated" and out.motors.rpm.shape == (16774, 4)


def test_bf420_onboard_filtered_gyro_has_no_rotor_track(bf420):
    flight, _, _ = bf420
    # the onboard RPM filter, lowpasses and dynamic notch removed the lines: measured 3 % of frames
    est = estimate_rotor_frequencies(flight, stream="imu_filtered")
    assert est.label == "none" and est.quality["confirmed_fraction"] < 0.1


def test_bf420_spectrogram_and_notch_with_estimated_rpm(bf420):
    out = bf420[2]
    rep = spectrogram_report(out, motors="motors_estimated")
    assert rep["fs_hz"] == pytest.approx(1000.0, abs=1.0) and rep["lines"]["available"]
    assert rep["lines"]["source"] == "motors:estimated"
    for axis in ("gyro_x", "gyro_y", "gyro_z"):
        g1 = rep["axes"][axis]["groups"][0]
        # measured: median 123.4 Hz, 16.7-19.8 dB over the background
        assert g1["harmonic"] == 1 and g1["carries_noise"] and g1["snr_db"] > 12
        assert 115 <= g1["f_hz_median"] <= 132

    notch = notch_report(out, mode="dynamic", firmware=())
    assert notch["settings"]["rpm_source"] == "estimated"
    assert notch["settings"]["fs_hz"] == pytest.approx(1000.0, abs=1.0)
    raw, dyn = notch["variance"]["raw"], notch["variance"]["dynamic"]
    assert all(dyn[a] < raw[a] for a in ("gyro_x", "gyro_y", "gyro_z"))


def test_bf420_replay_of_the_onboard_filters_on_the_pre_filter_gyro(bf420):
    flight, _, out = bf420
    params, raw, onboard = flight.meta.params, flight.imu, flight.get("imu_filtered")
    assert params["rpm_filter"] == {"harmonics": 3, "q": 800, "min_hz": 100, "lpf_hz": 150}
    full = replay_betaflight_gyro(params, raw, onboard, out.motors, flight.get("thrust"), dyn_notch="spectrum")
    no_rpm = replay_betaflight_gyro(params, raw, onboard, None, flight.get("thrust"), dyn_notch="spectrum")
    assert full["loop_hz"] == pytest.approx(8000.0) and full["upsample"] == 8
    applied = {s["stage"]: s["applied"] for s in full["stages"]}
    assert applied == {"rpm_filter": True, "static_notch_1": False, "static_notch_2": False,
                       "lowpass1_dynamic": True, "lowpass2": True, "dyn_notch": True}
    assert any("not Betaflight's FFT tracker" in n for n in full["approximations"])
    # measured, rad/s: unfiltered vs onboard RMS 0.045 (r 0.968); replay without RPM notches 0.0173
    # (r 0.995); with the estimated RPM 0.0081 (r 0.9989), against a 0.0071 floor from the logs'
    # 1 deg/s rounding on both sides
    assert full["baseline_rms_residual"] == pytest.approx(0.045, rel=0.1)
    assert full["rms_residual"] < 0.011 and full["correlation"] > 0.998
    assert full["rms_residual"] < 0.7 * no_rpm["rms_residual"]
    assert full["quantisation_floor_rms"] == pytest.approx(np.radians(1.0) * np.sqrt(2 / 12), rel=0.01)
    assert full["rms_residual"] > full["quantisation_floor_rms"]


def test_bf428_500hz_filtered_gyro(real):
    flight = qlog.io.load(real(BF428))
    assert len(flight.meta.params["blackbox_logs"]) == 1
    assert flight.imu.attrs["role"] == "filtered"  # debug_mode NONE: only gyroADC
    assert flight.imu.rate_hz == pytest.approx(500.0, abs=0.5) and len(flight.imu) == 66640  # 133.8 s
    rep = spectrogram_report(flight)
    assert rep["fs_hz"] == pytest.approx(500.0, abs=0.5) and not rep["lines"]["available"]
    assert "no RPM" in rep["lines"]["unavailable"]

    est = estimate_rotor_frequencies(flight)
    # the onboard RPM filter (bidirectional DShot, 3 harmonics) runs before gyroADC: no harmonic comb
    # survives (measured: 0.2 % of 2146 frames confirmed), so there is no estimate to draw lines from
    assert est.label == "none" and est.command_map is None
    out = with_estimated_motors(flight, est)
    assert "motors_estimated" not in out.streams and out.meta.issues[-1].kind == "rpm_estimate"
    with pytest.raises(MissingDataError):  # so the notch has no rotor speeds to work with
        notch_report(out)
    # one line does move with the commands: measured 235 Hz at the median command 0.27, growing as
    # c^0.86 (so above 250 Hz it folds back down), seen in 47 % of frames; with 2f asked for it is
    # taken as 2f of a ~117 Hz fundamental that the filtered gyro does not show (3 %)
    single = estimate_rotor_frequencies(flight, harmonics_confirm=())
    s = single.quality["search"]
    assert 215 <= s["f_ref_hz"] <= 255 and s["gamma"] >= 0.6
    assert 0.3 <= single.quality["confirmed_fraction"] <= 0.65


def test_ardupilot_batch_sampler_fragment(real):
    flight = qlog.io.load(real(AP462))
    raw = flight.get("imu_raw")
    # 18 ISBD fragments of 32 samples of one batch, contiguous at 2 kHz: 576 samples, 0.287 s
    assert len(raw) == 576 and raw.rate_hz == pytest.approx(2000.3, abs=0.5)
    assert len(contiguous_runs(raw.t_s, max_gap_s=2.0 / raw.rate_hz)) == 1
    assert flight.imu.rate_hz == pytest.approx(25.0, abs=1.0)
    assert np.all(flight.motors.command_norm == 0)  # disarmed on the bench

    f, psd = welch_psd(raw.gyro_b_rad_s, raw.rate_hz, window_s=0.064, axis=0)
    tot = psd.sum(axis=1)
    flat = (f >= 15) & (f <= 250)
    # no line: 15-250 Hz is flat within x1.6 (measured), at ~9.5e-5 rad/s/sqrt(Hz) per axis, and the
    # sensor's own lowpass rolls it off above ~260 Hz (400-600 Hz: ~15x lower)
    assert tot[flat].max() / np.median(tot[flat]) < 2.0
    assert np.sqrt(np.median(tot[flat]) / 3) == pytest.approx(9.5e-5, rel=0.3)
    assert np.mean(tot[(f >= 400) & (f <= 600)]) < 0.2 * np.mean(tot[flat])

    rep = spectrogram_report(flight, stream="imu_raw")
    assert rep["fs_hz"] == pytest.approx(2000.3, abs=0.5) and rep["frames"] >= 4
    assert not rep["lines"]["available"]
    est = estimate_rotor_frequencies(flight, stream="imu_raw")
    assert est.label == "none" and "disarmed" in est.quality["reason"]
    with pytest.raises(MissingDataError):
        notch_report(with_estimated_motors(flight, est), imu_stream="imu_raw")
