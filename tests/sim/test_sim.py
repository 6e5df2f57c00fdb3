"""Known-answer physics of the simulator: every check compares against an independent formula."""

import json
import tomllib

import numpy as np
import pytest
from scipy.signal import welch

from qlog import rotations as rot
from qlog.sim import SCENARIOS, default_vehicle, simulate
from qlog.units import RAD_S_PER_RPM
from qlog.vehicle import vehicle_from_dict

QUIET = {"noise": False, "vibration": False}
G = np.array([0.0, 0.0, -9.81])
H = 1.0 / 2000.0


@pytest.fixture(scope="module")
def fig8():
    return simulate("figure8", duration_s=12.0, seed=1, **QUIET)


def at_odometry(res):
    """IMU and true-rotor samples at the odometry stamps (which fall on the IMU grid)."""
    f = res.flight
    i = np.searchsorted(f.imu.t_s, f.odometry.t_s)
    assert np.allclose(f.imu.t_s[i], f.odometry.t_s, atol=1e-9)
    return i, f.imu.accel_b_m_s2[i], f.streams["motors_true"].rpm[i]


def nominal_thrust_accel(vehicle, rpm):
    """Nominal collective thrust / mass (m/s^2) from rotor speeds (N, n): thesis (2.7)."""
    return vehicle.rotor_force_n(rpm).sum(axis=1) / vehicle.mass_kg


def body_velocity(odom):
    return rot.rotate_inverse(odom.q_wb, odom.vel_w_m_s)


def test_default_vehicle_round_trips():
    v = default_vehicle()
    back = vehicle_from_dict(tomllib.loads(v.to_toml()))
    assert back.mass_kg == v.mass_kg and back.gyro_scale == 1.0652644e-3 and back.accel_scale == 4.7884e-3
    for name in ("inertia_kg_m2", "rotor_pos_b_m", "rotor_dir", "thrust_curve_rpm", "mixer"):
        np.testing.assert_array_equal(getattr(back, name), getattr(v, name))
    assert v.hover_rpm / 60.0 == pytest.approx(111.76, abs=0.01)


def test_hover_trims_at_expected_rpm():
    v = default_vehicle()
    res = simulate("hover", duration_s=2.0, **QUIET)
    expected = np.sqrt(v.mass_kg * 9.81 / v.n_rotors / v.thrust_curve_rpm[0])
    np.testing.assert_allclose(res.flight.motors.rpm, expected, rtol=1e-9)
    np.testing.assert_allclose(res.flight.imu.accel_b_m_s2, [[0.0, 0.0, 9.81]] * len(res.flight.imu), atol=1e-9)


def test_thrust_scale_moves_the_trim():
    v = default_vehicle()
    res = simulate("hover", duration_s=8.0, effects={"thrust_scale": {"scale": 0.9}}, **QUIET)
    late = res.flight.motors.rpm[res.flight.motors.t_s > 7.0]
    np.testing.assert_allclose(late, v.hover_rpm / np.sqrt(0.9), rtol=1e-3)
    _, f_b, rpm = at_odometry(res)
    np.testing.assert_allclose(f_b[:, 2], 0.9 * nominal_thrust_accel(v, rpm), rtol=1e-9)


def test_figure8_tracks_reference(fig8):
    f = fig8.flight
    ref = f.reference
    pos = np.column_stack([np.interp(ref.t_s, f.odometry.t_s, f.odometry.pos_w_m[:, k]) for k in range(3)])
    assert np.abs(pos - ref.pos_w_m).max() < 0.03
    assert np.linalg.norm(ref.vel_w_m_s, axis=1).max() > 2.0  # it did fly


def test_integration_matches_recorded_accelerations(fig8):
    s = fig8.states
    n = np.arange(0, len(s.t_s) - 1, 2)  # inside a control period, where the command is constant
    dv = s.vel_w_m_s[n + 1] - s.vel_w_m_s[n] - H / 2 * (s.accel_w_m_s2[n] + s.accel_w_m_s2[n + 1])
    dw = s.rate_b_rad_s[n + 1] - s.rate_b_rad_s[n] - H / 2 * (s.ang_accel_b_rad_s2[n] + s.ang_accel_b_rad_s2[n + 1])
    assert np.abs(dv).max() < 1e-8 and np.abs(dw).max() < 1e-8


