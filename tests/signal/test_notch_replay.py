"""Firmware notch rules (PX4, Betaflight, ArduPilot), stale ESCs, and the onboard-filter replay."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from qlog.flight import Imu, Motors
from qlog.signal.notch_firmware import ardupilot_harmonic_bank, betaflight_rpm_bank, px4_dnf_bank
from qlog.vibration.notch_onboard import replay_onboard_gyro
from qlog.vibration.notch_replay import detect_stale, firmware_settings_like, ideal_rpm, replay_firmware

FS = 2000.0
T = np.arange(int(3 * FS)) / FS
TAIL = slice(int(1.0 * FS), None)


def tones(*freqs):
    return np.stack([sum(np.sin(2 * np.pi * f * T + i) for i, f in enumerate(freqs))] * 2, axis=1)


def amp(y, f):
    """Amplitude of the f Hz line in the tail of column 0 (lock-in)."""
    return 2 * abs(np.mean(y[TAIL, 0] * np.exp(-2j * np.pi * f * T[TAIL])))


def const_hz(*f):
    return np.tile(np.array(f, dtype=np.float64), (len(T), 1))


# --- PX4 ----------------------------------------------------------------------------------------

def test_px4_disables_notches_at_or_above_nyquist():
    x = tones(400.0, 800.0, 150.0)
    ok = np.ones((len(T), 1), bool)
    y3, _ = px4_dnf_bank(x, const_hz(400.0), ok, FS, harmonics=3, bandwidth_hz=20.0)
    y2, _ = px4_dnf_bank(x, const_hz(400.0), ok, FS, harmonics=2, bandwidth_hz=20.0)
    assert amp(y3, 400) < 1e-3 and amp(y3, 800) < 1e-3 and amp(y3, 150) > 0.99
    np.testing.assert_array_equal(y3, y2)  # the 1200 Hz notch (>= fs/2) was disabled, not run


def test_px4_resets_state_only_on_jumps_larger_than_bandwidth():
    x = tones(120.0)
    ok = np.ones((len(T), 1), bool)
    for jump, resets in ((0.5 * 15.0, 1), (2.0 * 15.0, 2)):
        hz = const_hz(100.0)
        hz[len(T) // 2:] += jump
        _, r = px4_dnf_bank(x, hz, ok, FS, harmonics=1, bandwidth_hz=15.0, min_hz=25.0)
        assert int(r[0]) == resets  # the first enable is a reset too
    # moves of <= 0.1 Hz do not touch the coefficients
    hz = const_hz(100.0)
    hz[len(T) // 2:] += 0.05
    a, _ = px4_dnf_bank(x, hz, ok, FS, harmonics=1, bandwidth_hz=15.0)
    b, _ = px4_dnf_bank(x, const_hz(100.0), ok, FS, harmonics=1, bandwidth_hz=15.0)
    np.testing.assert_array_equal(a, b)


def test_px4_parks_harmonics_at_the_minimum():
    # ESC at 10 Hz with DNF_MIN 25, BW 20: notches at max(h f, fmin + (h-1) BW/2) = 25, 35, 45 Hz
    x = tones(25.0, 35.0, 45.0, 10.0)
    y, _ = px4_dnf_bank(x, const_hz(10.0), np.ones((len(T), 1), bool), FS, 3, 20.0, 25.0)
    assert max(amp(y, 25), amp(y, 35), amp(y, 45)) < 1e-3 and amp(y, 10) > 0.9


def _motors(rpm, t=T, source="measured"):
    return Motors(t, rpm=rpm, attrs={"rpm_source": source})


def _moving_rpm(stale_motor=None, t_stale=0.8):
    rng = np.random.default_rng(0)
    base = 6600 + 600 * np.sin(2 * np.pi * 0.5 * T)[:, None] + np.arange(4) * 40 + rng.normal(0, 5, (len(T), 4))
    rpm = base.copy()
    if stale_motor is not None:
        i = int(t_stale * FS)
        rpm[i:, stale_motor - 1] = rpm[i, stale_motor - 1]
    return base, rpm


def test_stale_esc_detected_and_px4_disables_after_timeout():
    true_rpm, logged = _moving_rpm(stale_motor=2, t_stale=0.8)
    motors = _motors(logged)
    runs = detect_stale(motors)
    assert [r.channel for r in runs] == [2] and runs[0].t_start_s == pytest.approx(0.8, abs=1e-3)
    x = np.stack([np.sin(2 * np.pi * np.cumsum(true_rpm[:, 1] / 60) / FS)] * 2, 1)
    settings = {"IMU_GYRO_DNF_HMC": 1, "IMU_GYRO_DNF_BW": 15.0}
    y, info = replay_firmware("px4", x, T, FS, motors, settings)
    assert info["stale_runs"][0]["motor"] == 2 and "disabled" in info["stale_behaviour"]
    # with a 1 s timeout instead of 3 s the notches are gone from t = 1.8 s: identical before that
    hz = np.abs(logged) / 60
    ok = np.ones_like(hz, bool)
    y_all_ok, _ = px4_dnf_bank(x, hz, ok, FS, 1, 15.0, 25.0)
    np.testing.assert_array_equal(y, y_all_ok)  # the run (2.2 s) is shorter than PX4's 3 s timeout
    ok[int(1.8 * FS):, 1] = False
    y_off, _ = px4_dnf_bank(x, hz, ok, FS, 1, 15.0, 25.0)
    np.testing.assert_array_equal(y_off[: int(1.8 * FS)], y_all_ok[: int(1.8 * FS)])
    assert np.any(y_off[int(1.8 * FS):] != y_all_ok[int(1.8 * FS):])


def test_ideal_fallback_predicts_stale_motor_from_healthy_ones():
    true_rpm, logged = _moving_rpm(stale_motor=3, t_stale=1.0)
    motors = _motors(logged)
    rpm = ideal_rpm(T, motors, detect_stale(motors))
    early, late = T < 0.999, T > 1.01
    np.testing.assert_allclose(rpm[early], logged[early])
    np.testing.assert_allclose(rpm[late][:, [0, 1, 3]], logged[late][:, [0, 1, 3]])
    # motors here differ by a constant offset: the fit on the second before the run recovers motor 3
    assert np.abs(rpm[late, 2] - true_rpm[late, 2]).mean() < 0.1 * np.abs(logged[late, 2] - true_rpm[late, 2]).mean()
    # with no history before the run it follows the healthy mean plus its offset at the start
    _, early_stall = _moving_rpm(stale_motor=3, t_stale=0.2)
    m2 = _motors(early_stall)
    r2 = ideal_rpm(T, m2, detect_stale(m2))
    i0 = int(np.argmax(T >= 0.2))
    mean_ok = early_stall[:, [0, 1, 3]].mean(axis=1)
    np.testing.assert_allclose(r2[T > 0.21, 2], (mean_ok + early_stall[i0, 2] - mean_ok[i0])[T > 0.21])


# --- Betaflight ---------------------------------------------------------------------------------

def test_betaflight_clamps_at_048_fs():
    x = tones(960.0, 300.0)
    y3 = betaflight_rpm_bank(x, const_hz(400.0), FS, harmonics=3, min_hz=100)
    y2 = betaflight_rpm_bank(x, const_hz(400.0), FS, harmonics=2, min_hz=100)
    assert amp(y3, 960) < 0.02  # harmonic 3 (1200 Hz) is clamped to 0.48 fs = 960 Hz
    assert amp(y2, 960) > 0.9 and amp(y3, 300) > 0.9


def test_betaflight_fade_and_weights():
    fade, min_hz = 50.0, 100.0
    f1 = min_hz + 0.4 * fade  # weight 0.4 on the fundamental
    x = tones(f1, 2 * f1, 3 * f1)
    y = betaflight_rpm_bank(x, const_hz(f1), FS, 3, 500, min_hz, fade, 150.0, (100, 0, 50))
    assert amp(y, f1) == pytest.approx(1 - 0.4, abs=0.01)       # wet/dry mix with the faded weight
    full = betaflight_rpm_bank(x, const_hz(f1), FS, 3, 500, min_hz, fade, 150.0, (100, 100, 100))
    # weight 0: harmonic skipped (only the neighbouring notches' skirts touch it)
    assert amp(y, 2 * f1) > 0.97 and amp(full, 2 * f1) < 0.02
    assert amp(y, 3 * f1) == pytest.approx(0.5 * amp(y, 2 * f1), abs=0.02)
    below = betaflight_rpm_bank(x, const_hz(90.0), FS, 1, 500, min_hz, fade)
    np.testing.assert_array_equal(below, x.astype(np.float32))  # clamped to the minimum: weight 0


def test_betaflight_keeps_a_stale_esc_frozen():
    _, logged = _moving_rpm(stale_motor=1, t_stale=1.0)
    x = tones(123.0)
    y, info = replay_firmware("betaflight", x, T, FS, _motors(logged), firmware_settings_like(5, 3, 110, "betaflight"))
    hz = np.abs(logged) / 60
    s = info["settings"]
    ref = betaflight_rpm_bank(x, hz, FS, s["rpm_filter_harmonics"], s["rpm_filter_q"], s["rpm_filter_min_hz"])
    np.testing.assert_array_equal(y, ref)
    assert "frozen" in info["stale_behaviour"] and s["rpm_filter_q"] == 500


# --- ArduPilot ----------------------------------------------------------------------------------

def test_ardupilot_minimum_frequency_and_depth():
    x = tones(80.0, 50.0, 300.0)
    # motor at 50 Hz, FREQ 80: the vehicle code floors the centre at FREQ
    y = ardupilot_harmonic_bank(x, np.maximum(80.0, const_hz(50.0)), FS, 80.0, 40.0, 40.0, (1,))
    assert amp(y, 80) < 0.02 and amp(y, 50) > 0.8
    y20 = ardupilot_harmonic_bank(x, const_hz(300.0), FS, 80.0, 40.0, 20.0, (1,), update_hz=None)
    assert amp(y20, 300) == pytest.approx(0.1, abs=0.005)  # depth A^2 = 10^(-20/20)


def test_ardupilot_drops_harmonics_at_048_fs_and_fades_below_min():
    x = tones(400.0, 800.0, 950.0)
    y = ardupilot_harmonic_bank(x, const_hz(400.0), FS, 80.0, 40.0, 40.0, (1, 2, 3))
    y12 = ardupilot_harmonic_bank(x, const_hz(400.0), FS, 80.0, 40.0, 40.0, (1, 2))
    np.testing.assert_array_equal(y, y12)  # 1200 Hz >= 0.48 fs: disabled (passes, state tracks input)
    # below FREQ * FM_RAT the depth fades towards none, and below a quarter of it the notch is off
    x = tones(100.0, 15.0)
    mid = ardupilot_harmonic_bank(x, const_hz(60.0), FS, 100.0, 40.0, 40.0, (1,), freq_min_ratio=1.0)
    off = ardupilot_harmonic_bank(x, const_hz(15.0), FS, 100.0, 40.0, 40.0, (1,), freq_min_ratio=1.0)
    # centre 60 Hz < minimum 100 Hz: the notch is held at 100 Hz with A faded linearly towards 1
    # between the minimum and a quarter of it: A = A0 + (1 - A0) (60 - 100) / (25 - 100)
    a = 0.1 + 0.9 * (60 - 100) / (25 - 100)
    assert amp(mid, 100) == pytest.approx(a * a, abs=0.01)
    np.testing.assert_allclose(off, x.astype(np.float32))  # below a quarter: disabled


def test_ardupilot_stale_esc_parks_at_freq():
    _, logged = _moving_rpm(stale_motor=4, t_stale=0.5)
    x = tones(60.0)
    settings = {"INS_HNTCH_FREQ": 60.0, "INS_HNTCH_BW": 15.0, "INS_HNTCH_HMNCS": 1, "INS_HNTCH_OPTS": 2}
    y, info = replay_firmware("ardupilot", x, T, FS, _motors(logged), settings)
    assert "park" in info["stale_behaviour"]
    # after the 1 s telemetry timeout motor 4's notch sits at FREQ = 60 Hz and removes that tone
    late = slice(int(2.0 * FS), None)
    assert 2 * abs(np.mean(y[late, 0] * np.exp(-2j * np.pi * 60 * T[late]))) < 0.05
    early = slice(int(0.2 * FS), int(1.4 * FS))
    assert 2 * abs(np.mean(y[early, 0] * np.exp(-2j * np.pi * 60 * T[early]))) > 0.8


# --- onboard replay -----------------------------------------------------------------------------

def test_onboard_replay_recovers_known_px4_filter():
    t = np.arange(int(6 * FS)) / FS
    rng = np.random.default_rng(5)
    rpm = np.array([6600.0, 6660.0, 6720.0, 6780.0])
    motion = 0.3 * np.sin(2 * np.pi * 1.3 * t)[:, None] * np.array([1.0, -0.5, 0.2])
    vib = sum(0.05 / h * np.sin(2 * np.pi * h * r / 60 * t + h)[:, None] for r in rpm for h in (1, 2, 3))
    raw = motion + vib + 0.3 * np.sin(2 * np.pi * 250.0 * t)[:, None] + rng.normal(0, 0.003, (len(t), 3))
    params = {"IMU_GYRO_DNF_EN": 1, "IMU_GYRO_DNF_HMC": 3, "IMU_GYRO_DNF_BW": 15.0, "IMU_GYRO_DNF_MIN": 25.0,
              "IMU_GYRO_NF0_FRQ": 250.0, "IMU_GYRO_NF0_BW": 20.0, "IMU_GYRO_NF1_FRQ": 0.0, "IMU_GYRO_NF1_BW": 20.0,
              "IMU_GYRO_CUTOFF": 80.0}
    # the "onboard" output, built independently with scipy (LTI here: constant RPM)
    y = raw.copy()
    stages = [signal.iirnotch(max(h * r / 60, 25.0 + (h - 1) * 7.5), max(h * r / 60, 25.0 + (h - 1) * 7.5) / 15.0,
                              fs=FS) for r in rpm for h in (1, 2, 3)]
    stages += [signal.iirnotch(250.0, 250.0 / 20.0, fs=FS), signal.butter(2, 80.0, fs=FS)]
    for b, a in stages:
        y = signal.lfilter(b, a, y, axis=0, zi=signal.lfilter_zi(b, a)[:, None] * y[0])[0]
    pub = slice(3, None, 4)  # published at 500 Hz, stamped with the last raw sample
    onboard = Imu(t[pub], gyro_b_rad_s=y[pub] + np.array([0.01, -0.02, 0.005]))
    rep = replay_onboard_gyro(params, Imu(t, gyro_b_rad_s=raw), onboard, _motors(np.tile(rpm, (len(t), 1)), t))
    assert rep["lag_ms"] == 0.0 and rep["not_replayed"] == []
    assert [s["stage"] for s in rep["stages"] if s["applied"]] == ["esc_rpm_notches", "notch0", "lowpass"]
    for ax in rep["axes"].values():
        assert ax["relative_residual"] < 1e-4 and ax["correlation"] > 0.99999
        assert ax["gain"] == pytest.approx(1.0, abs=1e-4)
    assert rep["axes"]["gyro_y"]["offset"] == pytest.approx(-0.02, abs=1e-5)
    # the wrong settings leave a clear residual
    wrong = replay_onboard_gyro({**params, "IMU_GYRO_CUTOFF": 30.0}, Imu(t, gyro_b_rad_s=raw), onboard,
                                _motors(np.tile(rpm, (len(t), 1)), t))
    assert wrong["axes"]["gyro_x"]["relative_residual"] > 100 * rep["axes"]["gyro_x"]["relative_residual"]
