"""Disturbance observers of the thesis's baseline controllers, replayed on a log (thesis 2.4).

Acceleration disturbance observer / L1 adaptive estimate, world frame, (2.79)-(2.82)::

    dv^/dt    = u z + g + a^_d - K_v (v^ - v)          (2.80)
    da^_d/dt  = -K_a (v^ - v)                          (2.81)
    da^_lpf/dt = -gamma (a^_lpf - a^_d)                (2.82)  the estimate the controller uses

Angular-acceleration disturbance observer, body frame, (2.84)-(2.85)::

    dw^/dt     = alpha + alpha^_d - K_w (w^ - w)       (2.84)
    dalpha^_d/dt = -K_alpha (w^ - w)                   (2.85)

Both are integrated with forward Euler at the data rate, as onboard ("at position control
rate using Euler integration", 2.4.1): one step per sample, from the estimate and the
measurement at that sample. Where one period is too long for a stable Euler step of the chosen
gains (w dt >= 1 for the fastest observer pole w; GPS at 5 Hz), the period is split into equal
sub-steps with the last measurement and input held, which is what a faster control loop fed by
a slow estimator does (thesis 6.2); the held measurement then biases the estimate by about the
change of the state over half a period.

The thesis gives no gain values; the defaults place the estimator's error dynamics
s^2 + K_v s + K_a at a critically damped pair, K_v = 2 w_n and K_a = w_n^2, with
w_n = 8 rad/s and gamma = 25 rad/s for the acceleration observer (a low-frequency lag of
K_v / K_a + 1 / gamma = 0.29 s) and w_n = 30 rad/s for the angular one (0.067 s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.timebase import estimate_rate

__all__ = ["ACCEL_GAINS", "ANGULAR_GAINS", "ObserverResult", "estimate_lag_s", "replay_accel_observer",
           "replay_angular_observer", "replay_observer"]

ACCEL_GAINS: dict[str, float] = {"k_v": 16.0, "k_a": 64.0, "gamma": 25.0}
"""Default gains of (2.80)-(2.82): K_v 1/s, K_a 1/s^2, gamma rad/s."""

ANGULAR_GAINS: dict[str, float] = {"k_w": 60.0, "k_alpha": 900.0}
"""Default gains of (2.84)-(2.85): K_w 1/s, K_alpha 1/s^2."""

_EULER_STEP = 1.0
"""Largest w dt of one Euler step, w the fastest observer pole (sqrt(K_a), K_v / 2 or gamma);
forward Euler of a (double) pole at -w is stable for w dt < 2."""


@dataclass(frozen=True)
class ObserverResult:
    """A replayed observer.

    t_s : (N,) s;  estimate : (N, 3) the disturbance estimate the controller uses (a^_lpf or
    alpha^_d), available at t_s after processing that sample;  raw : (N, 3) a^_d before the
    low-pass (equal to ``estimate`` for the angular observer);  state : (N, 3) v^ or w^;
    gains : the gains used;  substeps : Euler sub-steps per sample period (max).
    """

    t_s: np.ndarray
    estimate: np.ndarray
    raw: np.ndarray
    state: np.ndarray
    gains: Mapping[str, float]
    substeps: int


def _gain(x: Any, name: str) -> np.ndarray:
    g = np.broadcast_to(np.asarray(x, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(f"observer gain {name} must be > 0 (scalar or 3 values), got {x!r}")
    return g


def _check(t_s: np.ndarray, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, ...]:
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(state, dtype=float)
    u = np.asarray(nominal, dtype=float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be 1-D, strictly increasing, with at least two samples")
    if x.shape != (t.size, 3) or u.shape != (t.size, 3):
        raise ValueError(f"state and nominal must be ({t.size}, 3), got {x.shape} and {u.shape}")
    return t, x, u


def _replay(t: np.ndarray, meas: np.ndarray, nominal: np.ndarray, k1: np.ndarray, k2: np.ndarray,
            gamma: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Euler replay of x^' = nominal + d - k1 (x^ - x), d' = -k2 (x^ - x), e' = -gamma (e - d)."""
    n = t.size
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    fastest = max(0.5 * float(k1.max()), math.sqrt(float(k2.max())),
                  float(gamma.max()) if gamma is not None else 0.0)
    sub = np.maximum(np.ceil(dt * fastest / _EULER_STEP), 1).astype(int)
    xh = meas[0].copy()
    d = np.zeros(3)
    e = np.zeros(3)
    xs, ds, es = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        h = dt[i] / sub[i]
        for _ in range(sub[i]):
            err = xh - meas[i]
            if gamma is not None:
                e = e - h * gamma * (e - d)  # (2.82)
            xh = xh + h * (nominal[i] + d - k1 * err)  # (2.80) / (2.84)
            d = d - h * k2 * err  # (2.81) / (2.85)
        xs[i], ds[i], es[i] = xh, d, e
    return xs, ds, (es if gamma is not None else ds), int(sub.max())