def test_specific_force_equals_odometry_acceleration(fig8):
    """R f_imu + g averaged between odometry samples = central difference of odometry velocity."""
    f = fig8.flight
    imu, od = f.imu, f.odometry
    f_w = rot.rotate(rot.slerp(imu.t_s, od.t_s, od.q_wb), imu.accel_b_m_s2) + G
    cum = np.vstack([np.zeros(3), np.cumsum(0.5 * H * (f_w[1:] + f_w[:-1]), axis=0)])
    i = np.searchsorted(imu.t_s, od.t_s)
    dt = od.t_s[2:] - od.t_s[:-2]
    a_imu = (cum[i[2:]] - cum[i[:-2]]) / dt[:, None]
    a_odom = (od.vel_w_m_s[2:] - od.vel_w_m_s[:-2]) / dt[:, None]
    assert np.abs(a_odom).max() > 2.0
    np.testing.assert_allclose(a_imu, a_odom, atol=2e-3)
    # and the gyro reads the body rate
    np.testing.assert_allclose(imu.gyro_b_rad_s[i], od.rate_b_rad_s, atol=1e-12)


def test_nominal_model_is_exact_without_effects(fig8):
    _, f_b, rpm = at_odometry(fig8)
    expected = np.zeros_like(f_b)
    expected[:, 2] = nominal_thrust_accel(fig8.vehicle, rpm)
    np.testing.assert_allclose(f_b, expected, atol=1e-9)


def test_linear_drag_residual():
    d = np.array([0.4, 0.4, 0.1])
    res = simulate("figure8", duration_s=12.0, seed=1, effects={"linear_drag": {"d": d.tolist()}}, **QUIET)
    _, f_b, rpm = at_odometry(res)
    od = res.flight.odometry
    resid_b = f_b - np.outer(nominal_thrust_accel(res.vehicle, rpm), [0, 0, 1])
    resid_w = rot.rotate(od.q_wb, resid_b)  # true minus nominal acceleration, world
    expected_w = -rot.rotate(od.q_wb, d * body_velocity(od))  # -R diag(d) R^T v
    assert np.abs(expected_w).max() > 0.5
    np.testing.assert_allclose(resid_w, expected_w, atol=1e-9)
    # recoverable from noisy data by least squares on each body axis
    noisy = simulate("figure8", duration_s=12.0, seed=1, effects={"linear_drag": {"d": d.tolist()}})
    f, od = noisy.flight, noisy.flight.odometry
    vel = np.column_stack([np.interp(f.imu.t_s, od.t_s, od.vel_w_m_s[:, k]) for k in range(3)])
    vb = rot.rotate_inverse(rot.slerp(f.imu.t_s, od.t_s, od.q_wb), vel)
    thrust = nominal_thrust_accel(noisy.vehicle, f.motors.rpm)  # commanded RPM, as a user would
    resid_b = f.imu.accel_b_m_s2 - np.outer(thrust, [0, 0, 1])
    fit = [-np.dot(vb[:, k], resid_b[:, k]) / np.dot(vb[:, k], vb[:, k]) for k in range(2)]
    np.testing.assert_allclose(fit, d[:2], rtol=0.05)


def test_quadratic_drag_residual():
    c = np.array([0.03, 0.04, 0.05])
    res = simulate("fast_figure8", duration_s=16.0, effects={"quadratic_drag": {"c": c.tolist()}}, **QUIET)
    _, f_b, rpm = at_odometry(res)
    vb = body_velocity(res.flight.odometry)
    assert np.abs(vb).max() > 5.0  # fast enough that quadratic and linear differ
    resid_b = f_b - np.outer(nominal_thrust_accel(res.vehicle, rpm), [0, 0, 1])
    np.testing.assert_allclose(resid_b, -c * np.abs(vb) * vb, atol=1e-9)


def test_force_bias_is_a_world_acceleration():
    bias = np.array([0.5, -0.3, 0.2])
    res = simulate("yaw_steps", duration_s=8.0, effects={"force_bias": {"accel": bias.tolist()}}, **QUIET)
    i, f_b, rpm = at_odometry(res)
    resid_b = f_b - np.outer(nominal_thrust_accel(res.vehicle, rpm), [0, 0, 1])
    np.testing.assert_allclose(rot.rotate(res.flight.odometry.q_wb, resid_b), np.tile(bias, (len(i), 1)), atol=1e-9)


