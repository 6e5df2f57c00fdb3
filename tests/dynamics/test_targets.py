import dataclasses

import numpy as np
import pytest

from qlog import rotations as rot
from qlog.dynamics import nominal_accel_w
from qlog.dynamics.targets import accel_targets, angular_targets, build_targets
from qlog.errors import MissingDataError
from qlog.flight import Thrust
from qlog.models import FeatureSpec
from qlog.signal.smoothing import savgol_derivative
from qlog.sim import simulate
from qlog.timebase import resample

DRAG = {"quadratic_drag": {"c": [0.05, 0.05, 0.02]}}


@pytest.fixture(scope="module")
def fast():
    return simulate("fast_figure8", effects=DRAG, seed=0, imu_rate_hz=1000, duration_s=20)


def _true_disturbance_w(res, t_s):
    """a_true - (u z + g) from the simulator's true states and rotor speeds, smoothed like the target."""
    s = res.states
    d = s.accel_w_m_s2 - nominal_accel_w(res.vehicle, s.q_wb, s.rotor_rpm)
    return resample(s.t_s, savgol_derivative(s.t_s, d, 0.25, 3, deriv=0), t_s, outside="hold")


def test_velocity_target_recovers_the_injected_drag(fast):
    T = accel_targets(fast.flight, fast.vehicle)
    assert T.kind == "accel" and T.frame == "world" and T.unit == "m/s^2"
    assert T.y.shape == (T.n, 3) and T.n > 1800
    truth = _true_disturbance_w(fast, T.t_s)
    err = np.sqrt(np.mean((T.y - truth) ** 2, axis=0))
    assert np.sqrt(np.mean(truth[:, 0] ** 2)) > 0.8  # the drag is there to be found
    assert np.all(err < 0.1), err
    assert np.allclose(T.y, T.measured - T.nominal)
    assert "Savitzky-Golay" in T.method["derivative_detail"] and T.method["thrust"].startswith("rotors")
    assert T.correlation_s == pytest.approx(0.25, abs=0.011)
    assert set(T.inputs) >= {"pos_w_m", "vel_w_m_s", "vel_b_m_s", "q_wb", "yaw_rad", "uz_w_m_s2", "rpm"}
    X = T.features(FeatureSpec(("v", "yaw", "uz", "rpm", "const")))
    assert X.shape == (T.n, 3 + 2 + 3 + 4 + 1) and np.all(np.isfinite(X))


def test_specific_force_target_agrees_with_velocity_target(fast):
    Tv = accel_targets(fast.flight, fast.vehicle, source="velocity")
    Ts = accel_targets(fast.flight, fast.vehicle, source="specific_force", rate_hz=100.0)
    assert "notch" in Ts.method and Ts.method["source"] == "specific_force"
    truth = _true_disturbance_w(fast, Ts.t_s)
    err = np.sqrt(np.mean((Ts.y - truth) ** 2, axis=0))
    assert np.all(err < 0.1), err
    common = np.intersect1d(np.round(Tv.t_s, 6), np.round(Ts.t_s, 6))
    iv = np.searchsorted(np.round(Tv.t_s, 6), common)
    i_s = np.searchsorted(np.round(Ts.t_s, 6), common)
    assert np.sqrt(np.mean((Tv.y[iv] - Ts.y[i_s]) ** 2)) < 0.12


def test_body_frame_is_the_rotated_world_target(fast):
    Tw = accel_targets(fast.flight, fast.vehicle)
    Tb = accel_targets(fast.flight, fast.vehicle, frame="body")
    assert Tb.frame == "body"
    assert np.allclose(Tb.y, rot.rotate_inverse(Tw.inputs["q_wb"], Tw.y), atol=1e-9)


def test_difference_is_thesis_4_64_literally(fast):
    T = accel_targets(fast.flight, fast.vehicle, derivative="difference", in_air=False)
    od = fast.flight.odometry
    k = 500
    i = np.searchsorted(od.t_s, T.t_s[k])
    dv = (od.vel_w_m_s[i + 1] - od.vel_w_m_s[i]) / (od.t_s[i + 1] - od.t_s[i])
    assert np.allclose(T.measured[k], dv)
    assert np.allclose(T.y[k], dv - T.nominal[k])
    # one-step differences amplify the velocity noise (thesis 6.8): far noisier than the smoothed target
    Ts = accel_targets(fast.flight, fast.vehicle)
    assert np.std(np.diff(T.y[:, 0])) > 5 * np.std(np.diff(Ts.y[:, 0]))


def test_rts_derivative_tracks_truth(fast):
    T = accel_targets(fast.flight, fast.vehicle, derivative="rts")
    assert T.method["derivative"] == "rts" and "RTS" in T.method["derivative_detail"]
    truth = _true_disturbance_w(fast, T.t_s)
    assert np.all(np.sqrt(np.mean((T.y - truth) ** 2, axis=0)) < 0.25)


