import tomllib

import numpy as np
import pytest

from qlog.errors import VehicleError
from qlog.vehicle import load_vehicle, vehicle_from_dict

GOOD = """
[vehicle]
name = "example"
mass = 1.10
inertia = [0.0105, 0.0110, 0.0190]
[rotors]
positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]
directions = [1, 1, -1, -1]
thrust_curve = [6.0e-8, 0.0, 0.0]
torque_coefficient = 0.016
time_constant = 0.0
[imu]
gyro_scale = 1.0652644e-3
accel_scale = 4.7884e-3
"""


def write(tmp_path, text):
    p = tmp_path / "vehicle.toml"
    p.write_text(text)
    return p


def test_load_and_mixer(tmp_path):
    v = load_vehicle(write(tmp_path, GOOD))
    assert v.n_rotors == 4 and v.gyro_scale == pytest.approx(1.0652644e-3)
    rpm = np.full((1, 4), 7000.0)
    thrust, torque = v.wrench(rpm)
    assert thrust[0] == pytest.approx(4 * 6e-8 * 7000**2)
    np.testing.assert_allclose(torque, 0.0, atol=1e-12)  # symmetric hover: no torque
    # speeding up the CCW rotors (dir +1) yaws the body clockwise (negative z torque): thesis (2.8)
    rpm2 = np.array([[7100.0, 7100.0, 7000.0, 7000.0]])
    assert v.wrench(rpm2)[1][0, 2] < 0
    # front-right rotor (x>0, y<0) faster: positive pitch-down? p x f e3 = (y f, -x f, 0)
    t = v.wrench(np.array([[7100.0, 7000, 7000, 7000]]))[1][0]
    f = 6e-8 * (7100**2 - 7000**2)
    np.testing.assert_allclose(t[:2], [-0.12 * f, -0.12 * f], rtol=1e-9)
    assert v.rpm_for_force(v.rotor_force_n(6543.0)) == pytest.approx(6543.0)


def test_hexa_and_full_inertia(tmp_path):
    ang = np.arange(6) * np.pi / 3
    pos = [[float(0.2 * np.cos(a)), float(0.2 * np.sin(a)), 0.0] for a in ang]
    text = GOOD.replace("inertia = [0.0105, 0.0110, 0.0190]",
                        "inertia = [[0.02, 0.001, 0], [0.001, 0.02, 0], [0, 0, 0.04]]")
    text = text.replace("positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]",
                        f"positions = {pos}").replace("directions = [1, 1, -1, -1]",
                                                      "directions = [1, -1, 1, -1, 1, -1]")
    v = load_vehicle(write(tmp_path, text))
    assert v.mixer.shape == (4, 6) and v.inertia_kg_m2[0, 1] == 0.001


def test_round_trip_toml(tmp_path):
    v = load_vehicle(write(tmp_path, GOOD + "\n[effects.linear_drag]\nd = [0.4, 0.4, 0.1]\n"))
    v2 = vehicle_from_dict(tomllib.loads(v.to_toml()))
    np.testing.assert_array_equal(v2.rotor_pos_b_m, v.rotor_pos_b_m)
    assert v2.effects == {"linear_drag": {"d": [0.4, 0.4, 0.1]}}


@pytest.mark.parametrize("old,new,msg", [
    ("mass = 1.10", "", r"missing key \[vehicle\] mass"),
    ("mass = 1.10", "mass = -1", "mass must be > 0"),
    ("mass = 1.10", 'mass = "heavy"', "mass must be a finite number"),
    ("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [1, 2]", "inertia must be"),
    ("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [0.01, -0.01, 0.02]", "positive definite"),
    ("directions = [1, 1, -1, -1]", "directions = [1, 1, -1]", r"directions must be 4 values"),
    ("directions = [1, 1, -1, -1]", "directions = [1, 1, -1, 2]", "each be \\+1 or -1"),
    ("thrust_curve = [6.0e-8, 0.0, 0.0]", "thrust_curve = [-6.0e-8, 0.0, 0.0]", "rising with RPM"),
    ("torque_coefficient = 0.016", "torque_coefficient = -0.016", "torque_coefficient must be >= 0"),
    ("time_constant = 0.0", "time_constant = -0.1", "time_constant must be >= 0"),
    ("positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]",
     "positions = [[0.12,-0.12],[0.1,0.1]]", r"\[rotors\] positions must be"),
    ("gyro_scale = 1.0652644e-3", "gyro_scale = 0", r"\[imu\] gyro_scale must be > 0"),
])
def test_bad_vehicle_names_key(tmp_path, old, new, msg):
    text = GOOD.replace(old, new)
    with pytest.raises(VehicleError, match=msg) as e:
        load_vehicle(write(tmp_path, text))
    assert "vehicle.toml" in str(e.value) and "\n" not in str(e.value)


def test_bad_effects_and_toml(tmp_path):
    with pytest.raises(VehicleError, match=r"\[effects.linear_drag\] linear_drag.d must have 3"):
        load_vehicle(write(tmp_path, GOOD + "\n[effects.linear_drag]\nd = [0.4]\n"))
    with pytest.raises(VehicleError, match="unknown effect"):
        load_vehicle(write(tmp_path, GOOD + "\n[effects.warp_drive]\nx = 1\n"))
    with pytest.raises(VehicleError, match="must be >= 0"):
        load_vehicle(write(tmp_path, GOOD + "\n[effects.motor_lag]\ntau = -0.01\n"))
    with pytest.raises(VehicleError, match="not valid TOML"):
        load_vehicle(write(tmp_path, "[vehicle\nmass=1"))
    with pytest.raises(VehicleError, match="cannot read"):
        load_vehicle(tmp_path / "missing.toml")
