"""Timing family: time_offset, odometry stamped ``delay`` late relative to the IMU and motors.

The odometry sample stamped t holds the state at t - delay, so against odometry the rotor
forces are evaluated at t - delay, and against the IMU the odometry states at t + delay.
"""

from __future__ import annotations

import numpy as np

from qlog.timebase import resample

__all__ = ["at_delay"]


def at_delay(t_s: np.ndarray, x: np.ndarray, delay_s: float) -> np.ndarray:
    """x(t - delay_s) at the stamps t_s by linear interpolation (held at the ends). (N, ...) -> (N, ...)."""
    if delay_s == 0.0:
        return np.asarray(x, dtype=float)
    t = np.asarray(t_s, dtype=float)
    return resample(t, x, t - delay_s, outside="hold")