def test_thrust_norm_with_estimated_hover_thrust(fast):
    f = fast.flight
    u = fast.vehicle.rotor_force_n(f.motors.rpm).sum(axis=1) / fast.vehicle.mass_kg
    k_true = 20.0  # thrust_norm 1 = 20 m/s^2: hover at 9.81 / 20 = 0.49
    g = f.with_streams(motors=None, motors_true=None, thrust=Thrust(f.motors.t_s, thrust_norm=u / k_true))
    T = accel_targets(g, None)
    assert T.method["thrust"].startswith("thrust.thrust_norm * k")
    assert T.method["hover_thrust"] == pytest.approx(9.81 / k_true, rel=0.01)
    ref = accel_targets(f, fast.vehicle)
    assert np.sqrt(np.mean((T.y - ref.y) ** 2)) < 0.05
    given = accel_targets(g, None, hover_thrust=9.81 / k_true)
    assert np.allclose(given.y, ref.y, atol=1e-6)


def test_segments_select_in_air_samples(fast):
    f = fast.flight.with_meta(segments=((5.0, 15.0),))
    T = accel_targets(f, fast.vehicle)
    assert T.t_s[0] >= 7.0 - 1e-9 and T.t_s[-1] <= 13.0 + 1e-9  # trimmed 2 s at each end
    assert "in-air segments" in T.method["samples"]
    assert accel_targets(f, fast.vehicle, in_air=False).n > 1.5 * T.n


def test_angular_target_recovers_torque_bias():
    tau = np.array([0.01, -0.008, 0.004])
    res = simulate("hover", effects={"torque_bias": {"torque": tau.tolist()}}, seed=1, imu_rate_hz=1000,
                   duration_s=8)
    T = angular_targets(res.flight, res.vehicle)
    assert T.kind == "angular" and T.frame == "body" and T.unit == "rad/s^2"
    expect = tau / np.diag(res.vehicle.inertia_kg_m2)
    assert np.allclose(T.y.mean(axis=0), expect, rtol=0.03, atol=0.01)
    assert "notch" in T.method["notch"] or "low-pass" in T.method["notch"]
    assert T.observer is not None and T.observer.state.shape == (T.observer.t_s.size, 3)
    assert build_targets(res.flight, res.vehicle, "angular").n == T.n


def test_missing_streams_say_what_is_needed(fast):
    no_odom = fast.flight.with_streams(odometry=None)
    with pytest.raises(MissingDataError, match="accel target") as e:
        accel_targets(no_odom, fast.vehicle, source="velocity")
    assert "odometry velocity" in str(e.value) and "imu(" in str(e.value)
    no_thrust = fast.flight.with_streams(motors=None, motors_true=None, reference=None)
    with pytest.raises(MissingDataError, match="thrust") as e:
        accel_targets(no_thrust, fast.vehicle)
    assert "odometry(pos_w_m, vel_w_m_s, q_wb, rate_b_rad_s)" in str(e.value)
    with pytest.raises(MissingDataError, match="rotor speeds"):
        angular_targets(fast.flight.with_streams(motors=None, motors_true=None), fast.vehicle)
    no_inputs = dataclasses.replace(accel_targets(fast.flight, fast.vehicle), inputs={})
    with pytest.raises(MissingDataError, match="input 'p'"):
        no_inputs.features(FeatureSpec(("p",)))
    with pytest.raises(ValueError, match="frame"):
        accel_targets(fast.flight, fast.vehicle, frame="ned")


def test_slow_velocity_switches_to_the_specific_force(fast):
    # GPS at 5 Hz (thesis 6.2): differentiating it loses the disturbance; the accelerometer keeps it
    gps = fast.flight.with_streams(odometry=fast.flight.odometry.take(slice(None, None, 20)))
    assert gps.odometry.rate_hz == pytest.approx(5.0)
    auto = accel_targets(gps, fast.vehicle)
    slow = accel_targets(gps, fast.vehicle, source="velocity")
    assert auto.method["source"] == "specific_force" and auto.observer.t_s.size == gps.odometry.t_s.size
    err_auto = np.sqrt(np.mean((auto.y - _true_disturbance_w(fast, auto.t_s)) ** 2))
    err_slow = np.sqrt(np.mean((slow.y - _true_disturbance_w(fast, slow.t_s)) ** 2))
    assert err_auto < 0.1 and err_slow > 1.5 * err_auto  # measured 0.008 vs 0.047 m/s^2
    assert auto.n > 10 * slow.n  # and 20x the samples (thesis 6.2: "1/20th the available data")
