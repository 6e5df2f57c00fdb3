"""Reference trajectories with analytic derivatives: position to jerk, yaw to yaw acceleration.

Every trajectory starts and ends in hover: the path is traversed through a
time warp ``s(t)`` whose speed ``ds/dt`` rises from 0 to 1 (and back) along a
septic smoothstep, so velocity, acceleration and jerk are continuous and zero
at the start. Derivatives are carried as *jets*: arrays stacked on a leading
axis ``[x, dx/dt, d2x/dt2, ...]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial

HOVER_POS_W_M = (0.0, 0.0, 1.5)
"""Hover position of every scenario (world ENU, m)."""

_SMOOTHSTEP = Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
"""Septic smoothstep S(x), x in [0, 1]: S(0)=0, S(1)=1, derivatives 1..3 vanish at both ends."""
_S = [_SMOOTHSTEP.deriv(k) for k in range(4)]
_S_INT = _SMOOTHSTEP.integ()


@dataclass(frozen=True)
class ReferenceSample:
    """A trajectory evaluated at times ``t_s`` (N,): world ENU, SI.

    pos_w_m, vel_w_m_s, accel_w_m_s2, jerk_w_m_s3 : (N, 3)
    yaw_rad, yaw_rate_rad_s, yaw_accel_rad_s2 : (N,)
    """

    t_s: np.ndarray
    pos_w_m: np.ndarray
    vel_w_m_s: np.ndarray
    accel_w_m_s2: np.ndarray
    jerk_w_m_s3: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    yaw_accel_rad_s2: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """A named reference: ``position(t)`` -> jet (4, N, 3), ``yaw(t)`` -> jet (3, N)."""

    name: str
    duration_s: float
    position: Callable[[np.ndarray], np.ndarray]
    yaw: Callable[[np.ndarray], np.ndarray]

    def sample(self, t_s: np.ndarray) -> ReferenceSample:
        """Evaluate at times ``t_s`` (N,) s."""
        t = np.asarray(t_s, dtype=float)
        p = self.position(t)
        y = self.yaw(t)
        return ReferenceSample(t, p[0], p[1], p[2], p[3], y[0], y[1], y[2])


def smoothstep_jet(t: np.ndarray, t0: float, width: float) -> np.ndarray:
    """Jet (4, N) of S((t - t0) / width): 0 before t0, 1 after t0 + width."""
    x = np.clip((t - t0) / width, 0.0, 1.0)
    inside = (t > t0) & (t < t0 + width)
    jet = np.array([_S[0](x)] + [np.where(inside, _S[k](x), 0.0) / width**k for k in (1, 2, 3)])
    return jet


def warp_jet(t: np.ndarray, t_start: float, t_stop: float, ramp_s: float) -> np.ndarray:
    """Time warp jet (4, N): speed ds/dt ramps 0 -> 1 from t_start, 1 -> 0 ending at t_stop.

    ``s`` is in seconds of the unwarped path; it stays 0 before t_start and constant after t_stop.
    """
    if t_stop - t_start < 2 * ramp_s - 1e-12:
        raise ValueError(f"motion of {t_stop - t_start:.3g} s is shorter than two ramps of {ramp_s} s")
    up = smoothstep_jet(t, t_start, ramp_s)
    down = smoothstep_jet(t, t_stop - ramp_s, ramp_s)
    speed = up - down  # jet of ds/dt
    s = (_integral(t, t_start, ramp_s) - _integral(t, t_stop - ramp_s, ramp_s))
    return np.concatenate([s[None], speed[:3]])


def _integral(t: np.ndarray, t0: float, width: float) -> np.ndarray:
    """Integral over time of S((t - t0) / width) from t0."""
    x = np.clip((t - t0) / width, 0.0, 1.0)
    return width * _S_INT(x) + np.maximum(t - t0 - width, 0.0)


def compose(f_s: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Jet of f(s(t)) from f's jet in s (K, N, ...) and s's jet in t (4, N); Faa di Bruno to order K-1."""
    k = f_s.shape[0]
    s1, s2, s3 = (s[i].reshape(s[i].shape + (1,) * (f_s.ndim - 2)) for i in (1, 2, 3))
    out = [f_s[0], f_s[1] * s1]
    if k > 2:
        out.append(f_s[2] * s1**2 + f_s[1] * s2)
    if k > 3:
        out.append(f_s[3] * s1**3 + 3 * f_s[2] * s1 * s2 + f_s[1] * s3)
    return np.array(out)


