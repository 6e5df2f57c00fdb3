"""Harmonic lines, their scores and the RPM-scale check on synthetic spectra with known lines."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.flight import Flight, FlightMeta, Imu, Motors
from qlog.signal.harmonic_scores import THRESHOLD_DB
from qlog.signal.harmonics import fold_frequency, frame_average, harmonic_lines
from qlog.signal.rpm_scale import check_rpm_scale, name_ratio
from qlog.vibration.spectrogram import compute_spectrogram, spectrogram_report

FS = 2000.0
DENSITY = 1e-3  # rad/s/sqrt(Hz)


def synthetic_flight(rpm0, tones, duration_s=8.0, fs=FS, wobble=0.0, seed=0, motor_rate_hz=None):
    """Gyro x = white noise + sum of amp sin(k phi_m) for (motor, harmonic) -> amp in tones.

    rpm_m(t) = rpm0[m] (1 + wobble sin(2 pi 0.3 t + m)); the motors stream samples it.
    """
    t = np.arange(int(duration_s * fs)) / fs
    wave = np.sin(2 * np.pi * 0.3 * t[:, None] + np.arange(len(rpm0)))
    rpm = np.asarray(rpm0, float)[None, :] * (1 + wobble * wave)
    phi = 2 * np.pi * np.cumsum(rpm / 60.0, axis=0) / fs
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((t.size, 3)) * DENSITY * np.sqrt(fs / 2)
    for (m, k), amp in tones.items():
        g[:, 0] += amp * np.sin(k * phi[:, m] + rng.uniform(0, 2 * np.pi))
    step = 1 if motor_rate_hz is None else round(fs / motor_rate_hz)
    streams = {"imu": Imu(t, gyro_b_rad_s=g),
               "motors": Motors(t[::step], rpm=rpm[::step], attrs={"rpm_source": "measured"})}
    return Flight(FlightMeta(name="synthetic"), streams)


def rows_by_key(entry):
    return {(r["motor"], r["harmonic"]): r for r in entry["harmonics"]}


def expected_snr_db(amp, band_hz):
    return 10 * np.log10(1 + amp**2 / 2 / (DENSITY**2 * band_hz))


def test_fold_frequency_known_answers():
    f, al = fold_frequency(np.array([100.0, 999.0, 1000.0, 1001.0, 1200.0, 2100.0, 4900.0]), 2000.0)
    assert f == pytest.approx([100, 999, 1000, 999, 800, 100, 900])
    assert al.tolist() == [False, False, False, True, True, True, True]


def test_frame_average_is_exact_for_ramps_and_weights_the_frame_centre():
    t = np.linspace(0, 10, 1001)
    v = np.stack([3 * t + 1, np.where(t < 5, 0.0, 1.0)], axis=1)
    span = np.array([[1.0, 3.0], [4.0, 6.0], [9.5, 10.5]])
    mean, spread, covered = frame_average(t, v, span)
    assert mean[0, 0] == pytest.approx(3 * 2 + 1)  # symmetric weight: the value at the centre
    assert 0.5 * 6.0 < spread[0, 0] < 6.0  # the heavily weighted middle of a 6-unit rise
    assert spread[0, 1] == 0.0
    assert mean[1, 1] == pytest.approx(0.5, abs=0.02)  # a step at the centre: half way
    assert covered.tolist() == [True, True, False]
    assert np.isnan(mean[2]).all()


def test_harmonic_lines_fold_and_flag_aliasing():
    t = np.arange(3.0)
    rotor = np.array([[100.0, 2.0], [300.0, 300.0], [np.nan, 120.0]])
    lines = harmonic_lines(t, rotor, fs_hz=500.0, df_hz=2.0, harmonics=3)
    assert lines.f_true_hz[1, 0] == pytest.approx([300, 600, 900])
    assert lines.f_hz[1, 0] == pytest.approx([200, 100, 100])
    assert lines.aliased[1, 0].tolist() == [True, True, True]
    assert lines.aliased[0, 0].tolist() == [False, False, True]
    assert lines.spinning.tolist() == [[True, False], [True, True], [False, True]]
    assert np.all(lines.half_width_hz >= 4.0)
    with pytest.raises(ValueError, match="rotor_hz"):
        harmonic_lines(t, rotor[:2], 500.0, 2.0)


def test_separable_motors_are_scored_on_their_own():
    # 80, 105, 125, 150 Hz rotors; only motor 3 harmonic 1 and motor 2 harmonic 2 vibrate.
    tones = {(2, 1): 0.02, (1, 2): 0.012}
    fl = synthetic_flight([4800, 6300, 7500, 9000], tones)
    e = spectrogram_report(fl, axes=["gyro_x"])["axes"]["gyro_x"]
    rows = rows_by_key(e)
    for (m, k), amp in tones.items():
        r = rows[(m + 1, k)]
        assert r["attribution"] == "motor" and r["shared_with"] == []
        assert r["carries_noise"] is True
        assert r["snr_db"] == pytest.approx(expected_snr_db(amp, r["band_hz"]), abs=1.0)
        assert r["power"] == pytest.approx(amp**2 / 2, rel=0.15)
        assert r["f_hz_median"] == pytest.approx(k * [4800, 6300, 7500, 9000][m] / 60, abs=0.05)
    quiet = rows[(1, 1)]
    assert quiet["attribution"] == "motor" and quiet["carries_noise"] is False
    assert abs(quiet["snr_db"]) < 1.5  # white noise alone scores ~0 dB
    # motor 3 harmonic 6 and motor 4 harmonic 5 both sit at 750 Hz
    assert 5 in rows[(3, 6)]["overlaps_harmonics"] and 6 in rows[(4, 5)]["overlaps_harmonics"]
    assert [g["harmonic"] for g in e["noise_carrying"]] == [1, 2]
    assert e["noise_floor"]["density"] == pytest.approx(DENSITY, rel=0.05)


def test_motors_at_one_speed_are_attributed_to_the_group():
    fl = synthetic_flight([6000, 6000, 6010, 5995], {(0, 1): 0.02})
    e = spectrogram_report(fl, axes=["gyro_x"])["axes"]["gyro_x"]
    r = rows_by_key(e)[(2, 1)]
    assert r["attribution"] == "group" and r["shared_with"] == [1, 3, 4]
    g = e["groups"][0]
    assert r["snr_db"] == g["snr_db"] and g["carries_noise"] is True
    assert g["power"] == pytest.approx(0.02**2 / 2, rel=0.15)


def test_threshold_separates_weak_from_strong_lines():
    # Amplitudes chosen around the threshold; the expectation comes from the injected power.
    tones = {(0, k): a for k, a in zip(range(1, 7), [0.03, 0.015, 0.012, 0.005, 0.003, 0.001])}
    fl = synthetic_flight([6000], tones, duration_s=10.0, wobble=0.02)
    e = spectrogram_report(fl, axes=["gyro_x"])["axes"]["gyro_x"]
    expected = set()
    for g in e["groups"]:
        exp = expected_snr_db(tones[(0, g["harmonic"])], g["band_hz"])
        assert g["snr_db"] == pytest.approx(exp, abs=1.5)
        assert abs(exp - THRESHOLD_DB) > 1.5  # every case is decided by more than the tolerance
        assert g["carries_noise"] is bool(exp > THRESHOLD_DB)
        expected |= {g["harmonic"]} if exp > THRESHOLD_DB else set()
    assert {g["harmonic"] for g in e["noise_carrying"]} == expected == {1, 2, 3}


def test_slow_motor_stream_is_averaged_over_each_frame():
    fl = synthetic_flight([6000, 7000], {(0, 1): 0.02, (1, 1): 0.02}, wobble=0.05, motor_rate_hz=20)
    res = compute_spectrogram(fl, axes=["gyro_x"])
    t = res.spectrogram.t_s
    truth = 6000 / 60 * (1 + 0.05 * np.sin(2 * np.pi * 0.3 * t))
    assert res.lines.rotor_hz[:, 0] == pytest.approx(truth, abs=0.05)


@pytest.mark.parametrize("mult, ratio", [(1.0, "1"), (7.0, "1/7"), (0.5, "2"), (7 / 6, "6/7")])
def test_rpm_scale_factor_is_found(mult, ratio):
    tones = {(m, k): 0.05 / k for m in range(4) for k in range(1, 7)}
    fl = synthetic_flight([6000, 6200, 6400, 6600], tones, wobble=0.05)
    res = compute_spectrogram(fl, axes=["gyro_x"])
    s = res.spectrogram
    _, check = check_rpm_scale(s.psd, s.df_hz, s.fs_hz, res.lines.rotor_hz * mult)
    assert check.ratio == ratio
    assert check.factor == pytest.approx(1 / mult, rel=0.005)
    assert check.verdict == ("ok" if mult == 1.0 else "scaled")
    assert check.margin_db > 2.0


def test_rpm_scale_without_lines_says_so():
    fl = synthetic_flight([6000, 6200], {}, wobble=0.05)
    res = compute_spectrogram(fl, axes=["gyro_x"])
    s = res.spectrogram
    _, check = check_rpm_scale(s.psd, s.df_hz, s.fs_hz, res.lines.rotor_hz)
    assert check.verdict == "no_lines" and check.factor is None
    assert "cannot be checked" in check.message


def test_name_ratio():
    assert name_ratio(1.004) == "1"
    assert name_ratio(1 / 7) == "1/7"
    assert name_ratio(0.857) == "6/7"
    assert name_ratio(60 / (2 * np.pi)) == "60/2pi"
    assert name_ratio(2.0) == "2"
    assert name_ratio(0.7314) is None or name_ratio(0.7314).count("/") == 1
    assert name_ratio(np.pi * 1.1, tol=0.001, max_term=3) is None