def test_motor_lag_replaces_time_constant():
    tau = 0.04
    res = simulate("yaw_steps", duration_s=8.0, effects={"motor_lag": {"tau": tau}}, **QUIET)
    assert res.vehicle.time_constant_s == 0.0 and res.truth["true_vehicle"]["motor_tau_s"] == tau
    cmd, true = res.flight.motors.rpm, res.flight.streams["motors_true"].rpm
    assert res.flight.motors.attrs["rpm_source"] == "commanded"
    assert res.flight.streams["motors_true"].attrs["rpm_source"] == "measured"
    k = np.exp(-H / tau)
    np.testing.assert_allclose(true[1:], cmd[:-1] + (true[:-1] - cmd[:-1]) * k, rtol=1e-12)
    assert np.abs(true - cmd).max() > 50.0


def _angular_residual(res, inertia, rotor_inertia=0.0):
    """I alpha - (tau_rotors - I_r dW_r/dt e3 - w x (I w + I_r W_r e3)) from gyro and true rotor speeds."""
    imu, v = res.flight.imu, res.vehicle
    rpm = res.flight.streams["motors_true"].rpm
    c = np.arange(1, len(imu) - 1, 2)  # centred differences inside one control period (1 kHz)
    gyro = imu.gyro_b_rad_s
    w, alpha = gyro[c], (gyro[c + 1] - gyro[c - 1]) / (2 * H)
    w_r = rpm @ v.rotor_dir * RAD_S_PER_RPM
    w_r_dot = (w_r[c + 1] - w_r[c - 1]) / (2 * H)
    _, tau = v.wrench(rpm[c])
    h = w @ inertia.T
    h[:, 2] += rotor_inertia * w_r[c]
    model = tau - np.cross(w, h)
    model[:, 2] -= rotor_inertia * w_r_dot
    sizes = {"spin_up": rotor_inertia * np.abs(w_r_dot).max(),
             "gyroscopic": rotor_inertia * np.abs(w_r[c, None] * w[:, :2]).max()}
    return alpha @ inertia.T - model, sizes


@pytest.mark.parametrize("scenario, term", [("yaw_steps", "spin_up"), ("figure8", "gyroscopic")])
def test_rotor_inertia_and_torque_bias_follow_thesis_5_4(scenario, term):
    ir, bias = 5e-5, np.array([0.01, -0.005, 0.002])
    effects = {"motor_lag": {"tau": 0.03}, "rotor_inertia": {"inertia": ir}, "torque_bias": {"torque": bias.tolist()}}
    res = simulate(scenario, duration_s=8.0, effects=effects, **QUIET)
    inertia = res.vehicle.inertia_kg_m2
    resid, sizes = _angular_residual(res, inertia, ir)
    assert sizes[term] > 5e-4  # the rotor term is large next to the tolerance below
    np.testing.assert_allclose(resid, np.tile(bias, (len(resid), 1)), atol=2e-5)
    resid_no_ir, _ = _angular_residual(res, inertia, 0.0)
    assert np.abs(resid_no_ir - bias).max() > 5e-4


def test_rotor_inertia_needs_motor_lag():
    with pytest.raises(ValueError, match="motor lag"):
        simulate("hover", duration_s=1.0, effects={"rotor_inertia": {"inertia": 5e-5}})


def test_inertia_error_scales_the_true_inertia():
    scale = np.array([1.3, 0.8, 1.5])
    res = simulate("yaw_sweep", duration_s=8.0, effects={"inertia_error": {"scale": scale.tolist()}}, **QUIET)
    true_inertia = np.diag(scale) @ res.vehicle.inertia_kg_m2
    resid, _ = _angular_residual(res, true_inertia)
    np.testing.assert_allclose(resid, 0.0, atol=5e-5)
    resid_nominal, _ = _angular_residual(res, res.vehicle.inertia_kg_m2)
    assert np.abs(resid_nominal).max() > 1e-3