def sine_jet(amplitude: float, omega: float, s: np.ndarray, phase: float = 0.0, order: int = 3) -> np.ndarray:
    """Jet (order+1, N) in s of amplitude * sin(omega s + phase)."""
    arg = omega * s + phase
    base = [np.sin(arg), np.cos(arg), -np.sin(arg), -np.cos(arg)]
    return np.array([amplitude * omega**k * base[k] for k in range(order + 1)])


def product_jet(f: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Jet of f g (Leibniz) for two jets of the same order (<= 2)."""
    out = [f[0] * g[0], f[1] * g[0] + f[0] * g[1]]
    if f.shape[0] > 2:
        out.append(f[2] * g[0] + 2 * f[1] * g[1] + f[0] * g[2])
    return np.array(out)


def _constant_position(t: np.ndarray, pos: tuple[float, float, float] = HOVER_POS_W_M) -> np.ndarray:
    jet = np.zeros((4, t.size, 3))
    jet[0] = pos
    return jet


def _zero_yaw(t: np.ndarray) -> np.ndarray:
    return np.zeros((3, t.size))


def hover(duration_s: float | None = None) -> Trajectory:
    """Hold position at 1.5 m, yaw 0. Default 20 s."""
    return Trajectory("hover", float(duration_s or 20.0), _constant_position, _zero_yaw)


def _figure8(name: str, duration_s: float, size_m: tuple[float, float, float], period_s: float,
             yaw_amp_rad: float, ramp_s: float) -> Trajectory:
    ax, ay, az = size_m
    w = 2.0 * math.pi / period_s
    t0, t1 = 2.0, duration_s - 2.0
    if t1 <= t0:
        raise ValueError(f"{name} needs a duration above 4 s, got {duration_s}")
    ramp_s = min(ramp_s, 0.5 * (t1 - t0))

    def position(t: np.ndarray) -> np.ndarray:
        s = warp_jet(t, t0, t1, ramp_s)
        path = np.zeros((4, t.size, 3))
        path[..., 0] = sine_jet(ax, w, s[0])
        path[..., 1] = sine_jet(ay, 2 * w, s[0])
        path[..., 2] = sine_jet(az, w, s[0])
        jet = compose(path, s)
        jet[0] += HOVER_POS_W_M
        return jet

    def yaw(t: np.ndarray) -> np.ndarray:
        s = warp_jet(t, t0, t1, ramp_s)
        return compose(sine_jet(yaw_amp_rad, w, s[0], order=2), s)

    return Trajectory(name, duration_s, position, yaw)


def figure8(duration_s: float | None = None) -> Trajectory:
    """Figure eight 6 m x 3 m with +-0.5 m altitude and +-0.5 rad yaw; up to ~3.3 m/s. Default 30 s."""
    return _figure8("figure8", float(duration_s or 30.0), (3.0, 1.5, 0.5), 8.0, 0.5, 3.0)


def fast_figure8(duration_s: float | None = None) -> Trajectory:
    """Figure eight 20 m x 5 m, up to ~7.8 m/s and ~5 m/s^2 (drag regime). Default 36 s."""
    return _figure8("fast_figure8", float(duration_s or 36.0), (10.0, 2.5, 0.3), 9.0, 0.3, 4.0)


def yaw_steps(duration_s: float | None = None, step_rad: float = math.pi / 4, rise_s: float = 1.5,
              every_s: float = 3.0) -> Trajectory:
    """Hover with smooth yaw steps 0 -> +45 deg -> 0 -> -45 deg -> 0 ... Default 26 s."""
    duration = float(duration_s or 26.0)
    starts = np.arange(2.0, duration - 2.0 - rise_s + 1e-9, every_s)
    signs = np.resize([1.0, -1.0, -1.0, 1.0], starts.size)

    def yaw(t: np.ndarray) -> np.ndarray:
        jet = np.zeros((3, t.size))
        for t0, sign in zip(starts, signs):
            jet += sign * step_rad * smoothstep_jet(t, float(t0), rise_s)[:3]
        return jet

    return Trajectory("yaw_steps", duration, _constant_position, yaw)


def yaw_sweep(duration_s: float | None = None, f0_hz: float = 0.2, f1_hz: float = 2.0,
              yaw_accel_rad_s2: float = 2.0) -> Trajectory:
    """Hover with a yaw chirp f0 -> f1 whose yaw-acceleration amplitude stays constant. Default 30 s.

    yaw = w(t) A(t) sin(phi(t)), A = yaw_accel / (2 pi f(t))^2, f linear in time, w a smooth window.
    """
    duration = float(duration_s or 30.0)
    t0, t1 = 2.0, duration - 2.0
    if t1 <= t0:
        raise ValueError(f"yaw_sweep needs a duration above 4 s, got {duration}")
    k = (f1_hz - f0_hz) / (t1 - t0)

    def yaw(t: np.ndarray) -> np.ndarray:
        tau = np.clip(t - t0, 0.0, t1 - t0)
        inside = (t > t0) & (t < t1)
        f = f0_hz + k * tau
        phi = np.array([2 * math.pi * (f0_hz * tau + 0.5 * k * tau**2), 2 * math.pi * f, 2 * math.pi * k * inside])
        sin_phi = np.array([np.sin(phi[0]), np.cos(phi[0]) * phi[1],
                            -np.sin(phi[0]) * phi[1] ** 2 + np.cos(phi[0]) * phi[2]])
        c = yaw_accel_rad_s2 / (2 * math.pi) ** 2
        amp = np.array([c / f**2, -2 * c * k / f**3 * inside, 6 * c * k**2 / f**4 * inside])
        ramp = min(2.0, 0.25 * (t1 - t0))
        window = (smoothstep_jet(t, t0, ramp) - smoothstep_jet(t, t1 - ramp, ramp))[:3]
        return product_jet(window, product_jet(amp, sin_phi))

    return Trajectory("yaw_sweep", duration, _constant_position, yaw)


def dash(duration_s: float | None = None, speed_m_s: float = 6.0, ramp_s: float = 2.5,
         cruise_s: float = 3.0) -> Trajectory:
    """Straight dash along +x (accelerate, cruise, decelerate), hold, and dash back. Default 28 s."""
    leg = 2 * ramp_s + cruise_s
    duration = float(duration_s or 2.0 + 2 * leg + 4.0 + 2.0)
    hold = max(0.0, duration - 4.0 - 2 * leg)

    def position(t: np.ndarray) -> np.ndarray:
        out_leg = warp_jet(t, 2.0, 2.0 + leg, ramp_s)
        back_leg = warp_jet(t, 2.0 + leg + hold, 2.0 + 2 * leg + hold, ramp_s)
        jet = np.zeros((4, t.size, 3))
        jet[..., 0] = speed_m_s * (out_leg - back_leg)
        jet[0] += HOVER_POS_W_M
        return jet

    return Trajectory("dash", duration, position, _zero_yaw)


SCENARIOS: dict[str, Callable[..., Trajectory]] = {
    f.__name__: f for f in (hover, figure8, fast_figure8, yaw_steps, yaw_sweep, dash)
}
"""Scenario name -> factory ``f(duration_s=None) -> Trajectory``."""
