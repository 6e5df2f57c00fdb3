import numpy as np
import pytest

from qlog import rotations as rot
from qlog.dynamics import (
    lag_rotor_rpm,
    nominal_accel_w,
    nominal_ang_accel_b,
    nominal_specific_force_b,
    rotor_forces_n,
    thrust_torque,
)
from qlog.sim import default_vehicle, simulate


def test_hover_balances_gravity():
    v = default_vehicle()
    rpm = np.full((5, 4), v.hover_rpm)
    a = nominal_accel_w(v, np.tile([1.0, 0, 0, 0], (5, 1)), rpm)
    assert np.allclose(a, 0.0, atol=1e-9)
    assert np.allclose(nominal_specific_force_b(v, rpm)[:, 2], 9.81)
    _, tau = thrust_torque(v, rpm)
    assert np.allclose(tau, 0.0, atol=1e-12)
    assert np.allclose(rotor_forces_n(v, rpm), v.mass_kg * 9.81 / 4)


def test_yaw_torque_sign_and_gyroscopic_term():
    v = default_vehicle()
    rpm = np.array([[6000.0, 6000.0, 5000.0, 5000.0]])  # CCW rotors faster: reaction torque is -z
    _, tau = thrust_torque(v, rpm)
    assert tau[0, 2] < 0 and abs(tau[0, 0]) < 1e-12
    w = np.array([[1.0, 2.0, 0.5]])
    hov = np.full((1, 4), v.hover_rpm)
    i = np.diag(v.inertia_kg_m2)
    expect = -np.cross(w[0], i * w[0]) / i
    assert np.allclose(nominal_ang_accel_b(v, w, hov)[0], expect)


def test_tilted_thrust_rotates_into_world():
    v = default_vehicle()
    q = rot.exp(np.array([[0.3, 0.0, 0.0]]))
    a = nominal_accel_w(v, q, np.full((1, 4), v.hover_rpm))
    assert a[0, 1] < -1.0 and a[0, 2] < 0


def test_lag_matches_simulator_rotor_speeds():
    v = default_vehicle()
    res = simulate("yaw_steps", effects={"motor_lag": {"tau": 0.03}}, duration_s=3.0, imu_rate_hz=1000,
                   vibration=False, noise=False)
    m = res.flight.motors
    r = lag_rotor_rpm(m.t_s, m.rpm, 0.03)
    assert np.allclose(r, res.flight.streams["motors_true"].rpm, rtol=1e-9, atol=1e-6)
    assert np.array_equal(lag_rotor_rpm(m.t_s, m.rpm, 0.0), m.rpm)
    tu = np.concatenate([m.t_s[:10], m.t_s[10:] + 1e-4])  # uneven stamps take the loop path
    assert lag_rotor_rpm(tu, m.rpm, 0.03).shape == m.rpm.shape
    with pytest.raises(ValueError):
        lag_rotor_rpm(m.t_s, m.rpm, -1.0)
    with pytest.raises(ValueError):
        rotor_forces_n(v, np.zeros((3, 5)))


def test_nominal_model_reproduces_noise_free_truth():
    res = simulate("figure8", duration_s=6.0, imu_rate_hz=1000, vibration=False, noise=False)
    s, v = res.states, res.vehicle
    a = nominal_accel_w(v, s.q_wb, s.rotor_rpm)
    assert np.allclose(a, s.accel_w_m_s2, atol=1e-9)
    al = nominal_ang_accel_b(v, s.rate_b_rad_s, s.rotor_rpm)
    assert np.allclose(al, s.ang_accel_b_rad_s2, atol=1e-8)
    f = nominal_specific_force_b(v, s.rotor_rpm)
    assert np.allclose(f, s.specific_force_b_m_s2, atol=1e-9)
