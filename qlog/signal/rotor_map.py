"""The motor command -> rotor frequency map of a craft, fitted on spectrum-confirmed frames.

::

    f_hz_i = gain_i (coef[0] + coef[1] c_i + coef[2] c_i^2) (V / v_ref_v)

with ``c_i`` motor i's normalised command, ``V`` the battery voltage (the voltage factor is
left out when no battery stream was used) and ``gain_i`` a per-motor factor (geometric mean 1:
motors of one craft differ by more than their commands say). A brushless motor's no-load speed is KV x V x duty
and the propeller's load bends it down at high throttle, so a quadratic in the command, scaled
by the voltage, covers DShot and PWM outputs alike. The map holds for one craft (motors,
propellers, ESC settings): it can be saved with :meth:`CommandFrequencyMap.to_dict` and reused
on its other flights.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CommandFrequencyMap", "fit_command_map", "map_degree"]


@dataclass(frozen=True)
class CommandFrequencyMap:
    """Rotor rotation frequency as a polynomial in the motor command, optionally voltage-scaled.

    Attributes
    ----------
    coef : polynomial coefficients, lowest order first, Hz
    v_ref_v : reference battery voltage, V; None when the map has no voltage factor
    motor_gain : per-motor factors (M,), or None (all 1)
    command_range : (lo, hi) commands of the fitted points (outside, the map extrapolates)
    residual_hz : RMS residual of the fitted points, Hz
    residual_rel : RMS of the residual relative to the fitted frequency
    n_points : (frame, motor) points fitted
    source : provenance, e.g. "spectrum:bf420.BFL"
    """

    coef: tuple[float, ...]
    v_ref_v: float | None = None
    motor_gain: tuple[float, ...] | None = None
    command_range: tuple[float, float] = (0.0, 1.0)
    residual_hz: float | None = None
    residual_rel: float | None = None
    n_points: int = 0
    source: str = ""

    def apply(self, command_norm: np.ndarray, voltage: np.ndarray | float | None = None) -> np.ndarray:
        """Rotor frequency, Hz, for commands and battery voltages broadcastable to them.

        ``command_norm`` (..., M) with M motors gets each motor's gain along its last axis; any
        other shape is evaluated without gains. Without ``voltage`` a voltage-scaled map is
        evaluated at its reference voltage. The result is clipped at 0 Hz.
        """
        c = np.asarray(command_norm, dtype=float)
        f = np.polynomial.polynomial.polyval(c, np.asarray(self.coef, dtype=float))
        if self.motor_gain is not None and c.ndim >= 1 and c.shape[-1] == len(self.motor_gain):
            f = f * np.asarray(self.motor_gain, dtype=float)
        if self.v_ref_v is not None and voltage is not None:
            f = f * (np.asarray(voltage, dtype=float) / self.v_ref_v)
        return np.maximum(f, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (inverse of :meth:`from_dict`)."""
        return {"form": "f_hz[m] = motor_gain[m] * (sum_i coef[i] c[m]^i)" + (" * (V / v_ref_v)" if self.v_ref_v else ""),
                "coef": [float(a) for a in self.coef], "v_ref_v": self.v_ref_v,
                "motor_gain": None if self.motor_gain is None else [float(g) for g in self.motor_gain],
                "command_range": [float(self.command_range[0]), float(self.command_range[1])],
                "residual_hz": self.residual_hz, "residual_rel": self.residual_rel,
                "n_points": int(self.n_points), "source": self.source}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CommandFrequencyMap:
        v, g = d.get("v_ref_v"), d.get("motor_gain")
        lo, hi = d.get("command_range", (0.0, 1.0))
        return cls(tuple(float(a) for a in d["coef"]), None if v is None else float(v),
                   None if g is None else tuple(float(x) for x in g), (float(lo), float(hi)),
                   d.get("residual_hz"), d.get("residual_rel"), int(d.get("n_points", 0)), str(d.get("source", "")))


def map_degree(command_norm: np.ndarray) -> int:
    """Polynomial degree the spread of the commands supports: 2 (>= 0.15 wide), 1 (>= 0.03), else 0."""
    c = np.asarray(command_norm, dtype=float)
    c = c[np.isfinite(c)]
    if c.size < 3:
        return 0
    lo, hi = np.percentile(c, [2, 98])
    return 2 if hi - lo >= 0.15 else 1 if hi - lo >= 0.03 else 0