def test_imu_offset_shows_only_in_the_accelerometer():
    r = np.array([0.03, -0.02, 0.05])
    base = simulate("yaw_sweep", duration_s=6.0, seed=3)
    off = simulate("yaw_sweep", duration_s=6.0, seed=3, effects={"imu_offset": {"position": r.tolist()}})
    for name in ("motors", "odometry", "reference"):
        for k, a in base.flight.streams[name].arrays().items():
            np.testing.assert_array_equal(a, off.flight.streams[name].arrays()[k])
    np.testing.assert_array_equal(base.flight.imu.gyro_b_rad_s, off.flight.imu.gyro_b_rad_s)
    s = base.states
    lever = np.cross(s.ang_accel_b_rad_s2, r) + np.cross(s.rate_b_rad_s, np.cross(s.rate_b_rad_s, r))
    diff = off.flight.imu.accel_b_m_s2 - base.flight.imu.accel_b_m_s2
    assert np.abs(lever).max() > 0.05
    np.testing.assert_allclose(diff, lever, atol=1e-9)


def test_time_offset_delays_odometry_stamps():
    delay = 0.03
    base = simulate("figure8", duration_s=8.0, **QUIET)
    late = simulate("figure8", duration_s=8.0, effects={"time_offset": {"delay": delay}}, **QUIET)
    np.testing.assert_array_equal(base.flight.imu.accel_b_m_s2, late.flight.imu.accel_b_m_s2)
    ob, ol = base.flight.odometry, late.flight.odometry
    assert ol.t_s[0] == pytest.approx(delay)
    j = np.searchsorted(ob.t_s, ol.t_s - delay - 1e-9)
    np.testing.assert_allclose(ol.pos_w_m, ob.pos_w_m[j], atol=1e-12)
    np.testing.assert_allclose(ol.q_wb, ob.q_wb[j], atol=1e-12)
    # a stamp-for-stamp comparison sees the delay
    k = np.searchsorted(ob.t_s, ol.t_s[:-5])
    assert np.abs(ob.pos_w_m[k] - ol.pos_w_m[:-5]).max() > 0.05


def test_turbulence_is_coloured_zero_mean_noise():
    turb = {"accel_std_m_s2": 0.5, "ang_accel_std_rad_s2": 2.0, "tau_s": 0.3}
    res = simulate("hover", duration_s=20.0, turbulence=turb, seed=2, **QUIET)
    d = res.states.disturbance
    np.testing.assert_allclose(d.std(axis=0), [0.5] * 3 + [2.0] * 3, rtol=0.35)
    lag = int(0.3 / H)
    x = d[:, 0] - d[:, 0].mean()
    rho = np.dot(x[:-lag], x[lag:]) / np.dot(x, x)
    assert 0.15 < rho < 0.6  # exp(-1) for an OU process of correlation time 0.3 s
    i, f_b, rpm = at_odometry(res)
    resid_b = f_b - np.outer(nominal_thrust_accel(res.vehicle, rpm), [0, 0, 1])
    np.testing.assert_allclose(rot.rotate(res.flight.odometry.q_wb, resid_b), d[i, :3], atol=1e-9)
    assert res.truth["turbulence"] == turb and res.truth["effects"] == {}


def test_deterministic_for_a_seed():
    a = simulate("hover", duration_s=2.0, seed=7, turbulence={"accel_std_m_s2": 0.3})
    b = simulate("hover", duration_s=2.0, seed=7, turbulence={"accel_std_m_s2": 0.3})
    c = simulate("hover", duration_s=2.0, seed=8, turbulence={"accel_std_m_s2": 0.3})
    for name in a.flight.streams:
        for k, x in a.flight.streams[name].arrays().items():
            np.testing.assert_array_equal(x, b.flight.streams[name].arrays()[k])
    assert json.dumps(a.truth) == json.dumps(b.truth)
    assert not np.array_equal(a.flight.imu.accel_b_m_s2, c.flight.imu.accel_b_m_s2)


def _peak_ratio(x, fs, f_target, f, p):
    band = np.abs(f - f_target) < 1.5
    return p[band].max() / np.median(p)


def test_vibration_peaks_at_rotor_harmonics():
    res = simulate("hover", duration_s=4.0, seed=0)
    f0 = res.flight.motors.rpm.mean() / 60.0
    f, p = welch(res.flight.imu.accel_b_m_s2[:, 0], fs=2000.0, nperseg=4096)
    for k in range(1, 7):
        assert _peak_ratio(None, 2000.0, k * f0, f, p) > 1e3, k
    assert _peak_ratio(None, 2000.0, 1.5 * f0, f, p) < 10.0  # nothing between harmonics
    a = res.flight.imu.accel_b_m_s2
    assert 10.0 < np.ptp(a[:, 0]) < 40.0  # order of 2 g peak to peak at hover (thesis Fig. A.2)
    assert 0.05 < res.flight.imu.gyro_b_rad_s.std(axis=0).max() < 0.5


