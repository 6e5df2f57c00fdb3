"""Rotor speeds of a flight: measured speeds as they are, commands through the rotors' first-order lag."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

__all__ = ["lag_rotor_rpm", "rotor_speeds_rpm"]


def lag_rotor_rpm(t_s: np.ndarray, rpm_cmd: np.ndarray, time_constant_s: float) -> np.ndarray:
    """Rotor speeds from commands through a first-order lag (the vehicle file's time_constant).

    Each command is held until the next stamp (zero-order hold, as ESCs receive them) and the
    rotor follows it exactly: r(t_k+1) = c_k + (r(t_k) - c_k) exp(-(t_k+1 - t_k) / tau).
    The rotor starts at the first command.

    Parameters
    ----------
    t_s : (N,) s, increasing
    rpm_cmd : (N, n) commanded RPM
    time_constant_s : tau >= 0 s (0 returns the commands)

    Returns
    -------
    (N, n) rotor speeds, RPM, at the stamps (just before the command issued there takes effect)
    """
    c = np.asarray(rpm_cmd, dtype=float)
    if time_constant_s < 0 or not math.isfinite(time_constant_s):
        raise ValueError(f"time_constant_s must be a finite value >= 0, got {time_constant_s}")
    if time_constant_s == 0.0 or len(c) < 2:
        return c.copy()
    dt = np.diff(np.asarray(t_s, dtype=float))
    k = np.exp(-dt / time_constant_s)
    if np.ptp(dt) <= 1e-6 * float(np.median(dt)):
        a = float(k[0])
        # r[m+1] = a r[m] + (1 - a) c[m]
        out = np.empty_like(c)
        out[0] = c[0]
        out[1:], _ = lfilter([1.0 - a], [1.0, -a], c[:-1], axis=0, zi=(a * c[0])[None, :])
        return out
    out = np.empty_like(c)
    out[0] = c[0]
    for m in range(len(dt)):
        out[m + 1] = c[m] + (out[m] - c[m]) * k[m]
    return out


def rotor_speeds_rpm(t_s: np.ndarray, rpm: np.ndarray, tau_s: float, commanded: bool = True) -> np.ndarray:
    """Rotor speeds from the motors stream.

    Parameters
    ----------
    t_s : (N,) s;  rpm : (N, n) RPM
    tau_s : first-order lag, s (ignored for measured speeds)
    commanded : the stream holds commands (lag them) rather than measured speeds

    Returns
    -------
    (N, n) RPM
    """
    if not commanded:
        return np.asarray(rpm, dtype=float)
    return lag_rotor_rpm(t_s, rpm, float(tau_s))
