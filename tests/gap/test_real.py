"""qlog gap on a real third-party log: PX4 on a Pixhawk (FMUv3), UAVCAN ESC RPM telemetry.

What the log allows: ESC RPM at 3.3 Hz (measured, so no command lag), IMU and local position
at 9.6 Hz. The channels are cut off at 1 Hz. The vehicle file is a guess (1.5 kg, hover at
the median RPM, 0.25 m X frame). What qlog gap finds there (asserted below): no catalog
effect passes the acceptance rule; motor_lag does not apply to measured speeds; the
vertical residual tracks the thrust level (the guessed thrust curve, not a catalog effect).
"""

import math

import numpy as np

import qlog
from qlog.gap import run_gap
from qlog.vehicle import vehicle_from_dict


def guessed_vehicle(rpm: np.ndarray, mass: float = 1.5):
    a = mass * 9.81 / (4 * float(np.median(rpm)) ** 2)
    return vehicle_from_dict({
        "vehicle": {"name": "fmuv3_guess", "mass": mass, "inertia": [0.02, 0.02, 0.04]},
        "rotors": {"positions": [[0.18, -0.18, 0], [-0.18, 0.18, 0], [0.18, 0.18, 0], [-0.18, -0.18, 0]],
                   "directions": [1, 1, -1, -1], "thrust_curve": [a, 0.0, 0.0], "torque_coefficient": 0.016}})


def test_px4_escrpm_flight(real):
    flight = qlog.load(real("ulog/px4_fmuv3_quad_flight_escrpm_esc_status_log.ulg"))
    rep = run_gap(flight, guessed_vehicle(flight.motors.rpm))
    d = rep.to_dict()
    assert d["effects"] == []
    assert d["used"]["rotor_speeds"].startswith("measured")
    assert d["used"]["notch"]["applied"] is False
    assert math.isclose(d["used"]["fc_hz"]["translational"], 0.3 * flight.motors.rate_hz, rel_tol=1e-6)
    assert "motor_lag" in d["not_identifiable"] and "measured" in d["not_identifiable_why"]["motor_lag"]
    for ch in ("translational", "rotational"):
        assert math.isfinite(d["gap"][ch]["before"]) and d["gap"][ch]["after"] == d["gap"][ch]["before"]
    top = d["localisation"]["translational"]["correlations"][0]
    assert top["axis"] == "z" and top["quantity"] == "thrust_level" and abs(top["pearson"]) > 0.5
    assert d["runtime_s"] < 20
