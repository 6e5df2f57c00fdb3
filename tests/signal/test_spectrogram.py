"""spectrogram_report on simulated flights (answers from the simulator's truth) and on real logs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import qlog
from qlog.errors import MissingDataError
from qlog.flight import Imu, Motors
from qlog.signal.harmonic_scores import THRESHOLD_DB
from qlog.signal.harmonics import fold_frequency
from qlog.sim import simulate
from qlog.sim.sensors import Vibration, rotor_angle
from qlog.vibration.spectrogram import (
    SpectrogramReport,
    compute_spectrogram,
    score_spectrogram,
    spectrogram_report,
)


def harmonic_power(res, axis: str) -> np.ndarray:
    """(K,) mean power of each injected vibration harmonic on one IMU axis, from the truth."""
    v, f = res.truth["vibration"], res.flight
    rpm_true, rpm_cmd = f.streams["motors_true"].rpm, f.motors.rpm
    phi = rotor_angle(rpm_true, rpm_cmd, res.truth["true_vehicle"]["motor_tau_s"],
                      1.0 / res.truth["rates_hz"]["imu"], np.array(v["rotor_angle0_rad"]))
    kind, j = axis.split("_")[0], "xyz".index(axis[-1])
    out = []
    for k in range(v["harmonics"]):
        only = np.eye(v["harmonics"])[k]
        gains = (np.array(v[n]) for n in ("accel_gain", "gyro_gain", "accel_phase_rad", "gyro_phase_rad"))
        vib = Vibration(v["reference_rpm"], np.array(v["accel_amp_m_s2"]) * only,
                        np.array(v["gyro_amp_rad_s"]) * only, *gains)
        accel, gyro = vib.signals(phi, rpm_true)
        out.append(np.mean((gyro if kind == "gyro" else accel)[:, j] ** 2))
    return np.array(out)


def density_sq(res, axis: str) -> float:
    n = res.truth["noise"]
    return (n["gyro_density_rad_s_rthz"] if axis.startswith("gyro") else n["accel_density_m_s2_rthz"]) ** 2


@pytest.fixture(scope="module")
def hover():
    return simulate("hover", duration_s=8, seed=0)


@pytest.fixture(scope="module")
def figure8():
    return simulate("figure8", duration_s=8, seed=0)


@pytest.fixture(scope="module")
def figure8_600():
    return simulate("figure8", duration_s=8, seed=1, imu_rate_hz=600)


def test_hover_finds_every_injected_harmonic_with_its_power(hover):
    rep = spectrogram_report(hover.flight, axes=["gyro_x", "accel_y"])
    json.dumps(rep, allow_nan=False)
    rpm = hover.flight.motors.rpm.mean()
    assert rep["lines"]["available"] and rep["lines"]["source"] == "motors:commanded"
    for axis, e in rep["axes"].items():
        truth = harmonic_power(hover, axis)
        assert e["noise_floor"]["psd"] == pytest.approx(density_sq(hover, axis), rel=0.1)
        for g in e["groups"]:
            k = g["harmonic"]
            assert abs(g["f_hz_median"] - k * rpm / 60) <= rep["resolution_hz"]
            assert not g["aliased"]
            assert 10 * np.log10(g["power"] / truth[k - 1]) == pytest.approx(0.0, abs=0.5)
            expected = 10 * np.log10(1 + truth[k - 1] / (density_sq(hover, axis) * g["band_hz"]))
            assert g["carries_noise"] is bool(expected > THRESHOLD_DB)
        # four motors at one speed: every line is reported for the group, never per motor
        assert all(r["attribution"] == "group" and len(r["shared_with"]) == 3 for r in e["harmonics"])
    assert rep["rpm_scale"]["verdict"] == "ok" and rep["rpm_scale"]["ratio"] == "1"


def test_threshold_decisions_follow_the_injected_amplitudes(hover):
    # Raise the gyro noise floor so that some harmonics drop below the threshold.
    imu = hover.flight.imu
    extra = 0.03  # rad/s per sample at 2 kHz
    noisy = imu.gyro_b_rad_s + np.random.default_rng(3).standard_normal(imu.gyro_b_rad_s.shape) * extra
    fl = hover.flight.with_streams(imu=Imu(imu.t_s, gyro_b_rad_s=noisy))
    rep = spectrogram_report(fl, axes=["gyro_x", "gyro_y", "gyro_z"])
    n0 = density_sq(hover, "gyro_x") + extra**2 / (imu.rate_hz / 2)
    decided, below = 0, 0
    for axis, e in rep["axes"].items():
        truth = harmonic_power(hover, axis)
        for g in e["groups"]:
            expected = 10 * np.log10(1 + truth[g["harmonic"] - 1] / (n0 * g["band_hz"]))
            assert g["snr_db"] == pytest.approx(expected, abs=1.5)
            if abs(expected - THRESHOLD_DB) > 1.5:
                assert g["carries_noise"] is bool(expected > THRESHOLD_DB)
                decided += 1
                below += expected < THRESHOLD_DB
    assert decided >= 14 and below >= 1


def test_aliased_harmonics_are_scored_where_they_fold(figure8_600):
    res = figure8_600
    fs = 600.0
    rep = spectrogram_report(res.flight, axes=["gyro_x", "accel_z"])
    rotor_hz = np.median(res.flight.motors.rpm) / 60  # the flight is mostly at hover speed
    for axis, e in rep["axes"].items():
        truth = harmonic_power(res, axis)
        for g in e["groups"]:
            k = g["harmonic"]
            folded, aliased = fold_frequency(k * rotor_hz, fs)
            assert g["aliased"] is bool(aliased) is bool(k * rotor_hz > fs / 2)
            assert abs(g["f_hz_median"] - folded) <= rep["resolution_hz"]
            assert g["carries_noise"] is True
            # The energy is where the line folds to. The median over frames of four beating motors reads
            # low, most for 5x, which sweeps through 0 Hz (5 x 120 Hz = fs) when the rotors speed up.
            assert -4.5 < 10 * np.log10(g["power"] / truth[k - 1]) < 2.0
    assert {g["harmonic"] for g in rep["axes"]["gyro_x"]["groups"] if g["aliased"]} == {3, 4, 5, 6}


def test_folded_lines_that_collide_are_flagged():
    res = simulate("hover", duration_s=5, seed=2, imu_rate_hz=500)
    e = spectrogram_report(res.flight, axes=["gyro_x"])["axes"]["gyro_x"]
    groups = {g["harmonic"]: g for g in e["groups"]}
    # 112 Hz rotors at 500 Hz: 4x (447 Hz) folds to 53 Hz, 5x (559 Hz) to 59 Hz; 3x to 165, 6x to 171 Hz
    assert groups[4]["overlaps_harmonics"] == [5] and groups[5]["overlaps_harmonics"] == [4]
    assert groups[3]["overlaps_harmonics"] == [6] and groups[6]["overlaps_harmonics"] == [3]
    assert groups[1]["overlaps_harmonics"] == [] and not groups[1]["aliased"]


def test_no_vibration_no_noise_carrying_lines():
    res = simulate("figure8", duration_s=6, seed=0, vibration=False)
    rep = spectrogram_report(res.flight, axes=["gyro_x", "accel_x"])
    for e in rep["axes"].values():
        assert e["noise_carrying"] == []
        assert all(abs(g["snr_db"]) < 2.0 for g in e["groups"])
    assert rep["rpm_scale"]["verdict"] == "no_lines"


@pytest.mark.parametrize("mult, ratio, verdict",
                         [(1.0, "1", "ok"), (7.0, "1/7", "scaled"), (0.5, "2", "scaled")])
def test_rpm_scale_errors_are_detected(figure8, mult, ratio, verdict):
    m = figure8.flight.motors
    fl = figure8.flight.with_streams(motors=Motors(m.t_s, rpm=m.rpm * mult, attrs=m.attrs))
    rep = spectrogram_report(fl, axes=["gyro_x", "gyro_y"])
    check = rep["rpm_scale"]
    assert check["ratio"] == ratio and check["verdict"] == verdict
    assert check["factor"] == pytest.approx(1 / mult, rel=0.005)
    if mult == 7.0:
        assert "electrical RPM with 7 pole pairs" in check["message"]
        fixed = spectrogram_report(fl, axes=["gyro_x"], rpm_scale=1 / 7)
        assert fixed["rpm_scale"]["verdict"] == "ok"
        assert fixed["axes"]["gyro_x"]["groups"][0]["carries_noise"] is True


def test_without_motors_the_spectrogram_still_comes(hover):
    fl = hover.flight.with_streams(motors=None, motors_true=None)
    res = compute_spectrogram(fl)
    assert res.axes == ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
    assert res.spectrogram.psd.shape[:2] == (6, res.spectrogram.t_s.size) and res.lines is None
    rep = spectrogram_report(fl)
    json.dumps(rep, allow_nan=False)
    assert rep["lines"]["unavailable"] == "unavailable because the flight has no motor data"
    assert rep["rpm_scale"] is None
    e = rep["axes"]["gyro_x"]
    assert e["harmonics"] == [] and e["frames"] == rep["frames"] > 20
    assert e["noise_floor"]["density"] > 0


def test_motor_commands_without_rpm_are_not_lines(hover):
    m = hover.flight.motors
    fl = hover.flight.with_streams(motors=Motors(m.t_s, command_norm=np.full(m.rpm.shape, 0.5)))
    rep = spectrogram_report(fl, axes=["gyro_x"])
    assert "has no RPM" in rep["lines"]["unavailable"] and not rep["lines"]["available"]


def test_bad_requests(hover):
    with pytest.raises(MissingDataError, match="no IMU stream"):
        compute_spectrogram(hover.flight, stream="imu_2")
    with pytest.raises(ValueError, match="unknown axis"):
        compute_spectrogram(hover.flight, axes=["gyro_w"])
    imu = hover.flight.imu
    only_gyro = hover.flight.with_streams(imu=Imu(imu.t_s, gyro_b_rad_s=imu.gyro_b_rad_s))
    with pytest.raises(MissingDataError, match="accel"):
        compute_spectrogram(only_gyro, axes=["accel_x"])
    assert compute_spectrogram(only_gyro).axes == ("gyro_x", "gyro_y", "gyro_z")


def test_real_sitl_ulog_has_rotor_lines_but_no_vibration(real):
    """PX4 SITL (Gazebo): esc_status RPM ~2200-3160 during the 17-28 s flight, IMU at 250 Hz.

    The simulated IMU has broadband noise and no rotor vibration, so no line stands out:
    the largest group score measured is 4.6 dB (accel_z, 4x folded to ~56 Hz), and the comb
    search finds nothing to check the RPM scale against.
    """
    fl = qlog.load(real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg"))
    rep = spectrogram_report(fl)
    json.dumps(rep, allow_nan=False)
    assert rep["fs_hz"] == pytest.approx(250.0) and rep["resolution_hz"] == pytest.approx(2.0)
    assert rep["lines"]["available"] and rep["lines"]["source"] == "motors:measured"
    assert 80 <= rep["lines"]["spinning_frames"] <= 110  # ~12 s of flight at 8 frames/s
    for axis, e in rep["axes"].items():
        assert e["noise_carrying"] == []
        snr = [g["snr_db"] for g in e["groups"]]
        assert all(abs(x) < THRESHOLD_DB for x in snr)
        g1 = e["groups"][0]
        assert 44 < g1["f_hz_median"] < 54 and not g1["aliased"]  # ~2900 RPM hover
        assert [g["aliased"] for g in e["groups"]] == [False, False, True, True, True, True]
        lo, hi = (1e-4, 1e-3) if axis.startswith("gyro") else (5e-4, 5e-3)
        assert lo < e["noise_floor"]["density"] < hi
    assert rep["rpm_scale"]["verdict"] == "no_lines"


def test_real_bench_ulog_without_motors_skips_dropouts_and_shows_its_tone(real):
    """Unarmed AUAV-X21 on a bench: IMU 250 Hz with logging dropouts, no motor data.

    gyro_x carries a steady narrow tone at ~116-118 Hz, ~11 dB above its median level (measured);
    the gaps must not be bridged by any frame.
    """
    fl = qlog.load(real("ulog/px4_auavx21_quad_bench_250hz_sample.ulg"))
    res = compute_spectrogram(fl)
    s = res.spectrogram
    t = fl.imu.t_s
    gaps = np.flatnonzero(np.diff(t) > 2 / fl.imu.rate_hz)
    assert gaps.size >= 1
    for g in gaps:
        assert not np.any((s.t_span_s[:, 0] <= t[g]) & (s.t_span_s[:, 1] >= t[g + 1]))
    assert res.lines_unavailable == "unavailable because the flight has no motor data"
    level = np.median(s.psd[0], axis=0)
    rel_db = 10 * np.log10(level / np.median(level))
    band = (s.f_hz > 110) & (s.f_hz < 122)
    assert rel_db[band].max() > 8.0
    assert 10 * np.log10(np.median(s.psd[1], axis=0)[band] / np.median(s.psd[1])).max() < 8.0


def test_real_ulog_with_a_10_hz_imu_cannot_score_any_line(real):
    """fmuv3 flight: sensor_combined at 9.6 Hz, esc_status RPM 1330-2980: every line folds."""
    fl = qlog.load(real("ulog/px4_fmuv3_quad_flight_escrpm_esc_status_log.ulg"))
    rep = spectrogram_report(fl, axes=["gyro_x"])
    json.dumps(rep, allow_nan=False)
    e = rep["axes"]["gyro_x"]
    assert rep["fs_hz"] == pytest.approx(9.6, abs=0.1)
    assert all(g["aliased"] and g["frames"] == 0 and g["snr_db"] is None for g in e["groups"])
    assert rep["rpm_scale"]["verdict"] == "no_lines"


def test_report_is_frozen_typed_and_its_json_keeps_the_keys(hover):
    res = compute_spectrogram(hover.flight, axes=("gyro_x", "accel_y"))
    rep = score_spectrogram(res)
    assert isinstance(rep, SpectrogramReport) and rep.lines.available
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.frames = 0
    d = rep.to_dict()
    assert list(d) == ["schema_version", "stream", "fs_hz", "window_s", "overlap", "resolution_hz", "frames",
                       "t_range_s", "threshold_db", "lines", "rpm_scale", "axes"]
    assert d["schema_version"] == 1 and list(d["axes"]) == ["gyro_x", "accel_y"]
    assert d == spectrogram_report(hover.flight, axes=["gyro_x", "accel_y"])
    acc = rep.axis("accel_y")
    assert list(d["axes"]["accel_y"]) == ["unit", "frames", "noise_floor", "harmonics", "groups", "noise_carrying",
                                          "rpm_scale"]
    assert d["axes"]["accel_y"]["noise_floor"]["density"] == acc.noise_floor.density
    assert acc.rpm_scale is not None and d["axes"]["accel_y"]["rpm_scale"] == acc.rpm_scale.to_dict()
    assert d["lines"]["n_motors"] == rep.lines.n_motors == 4
    with pytest.raises(KeyError):
        rep.axis("gyro_z")
