"""The nominal vehicle model evaluated on measured rotor speeds and states (thesis 2.6-2.9).

Every function is vectorised over time: rotor speeds ``rpm`` are (N, n) RPM, one row per
sample, quaternions ``q_wb`` (N, 4) Hamilton (w, x, y, z), body rates (N, 3) rad/s FLU.
The rotor speeds are the speeds the rotors actually turn at; a log of *commanded* RPM is
first passed through the vehicle's first-order lag with :func:`lag_rotor_rpm`.
"""

from __future__ import annotations

import numpy as np

from qlog import rotations as rot
from qlog.measure.rotors import lag_rotor_rpm
from qlog.units import GRAVITY_W_M_S2
from qlog.vehicle import Vehicle

__all__ = ["lag_rotor_rpm", "nominal_accel_w", "nominal_ang_accel_b", "nominal_specific_force_b",
           "rotor_forces_n", "thrust_torque"]


def _rpm2d(vehicle: Vehicle, rpm: np.ndarray) -> np.ndarray:
    r = np.asarray(rpm, dtype=float)
    if r.ndim != 2 or r.shape[1] != vehicle.n_rotors:
        raise ValueError(f"rpm must be (N, {vehicle.n_rotors}) for this vehicle, got shape {r.shape}")
    return r


def rotor_forces_n(vehicle: Vehicle, rpm: np.ndarray) -> np.ndarray:
    """Rotor thrusts f_i = a r^2 + b r + c, thesis (2.7).

    Parameters
    ----------
    vehicle : the nominal vehicle
    rpm : (N, n) rotor speeds, RPM

    Returns
    -------
    (N, n) N
    """
    return vehicle.rotor_force_n(_rpm2d(vehicle, rpm))


def thrust_torque(vehicle: Vehicle, rpm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collective thrust and body torque through the mixer, thesis (2.9).

    Parameters
    ----------
    vehicle : the nominal vehicle
    rpm : (N, n) rotor speeds, RPM

    Returns
    -------
    thrust_n : (N,) N along body +z
    torque_b_nm : (N, 3) N m, body FLU
    """
    w = rotor_forces_n(vehicle, rpm) @ vehicle.mixer.T
    return w[:, 0], w[:, 1:]


def nominal_specific_force_b(vehicle: Vehicle, rpm: np.ndarray) -> np.ndarray:
    """Specific force the accelerometer at the CG should read: (T/m) e3.

    Parameters
    ----------
    vehicle : the nominal vehicle
    rpm : (N, n) rotor speeds, RPM

    Returns
    -------
    (N, 3) m/s^2, body FLU
    """
    thrust, _ = thrust_torque(vehicle, rpm)
    out = np.zeros((thrust.size, 3))
    out[:, 2] = thrust / vehicle.mass_kg
    return out


def nominal_accel_w(vehicle: Vehicle, q_wb: np.ndarray, rpm: np.ndarray) -> np.ndarray:
    """World acceleration a = (T/m) R e3 + g, thesis (2.6).

    Parameters
    ----------
    vehicle : the nominal vehicle
    q_wb : (N, 4) attitude, body to world
    rpm : (N, n) rotor speeds, RPM

    Returns
    -------
    (N, 3) m/s^2, world ENU
    """
    return rot.rotate(np.asarray(q_wb, dtype=float), nominal_specific_force_b(vehicle, rpm)) + GRAVITY_W_M_S2


def nominal_ang_accel_b(vehicle: Vehicle, rate_b_rad_s: np.ndarray, rpm: np.ndarray) -> np.ndarray:
    """Angular acceleration I^-1 (tau - w x I w), thesis (2.6) with (2.70) inverted.

    Parameters
    ----------
    vehicle : the nominal vehicle
    rate_b_rad_s : (N, 3) body rates, rad/s FLU
    rpm : (N, n) rotor speeds, RPM

    Returns
    -------
    (N, 3) rad/s^2, body FLU
    """
    w = np.asarray(rate_b_rad_s, dtype=float)
    inertia = np.asarray(vehicle.inertia_kg_m2, dtype=float)
    _, tau = thrust_torque(vehicle, rpm)
    m = tau - np.cross(w, w @ inertia.T)
    return np.linalg.solve(inertia, m.T).T
