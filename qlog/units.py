"""The only home of unit-conversion constants."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

G0_M_S2 = 9.81
"""Standard gravity used by the conventions (world gravity is [0, 0, -G0_M_S2])."""

GRAVITY_W_M_S2 = np.array([0.0, 0.0, -G0_M_S2])
"""Gravity in the ENU world frame, m/s^2."""

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
RAD_S_PER_RPM = 1.0 / RPM_PER_RAD_S
US_PER_S = 1_000_000
NS_PER_S = 1_000_000_000
DEG_PER_RAD = 180.0 / math.pi


def rpm_to_rad_s(rpm: ArrayLike) -> np.ndarray:
    """Rotor speed RPM -> rad/s (array or scalar)."""
    return np.asarray(rpm, dtype=float) * RAD_S_PER_RPM


def rad_s_to_rpm(w: ArrayLike) -> np.ndarray:
    """Rotor speed rad/s -> RPM (array or scalar)."""
    return np.asarray(w, dtype=float) * RPM_PER_RAD_S


def rpm_to_hz(rpm: ArrayLike) -> np.ndarray:
    """Rotor speed RPM -> rotation frequency in Hz (array or scalar; a scalar gives a 0-d array)."""
    return np.asarray(rpm, dtype=float) / 60.0