def fit_command_map(command_norm: np.ndarray, rotor_hz: np.ndarray, voltage_v: np.ndarray | None = None,
                    degree: int | None = None, v_ref_v: float | None = None,
                    motor_gain: np.ndarray | Sequence[float] | None = None, source: str = "") -> CommandFrequencyMap:
    """Least-squares fit of :class:`CommandFrequencyMap` to (command, frequency) points.

    Two passes: a fit, then a refit without the points whose residual exceeds 3.5 scaled MADs
    (frames where the spectrum was captured by something else). A quadratic that is not
    increasing over the fitted commands falls back to a line.

    Parameters
    ----------
    command_norm, rotor_hz : (P,) or (T, M) commands and rotor frequencies, Hz (NaN: skipped)
    voltage_v : same shape or (T,) battery voltage, V (None: no voltage factor)
    degree : polynomial degree (default :func:`map_degree` of the commands)
    v_ref_v : reference voltage (default the median voltage of the points)
    motor_gain : (M,) per-motor factors, known already (points (T, M) are divided by them)
    """
    c = np.asarray(command_norm, dtype=float)
    f = np.asarray(rotor_hz, dtype=float)
    if c.shape != f.shape:
        raise ValueError(f"command_norm {c.shape} and rotor_hz {f.shape} differ in shape")
    scale = np.ones_like(c)
    if motor_gain is not None:
        if c.ndim != 2 or c.shape[1] != len(motor_gain):
            raise ValueError(f"motor_gain has {len(motor_gain)} entries; points must be (T, {len(motor_gain)})")
        scale = scale * np.asarray(motor_gain, dtype=float)[None, :]
    if voltage_v is not None:
        v = np.asarray(voltage_v, dtype=float)
        v = np.broadcast_to(v[:, None] if v.ndim == 1 and c.ndim == 2 else v, c.shape)
        ok_v = np.isfinite(v) & (v > 0)
        v_ref_v = float(np.median(v[ok_v])) if v_ref_v is None and ok_v.any() else v_ref_v
        scale = np.where(ok_v, scale * v / v_ref_v, np.nan) if v_ref_v else scale
    ok = np.isfinite(c) & np.isfinite(f) & np.isfinite(scale)
    c, y = c[ok], f[ok] / scale[ok]
    if c.size < 2:
        raise ValueError(f"need >= 2 finite points to fit a command map, got {c.size}")
    deg = map_degree(c) if degree is None else int(degree)
    keep = np.ones(c.size, bool)
    for _ in range(2):
        coef = _polyfit(c[keep], y[keep], deg)
        res = y - np.polynomial.polynomial.polyval(c, coef)
        mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep])))
        new = np.abs(res) <= max(3.5 * mad, 1e-9 + 0.005 * np.median(y))
        if new.sum() < max(2, deg + 1):
            break
        keep = new
    coef = _polyfit(c[keep], y[keep], deg)
    if deg == 2 and _decreasing(coef, c[keep]):
        coef = _polyfit(c[keep], y[keep], 1)
    res = (y - np.polynomial.polynomial.polyval(c, coef))[keep]
    rel = res / np.maximum(y[keep], 1e-9)
    gain = None if motor_gain is None else tuple(float(g) for g in motor_gain)
    return CommandFrequencyMap(tuple(float(a) for a in coef), v_ref_v if voltage_v is not None else None, gain,
                               (float(c[keep].min()), float(c[keep].max())),
                               float(np.sqrt(np.mean(res ** 2))), float(np.sqrt(np.mean(rel ** 2))),
                               int(keep.sum()), source)


def _polyfit(c: np.ndarray, y: np.ndarray, deg: int) -> np.ndarray:
    deg = min(deg, max(np.unique(np.round(c, 4)).size - 1, 0))
    if deg == 0:
        return np.array([float(np.mean(y))])
    return np.polynomial.polynomial.polyfit(c, y, deg)


def _decreasing(coef: np.ndarray, c: np.ndarray) -> bool:
    d = np.polynomial.polynomial.polyder(coef)
    return bool(np.any(np.polynomial.polynomial.polyval(np.array([c.min(), c.max()]), d) < 0))
