"""The simulator's outputs: SimResult (flight, nominal vehicle, truth) and the true states."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qlog.atomic import write_text_atomic
from qlog.flight import Flight
from qlog.jsonable import to_jsonable
from qlog.vehicle import Vehicle, vehicle_from_dict

SAVE_FORMATS = ("sdlog", "flight")


def default_vehicle() -> Vehicle:
    """The reference quadrotor: 1.10 kg, 0.24 m diagonal X frame, hover ~6690 RPM (~112 Hz)."""
    return vehicle_from_dict({
        "vehicle": {"name": "sim_quad", "mass": 1.10, "inertia": [0.0105, 0.0110, 0.0190]},
        "rotors": {"positions": [[0.12, -0.12, 0.0], [-0.12, 0.12, 0.0], [0.12, 0.12, 0.0], [-0.12, -0.12, 0.0]],
                   "directions": [1, 1, -1, -1], "thrust_curve": [6.0e-8, 0.0, 0.0],
                   "torque_coefficient": 0.016, "time_constant": 0.0},
        "imu": {"gyro_scale": 1.0652644e-3, "accel_scale": 4.7884e-3},
    }, source="qlog.sim.default_vehicle")


@dataclass(frozen=True)
class SimStates:
    """True states at every IMU sample (N,), just after any command update at that instant.

    pos_w_m, vel_w_m_s, accel_w_m_s2 : (N, 3) world ENU
    q_wb : (N, 4);  rate_b_rad_s, ang_accel_b_rad_s2 : (N, 3) body FLU
    specific_force_b_m_s2 : (N, 3) R^T (a - g) at the CG;  specific_force_imu_b_m_s2 : at the IMU
    rotor_rpm : (N, n) true rotor speeds;  rotor_rpm_cmd : (N, n) held commands
    disturbance : (N, 6) turbulence, world accel m/s^2 then body angular accel rad/s^2
    """

    t_s: np.ndarray
    pos_w_m: np.ndarray
    vel_w_m_s: np.ndarray
    accel_w_m_s2: np.ndarray
    q_wb: np.ndarray
    rate_b_rad_s: np.ndarray
    ang_accel_b_rad_s2: np.ndarray
    specific_force_b_m_s2: np.ndarray
    specific_force_imu_b_m_s2: np.ndarray
    rotor_rpm: np.ndarray
    rotor_rpm_cmd: np.ndarray
    disturbance: np.ndarray


@dataclass(frozen=True)
class SimResult:
    """A simulated flight with its known truth.

    Attributes
    ----------
    flight : Flight with streams imu, motors (commanded RPM), odometry, reference, motors_true
    vehicle : the NOMINAL vehicle (what a user's vehicle.toml would say)
    truth : JSON-able dict: scenario, seed, injected effects, turbulence, noise, vibration, true vehicle
    states : true states at the IMU samples
    """

    flight: Flight
    vehicle: Vehicle
    truth: Mapping[str, Any]
    states: SimStates

    def save(self, out_dir: str | Path, format: str = "sdlog") -> list[Path]:
        """Write ``vehicle.toml`` (nominal), ``truth.json`` and the log into ``out_dir``.

        format "sdlog" writes ``flight.bin`` (IMU and commanded RPM, the firmware SD log);
        "flight" writes ``flight.qlog`` (every stream). Returns the paths written.
        """
        if format not in SAVE_FORMATS:
            raise ValueError(f"format must be one of {', '.join(SAVE_FORMATS)}, got {format!r}")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        truth = dict(self.truth)
        if format == "flight":
            from qlog.io.store import save_flight
            log = Path(save_flight(self.flight, out / "flight.qlog"))
            truth["log"] = {"format": "flight", "file": log.name}
        else:
            from qlog.io.sdlog.reader import write_sdlog
            gyro_scale, accel_scale = self.vehicle.gyro_scale, self.vehicle.accel_scale
            if gyro_scale is None or accel_scale is None:
                raise ValueError("an SD log needs the vehicle's gyro_scale and accel_scale; save as 'flight'")
            log = out / "flight.bin"
            info = write_sdlog(log, self.flight.imu, self.flight.motors, gyro_scale,
                               accel_scale, t0_us=int(self.flight.meta.t0_ns) // 1000,
                               layout="packed", byteorder="little")
            truth["log"] = {"format": "sdlog", "file": log.name, "writer": info}
        vehicle_path = out / "vehicle.toml"
        _write_text(vehicle_path, self.vehicle.to_toml())
        truth_path = out / "truth.json"
        _write_text(truth_path, json.dumps(to_jsonable(truth), indent=1, allow_nan=False) + "\n")
        return [log, vehicle_path, truth_path]


def _write_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)