def test_vibration_folds_above_nyquist():
    fs = 500.0
    res = simulate("hover", duration_s=8.0, seed=0, imu_rate_hz=fs)
    f0 = res.flight.motors.rpm.mean() / 60.0
    f, p = welch(res.flight.imu.accel_b_m_s2[:, 1], fs=fs, nperseg=2048)
    for k in range(3, 7):  # 335 .. 670 Hz, all above the 250 Hz Nyquist
        folded = abs(k * f0 - round(k * f0 / fs) * fs)
        assert _peak_ratio(None, fs, folded, f, p) > 1e3, (k, folded)


def test_flight_streams_meta_and_truth(fig8):
    f = fig8.flight
    assert set(f.streams) == {"imu", "motors", "odometry", "reference", "motors_true"}
    assert f.imu.rate_hz == pytest.approx(2000.0) and f.odometry.rate_hz == pytest.approx(100.0)
    assert f.meta.clock == "simulated time since boot" and f.meta.t0_ns > 1_000_000_000
    assert "effects" not in f.meta.params  # hidden effects stay out of the log
    assert fig8.vehicle.effects == {} and fig8.vehicle.gyro_scale is not None
    truth = json.loads(json.dumps(fig8.truth, allow_nan=False))
    assert truth["scenario"] == "figure8" and truth["vibration"]["harmonics"] == 6
    assert set(SCENARIOS) == {"hover", "figure8", "fast_figure8", "yaw_steps", "yaw_sweep", "dash"}


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown scenario"):
        simulate("loop")
    with pytest.raises(ValueError, match="unknown effect"):
        simulate("hover", effects={"wind": {}})
    with pytest.raises(ValueError):
        simulate("hover", effects={"linear_drag": {"d": [0.1, 0.2]}})
    with pytest.raises(ValueError, match="divide"):
        simulate("hover", control_rate_hz=300.0)
    with pytest.raises(ValueError, match="turbulence"):
        simulate("hover", turbulence={"std": 1.0})


def test_save_flight_round_trips(tmp_path, fig8):
    from qlog.io.store import load_flight
    from qlog.vehicle import load_vehicle
    written = fig8.save(tmp_path / "out", format="flight")
    assert [p.name for p in written] == ["flight.qlog", "vehicle.toml", "truth.json"]
    back = load_flight(tmp_path / "out" / "flight.qlog")
    np.testing.assert_array_equal(back.imu.accel_b_m_s2, fig8.flight.imu.accel_b_m_s2)
    assert back.streams["motors_true"].attrs["rpm_source"] == "measured"
    v = load_vehicle(tmp_path / "out" / "vehicle.toml")
    assert v.mass_kg == fig8.vehicle.mass_kg and v.effects == {}
    truth = json.loads((tmp_path / "out" / "truth.json").read_text())
    assert truth["seed"] == 1 and truth["log"]["format"] == "flight"
    with pytest.raises(ValueError):
        fig8.save(tmp_path / "x", format="csv")


def test_save_sdlog(tmp_path):
    import qlog

    res = simulate("hover", duration_s=2.0, seed=0)
    written = res.save(tmp_path, format="sdlog")
    assert written[0].name == "flight.bin" and written[0].stat().st_size > 0
    back = qlog.load(written[0], vehicle=written[1])
    scale = res.vehicle.accel_scale
    np.testing.assert_allclose(back.imu.accel_b_m_s2, res.flight.imu.accel_b_m_s2, atol=scale)
    np.testing.assert_allclose(back.motors.rpm, res.flight.motors.rpm, atol=1.0)


def test_save_sdlog_needs_the_imu_scales(tmp_path, fig8):
    from dataclasses import replace
    res = replace(fig8, vehicle=replace(fig8.vehicle, gyro_scale=None))
    with pytest.raises(ValueError, match="gyro_scale"):
        res.save(tmp_path, format="sdlog")
    assert not (tmp_path / "flight.bin").exists()
