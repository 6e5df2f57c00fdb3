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


def _swap(key_line: str, new: str) -> bytes:
    assert key_line in GOOD
    return GOOD.replace(key_line, new).encode()


HOSTILE = {
    "binary": (bytes(np.random.default_rng(7).integers(0, 256, 400, dtype=np.uint8)), "binary data|found byte"),
    "utf16": (GOOD.encode("utf-16"), "UTF-16"),
    "utf16be_no_bom": (GOOD.encode("utf-16-be"), "binary data"),
    "latin1": ('# Gewicht: 1,1 kg \xfc\n'.encode("latin-1") + GOOD.encode(), "found byte 0xfc"),
    "empty": (b"", r"missing key \[vehicle\] mass"),
    "vehicle_scalar": (GOOD.replace("[vehicle]\n", "vehicle = 5\n[vehicle_old]\n").encode(),
                       r"\[vehicle\] must be a table of keys, found a number 5"),
    "imu_scalar": (GOOD.replace("[imu]\n", "[imu_old]\n").replace("[vehicle]\n", "imu = 5\n[vehicle]\n").encode(),
                   r"\[imu\] must be a table of keys, found a number 5"),
    "rotors_string": (GOOD.replace("[rotors]\n", "[rotors_old]\n").replace("[vehicle]\n", 'rotors = "x"\n[vehicle]\n')
                      .encode(), r"\[rotors\] must be a table of keys, found a string 'x'"),
    "rotors_string_key_name": (GOOD.replace("[rotors]\n", "[rotors_old]\n")
                               .replace("[vehicle]\n", 'rotors = "positions"\n[vehicle]\n').encode(),
                               r"\[rotors\] must be a table"),
    "vehicle_list": (GOOD.replace("[vehicle]\n", "vehicle = [1, 2]\n[vehicle_old]\n").encode(),
                     r"\[vehicle\] must be a table of keys, found a list"),
    "effects_list": (("effects = [1]\n" + GOOD).encode(), r"\[effects\] must be a table of effect tables, found a list"),
    "effect_param_string": ((GOOD + '\n[effects.linear_drag]\nd = ["a", "b", "c"]\n').encode(),
                            r"\[effects.linear_drag\] d must be a number"),
    "name_number": (_swap('name = "example"', "name = 7"), r"\[vehicle\] name must be a string, found a number 7"),
    "mass_list": (_swap("mass = 1.10", "mass = [1.1]"), r"\[vehicle\] mass must be a finite number, found a list"),
    "mass_bool": (_swap("mass = 1.10", "mass = true"), r"mass must be a finite number, found a boolean True"),
    "mass_nan": (_swap("mass = 1.10", "mass = nan"), r"mass must be a finite number, found a number nan"),
    "mass_inf": (_swap("mass = 1.10", "mass = inf"), "mass must be a finite number"),
    "mass_negative": (_swap("mass = 1.10", "mass = -0.5"), r"mass must be > 0 kg, got -0.5"),
    "mass_date": (_swap("mass = 1.10", "mass = 1979-05-27"), "mass must be a finite number, found a date"),
    "inertia_string": (_swap("inertia = [0.0105, 0.0110, 0.0190]", 'inertia = "diag"'),
                       r"inertia must be 3 diagonal values .*found a string 'diag'"),
    "inertia_strings_in_list": (_swap("inertia = [0.0105, 0.0110, 0.0190]", 'inertia = ["1", "2", "3"]'),
                                r"inertia must be .*found a list \['1', '2', '3'\]"),
    "inertia_bools": (_swap("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [true, true, true]"),
                      r"inertia must be .*found a list \[True"),
    "inertia_nan": (_swap("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [0.01, nan, 0.02]"),
                    r"inertia must be finite numbers, found a list \[0.01, nan"),
    "inertia_table": (_swap("inertia = [0.0105, 0.0110, 0.0190]", "inertia = {x = 1}"),
                      r"inertia must be .*found a table"),
    "inertia_ragged": (_swap("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [[1, 0, 0], [0, 1], [0, 0, 1]]"),
                       r"inertia must be .*found a list \[\[1, 0, 0\], \[0, 1\]"),
    "inertia_asymmetric": (_swap("inertia = [0.0105, 0.0110, 0.0190]", "inertia = [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]"),
                           "inertia must be symmetric, found"),
    "zero_rotors": (_swap("positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]",
                          "positions = []"), r"positions must be a list of \[x, y, z\].*found a list \[\]"),
    "positions_scalar": (_swap("positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]",
                               "positions = 4"), r"positions must be .*found a number 4"),
    "positions_2d_points": (_swap("positions = [[0.12,-0.12,0.0],[-0.12,0.12,0.0],[0.12,0.12,0.0],[-0.12,-0.12,0.0]]",
                                  "positions = [[0.1, 0.1], [0.1, -0.1], [-0.1, 0.1], [-0.1, -0.1]]"),
                            r"positions must be .*\(shape \[4, 2\]\)"),
    "directions_too_many": (_swap("directions = [1, 1, -1, -1]", "directions = [1, 1, -1, -1, 1, -1]"),
                            r"directions must be 4 values of \+1 or -1 .*found a list \[1, 1, -1, -1, 1, -1\]"),
    "directions_strings": (_swap("directions = [1, 1, -1, -1]", 'directions = ["cw", "cw", "ccw", "ccw"]'),
                           r"directions must be 4 values .*found a list \['cw'"),
    "thrust_curve_short": (_swap("thrust_curve = [6.0e-8, 0.0, 0.0]", "thrust_curve = [6.0e-8]"),
                           r"thrust_curve must be \[a, b, c\].*\(shape \[1\]\)"),
    "thrust_curve_inf": (_swap("thrust_curve = [6.0e-8, 0.0, 0.0]", "thrust_curve = [inf, 0.0, 0.0]"),
                         "thrust_curve must be finite numbers"),
    "torque_string": (_swap("torque_coefficient = 0.016", 'torque_coefficient = "0.016"'),
                      r"torque_coefficient must be a finite number, found a string '0.016'"),
    "gyro_scale_list": (_swap("gyro_scale = 1.0652644e-3", "gyro_scale = [1e-3]"),
                        r"\[imu\] gyro_scale must be a finite number, found a list"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_vehicle_file_is_one_line_naming_file_and_key(tmp_path, name):
    data, msg = HOSTILE[name]
    p = tmp_path / f"{name}.toml"
    p.write_bytes(data)
    with pytest.raises(VehicleError, match=msg) as e:
        load_vehicle(p)
    text = str(e.value)
    assert text.startswith(str(p) + ": ") and "\n" not in text and len(text) < 400


def test_vehicle_path_that_is_not_a_regular_file(tmp_path):
    import os

    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)  # reading it would block forever: refused from stat alone
    with pytest.raises(VehicleError, match="found not a regular file"):
        load_vehicle(fifo)
    with pytest.raises(VehicleError, match="found a folder"):
        load_vehicle(tmp_path)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2 << 20))
    with pytest.raises(VehicleError, match="found 2097152 bytes"):
        load_vehicle(big)
    with pytest.raises(VehicleError, match="not a regular file"):
        load_vehicle("/dev/zero")


