"""qlog.measure: one notch, one low-pass, one rotor lag, for qlog fit and qlog gap alike."""

from functools import cache

import numpy as np
import pytest
from scipy import signal as sps

from qlog.dynamics.target_sources import notch_filter, rotor_rpm
from qlog.gap.residuals import _notch
from qlog.measure import lowpass, notch_rotor_harmonics, rotor_line_centres, rotor_speeds_rpm, to_grid
from qlog.sim import simulate


@cache
def aliased_flight():
    """A 500 Hz IMU: rotors at ~110 Hz put harmonics 3..6 above Nyquist."""
    return simulate("figure8", duration_s=6.0, imu_rate_hz=500, seed=4)


def test_fit_and_gap_see_the_same_notched_imu():
    res = aliased_flight()
    flight, vehicle = res.flight, res.vehicle
    imu, motors = flight.imu, flight.motors
    # qlog fit's rotor speeds and notch (dynamics.target_sources) ...
    t_r, rpm_fit, _ = rotor_rpm(flight, vehicle)
    accel_fit, _ = notch_filter(imu.t_s, imu.accel_b_m_s2, (t_r, rpm_fit), True, harmonics=6, q=3.0, band_hz=10.0)
    gyro_fit, _ = notch_filter(imu.t_s, imu.gyro_b_rad_s, (t_r, rpm_fit), True, harmonics=6, q=3.0, band_hz=10.0)
    # ... and qlog gap's (gap.residuals), from the same flight
    commanded = motors.attrs.get("rpm_source", "commanded") == "commanded"
    rpm_gap = rotor_speeds_rpm(motors.t_s, motors.rpm, vehicle.time_constant_s, commanded)
    imu_gap, info = _notch(imu, motors.t_s, rpm_gap, 10.0, 3.0, 6)
    assert info["applied"]
    np.testing.assert_allclose(rpm_fit, rpm_gap, rtol=0, atol=1e-12)
    np.testing.assert_allclose(accel_fit, imu_gap.accel_b_m_s2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gyro_fit, imu_gap.gyro_b_rad_s, rtol=0, atol=1e-12)
    # and the notch did something: the accelerometer lost vibration power above 2 fc
    hi = sps.butter(4, 20.0, btype="high", fs=imu.rate_hz, output="sos")
    raw_hi = np.std(sps.sosfiltfilt(hi, imu.accel_b_m_s2, axis=0))
    out_hi = np.std(sps.sosfiltfilt(hi, accel_fit, axis=0))
    assert out_hi < 0.5 * raw_hi


def test_rotor_line_centres_fold_aliased_lines():
    rpm = np.full((3, 1), 6600.0)  # 110 Hz: lines 110, 220, 330, 440, 550, 660 Hz
    f0 = rotor_line_centres(rpm, 500.0, 6, fold_min_hz=55.0)
    # 330 -> 170, 440 -> 60, 550 -> 50 (below fold_min: no notch), 660 -> 160
    np.testing.assert_allclose(f0[0], [110.0, 220.0, 170.0, 60.0, 0.0, 160.0], atol=1e-9)
    near_nyquist = rotor_line_centres(np.full((1, 1), 247.0 * 60), 500.0, 1, 0.0)
    assert near_nyquist[0, 0] == 0.0  # at 0.494 fs: dropped
    assert rotor_line_centres(np.full((1, 1), -600.0), 500.0, 1, 0.0)[0, 0] == 0.0  # reversed: 0 RPM


def test_aliased_tones_are_removed_at_their_folded_frequency():
    fs, n = 500.0, 5000
    t = np.arange(n) / fs
    rpm = np.full((n, 1), 6600.0)
    lines = 110.0 * np.arange(1, 7)
    x = np.sum([np.sin(2 * np.pi * f * t + k) for k, f in enumerate(lines) if f != 550.0], axis=0)
    y = notch_rotor_harmonics(x[:, None], fs, t, t, rpm, harmonics=6, q=3.0, band_hz=10.0)
    mid = slice(n // 5, -n // 5)
    assert np.std(y[mid, 0]) < 0.02 * np.std(x[mid])
    causal = notch_rotor_harmonics(x[:, None], fs, t, t, rpm, harmonics=6, q=3.0, band_hz=10.0, zero_phase=False)
    assert np.std(causal[mid, 0]) < 0.02 * np.std(x[mid])


def test_slow_body_motion_passes_the_moving_notches_untouched():
    fs, n = 500.0, 4000
    t = np.arange(n) / fs
    slow = np.sin(2 * np.pi * 1.0 * t)
    # the folded 5th harmonic sweeps through 0..100 Hz: notches switch on and off all the time
    rpm = np.full((n, 1), 6600.0) + 600.0 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    y = notch_rotor_harmonics(slow[:, None], fs, t, t, rpm, harmonics=6, q=3.0, band_hz=10.0)
    assert np.max(np.abs(y[n // 10:-n // 10, 0] - slow[n // 10:-n // 10])) < 1e-6


def test_lowpass_is_the_fit_butterworth_and_a_no_op_when_it_cannot_act():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 3))
    sos = sps.butter(4, 15.0, fs=200.0, output="sos")
    np.testing.assert_array_equal(lowpass(x, 200.0, 15.0), sps.sosfiltfilt(sos, x, axis=0))
    np.testing.assert_array_equal(lowpass(x, 200.0, 15.0, zero_phase=False), sps.sosfilt(sos, x, axis=0))
    np.testing.assert_array_equal(lowpass(x, 200.0, 95.0), x)  # above 0.45 fs
    np.testing.assert_array_equal(lowpass(x[:20], 200.0, 15.0), x[:20])  # too short


def test_to_grid_anti_aliases_a_fast_source():
    fs = 1000.0
    t = np.arange(2000) / fs
    x = np.sin(2 * np.pi * 90.0 * t)  # would alias to 10 Hz on a 100 Hz grid
    g = np.arange(10, 190) / 100.0
    assert np.std(to_grid(t, x, g)) < 0.05
    np.testing.assert_allclose(to_grid(t[:20], x[:20], t[:20:2]), x[:20:2])  # slow or short: plain resample


@pytest.mark.parametrize("commanded", [True, False])
def test_rotor_speeds_lag_commands_only(commanded):
    t = np.arange(200) / 100.0
    cmd = np.where(t[:, None] < 1.0, 5000.0, 7000.0) * np.ones((1, 4))
    r = rotor_speeds_rpm(t, cmd, 0.05, commanded)
    if commanded:
        assert r[101, 0] < 7000.0 and abs(r[-1, 0] - 7000.0) < 1.0
    else:
        np.testing.assert_array_equal(r, cmd)