def replay_accel_observer(t_s: np.ndarray, vel_w_m_s: np.ndarray, nominal_accel_w_m_s2: np.ndarray,
                          k_v: Any = ACCEL_GAINS["k_v"], k_a: Any = ACCEL_GAINS["k_a"],
                          gamma: Any = ACCEL_GAINS["gamma"]) -> ObserverResult:
    """Replay the acceleration disturbance observer (2.80)-(2.82) on measured velocities.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing
    vel_w_m_s : (N, 3) measured velocity, world ENU
    nominal_accel_w_m_s2 : (N, 3) predicted acceleration u z + g, world ENU (held over each period)
    k_v, k_a, gamma : gains (scalar or per axis) in 1/s, 1/s^2, rad/s

    Returns
    -------
    ObserverResult; ``estimate`` is a^_d after the low-pass (2.82), m/s^2 world. The observer
    starts at v^ = v_0, a^_d = 0.
    """
    t, v, a = _check(t_s, vel_w_m_s, nominal_accel_w_m_s2)
    kv, ka, g = _gain(k_v, "k_v"), _gain(k_a, "k_a"), _gain(gamma, "gamma")
    xs, raw, est, sub = _replay(t, v, a, kv, ka, g)
    return ObserverResult(t, est, raw, xs, {"k_v": kv.tolist(), "k_a": ka.tolist(), "gamma": g.tolist()}, sub)


def replay_angular_observer(t_s: np.ndarray, rate_b_rad_s: np.ndarray, nominal_ang_accel_b_rad_s2: np.ndarray,
                            k_w: Any = ANGULAR_GAINS["k_w"],
                            k_alpha: Any = ANGULAR_GAINS["k_alpha"]) -> ObserverResult:
    """Replay the angular-acceleration disturbance observer (2.84)-(2.85) on measured body rates.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing
    rate_b_rad_s : (N, 3) measured (causally filtered) body rates, FLU
    nominal_ang_accel_b_rad_s2 : (N, 3) the angular acceleration input alpha = I^-1 (tau - w x I w), body
    k_w, k_alpha : gains (scalar or per axis) in 1/s, 1/s^2

    Returns
    -------
    ObserverResult; ``estimate`` is alpha^_d, rad/s^2 body, starting from 0.
    """
    t, w, a = _check(t_s, rate_b_rad_s, nominal_ang_accel_b_rad_s2)
    kw, kal = _gain(k_w, "k_w"), _gain(k_alpha, "k_alpha")
    xs, raw, est, sub = _replay(t, w, a, kw, kal, None)
    return ObserverResult(t, est, raw, xs, {"k_w": kw.tolist(), "k_alpha": kal.tolist()}, sub)


def replay_observer(kind: str, t_s: np.ndarray, state: np.ndarray, nominal: np.ndarray,
                    gains: Mapping[str, Any] | None = None) -> ObserverResult:
    """:func:`replay_accel_observer` (``kind="accel"``) or :func:`replay_angular_observer` (``"angular"``).

    ``gains`` overrides some of :data:`ACCEL_GAINS` / :data:`ANGULAR_GAINS` by name.
    """
    defaults = ACCEL_GAINS if kind == "accel" else ANGULAR_GAINS if kind == "angular" else None
    if defaults is None:
        raise ValueError(f"kind must be 'accel' or 'angular', got {kind!r}")
    g = dict(gains or {})
    unknown = set(g) - set(defaults)
    if unknown:
        raise ValueError(f"unknown {kind} observer gains {sorted(unknown)}; expected {sorted(defaults)}")
    g = {**defaults, **g}
    if kind == "accel":
        return replay_accel_observer(t_s, state, nominal, **g)
    return replay_angular_observer(t_s, state, nominal, **g)


def estimate_lag_s(t_s: np.ndarray, reference: np.ndarray, estimate: np.ndarray,
                   max_lag_s: float = 1.5) -> float:
    """Delay of ``estimate`` behind ``reference`` by cross-correlation, s (positive: the estimate lags).

    Both series (N,) on the same, nearly uniform stamps. The central part of the reference
    (``max_lag_s`` trimmed at each end) is correlated with the estimate shifted by every lag
    within ``max_lag_s``, each product normalised by the energy of the shifted window (a Pearson
    correlation, so an amplitude that changes along the run does not pull the peak), and the
    peak is refined by a parabola through its neighbours. NaN when either series is constant
    or too short.
    """
    t = np.asarray(t_s, dtype=float)
    r = np.asarray(reference, dtype=float)
    e = np.asarray(estimate, dtype=float)
    n = t.size
    if n < 16:
        return float("nan")
    dt = 1.0 / estimate_rate(t)
    m = int(min(round(max_lag_s / dt), n // 4))
    rc = r[m:n - m] - np.mean(r[m:n - m])
    nr = float(np.linalg.norm(rc))
    if m < 1 or nr == 0:
        return float("nan")
    lags = np.arange(-m, m + 1)
    c = np.empty(lags.size)
    for j, k in enumerate(lags):
        ek = e[m + k:n - m + k]
        ek = ek - np.mean(ek)
        ne = float(np.linalg.norm(ek))
        c[j] = float(np.dot(rc, ek)) / (nr * ne) if ne > 0 else -np.inf
    if not np.isfinite(c).any():
        return float("nan")
    i = int(np.argmax(c))
    shift = float(lags[i])
    if 0 < i < lags.size - 1 and np.all(np.isfinite(c[i - 1:i + 2])):
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        if den < 0:
            shift += 0.5 * (c[i - 1] - c[i + 1]) / den
    return shift * dt