def test_vehicle_checks_effects_without_importing_the_catalog():
    """The vehicle reads the effects' parameters as data (schemas/effects.json), never qlog.effects."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import qlog

    root = str(Path(qlog.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = ("import sys; from qlog.vehicle import vehicle_from_dict; import tomllib; "
            f"vehicle_from_dict(tomllib.loads({GOOD + '[effects.linear_drag]' + chr(10) + 'd = [0.4, 0.4, 0.1]'!r})); "
            "print(sorted(m for m in sys.modules if m.startswith('qlog.effects')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "[]", out.stderr


def test_effect_catalog_is_built_on_the_vehicle_files_parameter_data():
    from qlog.effects import EFFECTS, ParamSpec
    from qlog.vehicle import effect_parameters

    data = effect_parameters()
    assert list(EFFECTS) == list(data)
    for name, spec in EFFECTS.items():
        assert spec.params == {p: ParamSpec(**d) for p, d in data[name].items()}
    assert EFFECTS["linear_drag"].params["d"] == ParamSpec(3, "1/s", nonnegative=True)
    assert EFFECTS["thrust_scale"].params["scale"] == ParamSpec(1, "1", positive=True)


def test_hover_rpm_uses_standard_gravity():
    from qlog.units import G0_M_S2

    v = vehicle_from_dict(tomllib.loads(GOOD))
    assert v.rotor_force_n(v.hover_rpm) == pytest.approx(v.mass_kg * G0_M_S2 / v.n_rotors, rel=1e-12)
