"""Rotor frequencies from the spectrum: known answers on simulated flights whose RPM is hidden.

The simulator's IMU carries 6 harmonics of each rotor's TRUE speed (``motors_true``). The test
flights drop every RPM stream and keep only ``command_norm``, made from the true speed with a
thrust-linear command map (PX4 THR_MDL_FAC = 1 / ArduPilot MOT_THST_EXPO = 1 style: thrust is
proportional to the command and to rpm^2, so rpm = rpm_max sqrt(command)), optionally divided by
a battery-voltage factor. The estimate is then compared with ``motors_true`` averaged over each
spectrum frame.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from qlog.errors import MissingDataError
from qlog.flight import Battery, Imu, Motors
from qlog.signal.harmonics import frame_average
from qlog.signal.rotor_map import CommandFrequencyMap, fit_command_map, map_degree
from qlog.sim import simulate
from qlog.vibration.notch_eval import notch_report
from qlog.vibration.rotor_estimate import estimate_rotor_frequencies, with_estimated_motors
from qlog.vibration.spectrogram import spectrogram_report

V_REF = 16.0


@pytest.fixture(scope="module")
def sims():
    """Simulations shared by the tests (about 3 s in all)."""
    return {
        "f8_1k": simulate("figure8", duration_s=10, seed=0, imu_rate_hz=1000),
        "f8_500": simulate("figure8", duration_s=10, seed=0, imu_rate_hz=500),
        "steps_1k": simulate("yaw_steps", duration_s=10, seed=1, imu_rate_hz=1000),
        "f8_quiet": simulate("figure8", duration_s=10, seed=0, imu_rate_hz=1000, vibration=False),
    }


def rpm_max_of(res) -> float:
    return float(res.truth["controller"]["max_rpm"])


def command_flight(res, voltage=None, gyro_extra=None, accel_extra=None, decimate: int = 1):
    """The simulated flight with RPM hidden: motors = command_norm only (and optionally a battery)."""
    f = res.flight
    true = f.get("motors_true")
    scale = 1.0 if voltage is None else voltage[:, None] / V_REF
    cmd = (true.rpm / (rpm_max_of(res) * scale)) ** 2
    imu = f.imu
    if gyro_extra is not None or accel_extra is not None:
        imu = Imu(imu.t_s, gyro_b_rad_s=imu.gyro_b_rad_s + (0 if gyro_extra is None else gyro_extra),
                  accel_b_m_s2=imu.accel_b_m_s2 + (0 if accel_extra is None else accel_extra), attrs=imu.attrs)
    if decimate > 1:
        imu = imu.take(slice(None, None, decimate))
    streams = {"imu": imu, "motors": Motors(true.t_s, command_norm=cmd, attrs={"rpm_source": "commanded"}),
               "motors_true": None}
    if voltage is not None:
        streams["battery"] = Battery(true.t_s, voltage_v=voltage)
    return f.with_streams(**streams)


def true_rotor_hz(res, est) -> np.ndarray:
    true = res.flight.get("motors_true")
    return frame_average(true.t_s, true.rpm / 60.0, est.t_span_s)[0]


def rel_error(res, est) -> np.ndarray:
    err = np.abs(est.rotor_hz / true_rotor_hz(res, est) - 1.0)
    assert np.isfinite(err).mean() > 0.95  # every spinning frame has an estimate
    return err[np.isfinite(err)]


def test_tracks_true_rotor_speed_at_1khz(sims):
    res = sims["f8_1k"]
    est = estimate_rotor_frequencies(command_flight(res))
    q = est.quality
    assert q["label"] == "good" and q["reason"] is None
    assert q["confirmed_fraction"] >= 0.9 and q["harmonic_detected_fraction"]["3"] >= 0.9
    err = rel_error(res, est)
    # measured: 100 % of frames within 2 % (median 0.1 %, max 1.7 %)
    assert np.mean(err < 0.02) >= 0.9
    assert np.median(err) < 0.005
    assert est.rotor_hz.shape == (est.t_s.size, 4)
    json.dumps(est.to_dict(), allow_nan=False)


def test_tracks_at_500hz_with_the_third_harmonic_folded(sims):
    res = sims["f8_500"]
    est = estimate_rotor_frequencies(command_flight(res))
    f1 = np.nanmedian(est.rotor_hz)
    # ~112 Hz: f and 2f (224 Hz) stay below the 250 Hz Nyquist frequency, 3f (336 Hz) folds to ~164 Hz
    assert 2 * f1 < 250 < 3 * f1
    q = est.quality
    assert q["label"] == "good" and not q["search"]["alias_ambiguous"]
    assert q["harmonic_detected_fraction"]["3"] >= 0.9  # confirmed at its folded frequency
    err = rel_error(res, est)
    assert np.mean(err < 0.02) >= 0.9  # measured: 100 %, max 0.7 %


def test_folded_fundamental_with_steady_commands_is_reported_ambiguous(sims):
    # every 5th sample of the 1 kHz flight (no anti-alias filter, as a blackbox log): at 200 Hz the
    # ~112 Hz fundamental folds to ~88 Hz, and a rotor at 200 - 112 Hz would put every harmonic at the
    # same folded frequency; figure-8 commands vary too little to tell which way the lines move
    est = estimate_rotor_frequencies(command_flight(sims["f8_1k"], decimate=5))
    assert est.quality["search"]["alias_ambiguous"]
    assert est.label != "good"
    assert "fs - f" in est.quality["reason"]


def test_command_map_recovers_the_known_map_and_is_reusable(sims):
    res = sims["steps_1k"]
    est = estimate_rotor_frequencies(command_flight(res))
    assert est.label == "good"
    cmap = est.command_map
    lo, hi = cmap.command_range
    assert hi - lo > 0.15  # yaw steps: motors between ~95 and ~127 Hz
    c = np.linspace(lo, hi, 50)
    truth = rpm_max_of(res) * np.sqrt(c) / 60.0
    # measured: at most 0.6 % off over the fitted commands (quadratic vs the true square root)
    assert np.max(np.abs(cmap.apply(c) / truth - 1.0)) < 0.015
    assert cmap.residual_rel < 0.01
    back = CommandFrequencyMap.from_dict(json.loads(json.dumps(cmap.to_dict())))
    assert back == cmap

    other = sims["f8_1k"]
    reused = estimate_rotor_frequencies(command_flight(other), command_map=back)
    assert reused.label == "good" and reused.settings["command_map_given"]
    assert reused.command_map is back
    assert reused.quality["map_residual_rel"] < 0.02
    assert np.mean(rel_error(other, reused) < 0.02) >= 0.9


def test_voltage_scaled_map(sims):
    res = sims["f8_1k"]
    t = res.flight.get("motors_true").t_s
    volt = 16.8 - 1.2 * t / t[-1]  # 7 % sag over the flight
    est = estimate_rotor_frequencies(command_flight(res, voltage=volt))
    cmap = est.command_map
    assert est.label == "good" and cmap.v_ref_v == pytest.approx(np.median(volt), rel=0.02)
    err = rel_error(res, est)
    assert np.mean(err < 0.02) >= 0.9
    # the map, given commands and voltage, gives the true speed
    true = res.flight.get("motors_true")
    cmd = (true.rpm / (rpm_max_of(res) * volt[:, None] / V_REF)) ** 2
    pred = cmap.apply(cmd[::50], volt[::50, None])
    assert np.median(np.abs(pred / (true.rpm[::50] / 60.0) - 1.0)) < 0.01
    # without the voltage the map misses the sag (measured: max error 8 % instead of 1.1 %)
    blind = estimate_rotor_frequencies(command_flight(res, voltage=volt), battery=None)
    assert blind.command_map.v_ref_v is None
    assert rel_error(res, blind).max() > 2 * err.max()


def test_structural_resonance_is_not_tracked(sims):
    res = sims["f8_1k"]
    t = res.flight.imu.t_s
    tone = np.sin(2 * np.pi * 180.0 * t)[:, None]
    # as strong as the rotors' own fundamental lines (0.08 rad/s, 3.5 m/s^2 per rotor)
    flight = command_flight(res, gyro_extra=0.08 * tone * [1.0, 0.7, 0.4], accel_extra=3.0 * tone * [0.5, 1.0, 0.3])
    est = estimate_rotor_frequencies(flight)
    assert est.label == "good"
    for k in (1, 2, 3):
        assert np.nanmin(np.abs(k * est.rotor_hz - 180.0)) > 10.0
    assert np.mean(rel_error(res, est) < 0.02) >= 0.9


def test_a_fixed_line_alone_is_not_a_rotor(sims):
    # no rotor vibration, a 130 Hz resonance, and commands spanning ~0.24-0.43 (yaw steps)
    res = simulate("yaw_steps", duration_s=10, seed=1, imu_rate_hz=1000, vibration=False)
    t = res.flight.imu.t_s
    tone = np.sin(2 * np.pi * 130.0 * t)[:, None]
    est = estimate_rotor_frequencies(command_flight(res, gyro_extra=0.05 * tone, accel_extra=2.0 * tone))
    assert est.label == "none"
    assert est.command_map is None and np.all(np.isnan(est.rotor_hz))


def test_no_vibration_gives_none(sims):
    flight = command_flight(sims["f8_quiet"])
    est = estimate_rotor_frequencies(flight)
    q = est.quality
    assert q["label"] == "none" and q["confirmed_fraction"] < 0.1
    assert "spinning frames" in q["reason"]
    out = with_estimated_motors(flight, est)
    assert "motors_estimated" not in out.streams and out.motors.rpm is None
    assert out.meta.issues[-1].kind == "rpm_estimate" and "could not be estimated" in out.meta.issues[-1].message


def test_disarmed_gives_none_and_missing_commands_raise(sims):
    flight = command_flight(sims["f8_1k"])
    m = flight.motors
    idle = flight.with_streams(motors=Motors(m.t_s, command_norm=np.zeros_like(m.command_norm)))
    est = estimate_rotor_frequencies(idle)
    assert est.label == "none" and "disarmed" in est.quality["reason"]
    with pytest.raises(MissingDataError):
        estimate_rotor_frequencies(flight.with_streams(motors=Motors(m.t_s, rpm=np.ones_like(m.command_norm))))
    with pytest.raises(MissingDataError):
        estimate_rotor_frequencies(flight, stream="imu_nope")


def test_estimated_motors_feed_the_spectrogram_and_notch_pipelines(sims):
    res = sims["f8_1k"]
    flight = command_flight(res)
    est = estimate_rotor_frequencies(flight)
    out = with_estimated_motors(flight, est)
    me = out.get("motors_estimated")
    assert me.attrs["rpm_source"] == "estimated" and me.attrs["quality"] == "good"
    assert me.rpm.shape == (est.t_s.size, 4) and np.all(me.rpm > 0)
    assert out.motors.attrs["rpm_source"] == "estimated" and out.motors.rpm.shape == flight.motors.command_norm.shape
    assert np.array_equal(out.motors.command_norm, flight.motors.command_norm)
    assert out.meta.issues[-1].kind == "rpm_estimated" and "quality good" in out.meta.issues[-1].message
    # the filled motors stream follows the true speed sample by sample
    true = res.flight.get("motors_true").rpm
    assert np.median(np.abs(out.motors.rpm / true - 1.0)) < 0.01

    rep = spectrogram_report(out, motors="motors_estimated", axes=["gyro_x", "accel_y"])
    assert rep["lines"]["available"] and rep["lines"]["source"] == "motors:estimated"
    g1 = rep["axes"]["gyro_x"]["groups"][0]
    assert g1["carries_noise"] and g1["f_hz_median"] == pytest.approx(np.median(true) / 60.0, rel=0.02)

    notch = notch_report(out, firmware=(), mode="dynamic")
    assert notch["settings"]["rpm_source"] == "estimated"
    assert notch["variance"]["dynamic"]["accel_y"] < 0.5 * notch["variance"]["raw"]["accel_y"]


def test_fit_command_map_on_known_points():
    rng = np.random.default_rng(3)
    c = rng.uniform(0.1, 0.9, (400, 4))
    gain = np.array([1.02, 0.99, 1.0, 0.99])
    f = (20.0 + 300.0 * c - 60.0 * c ** 2) * gain
    f[::40, 0] = 500.0  # frames captured by something else
    m = fit_command_map(c, f, motor_gain=gain)
    assert m.coef == pytest.approx((20.0, 300.0, -60.0), abs=1e-6)
    assert m.n_points == c.size - 10 and m.residual_hz < 1e-6
    assert m.apply(c[:5]) == pytest.approx(((20.0 + 300.0 * c - 60.0 * c ** 2) * gain)[:5])
    assert m.apply(0.5) == pytest.approx(20.0 + 150.0 - 15.0)  # a scalar command: no per-motor gain
    assert map_degree(np.full(10, 0.3)) == 0 and map_degree(np.linspace(0.3, 0.35, 10)) == 1
    # a quadratic that would bend down inside the commands falls back to a line
    cc = np.linspace(0.1, 0.9, 50)
    down = fit_command_map(cc, 100.0 + 200.0 * cc - 180.0 * cc ** 2, degree=2)
    assert len(down.coef) == 2
    with pytest.raises(ValueError):
        fit_command_map(c[:, 0], f[:3, 0])
