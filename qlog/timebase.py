"""Time bases of sampled signals: rates, gaps, resampling and clock mapping, on arrays.

Streams and flights on other stamps or clocks are :mod:`qlog.clock`; this module imports no
qlog module, so that every layer down to ``signal`` shares one resampler, one gap rule and one
rate estimate.

A clock mapping takes stamps of one recorder onto another's clock::

    t' = (1 + drift) * t + offset_s

with ``drift`` dimensionless (``drift_ppm = 1e6 * drift``) and ``t`` the
stream's own ``t_s`` (seconds since its flight's ``meta.t0_ns``).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.interpolate import CubicSpline

GAP_FACTOR = 5.0
"""An interval longer than GAP_FACTOR x the median period splits a stream into runs."""


def estimate_rate(t_s: np.ndarray) -> float:
    """Median sample rate, Hz (1 / median period); 0 for fewer than two samples.

    Parameters
    ----------
    t_s : (N,) float, s, increasing
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return 0.0
    return float(1.0 / np.median(np.diff(t)))


def contiguous_runs(t_s: np.ndarray, max_gap_s: float | None = None) -> list[slice]:
    """Index ranges of the runs of ``t_s`` between gaps.

    Parameters
    ----------
    t_s : (N,) float, s, increasing
    max_gap_s : an interval above this is a gap (default :data:`GAP_FACTOR` x the median period)

    Returns
    -------
    list of slice, in time order; a stream without gaps gives ``[slice(0, N)]``
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return [slice(0, t.size)] if t.size else []
    dt = np.diff(t)
    limit = GAP_FACTOR * float(np.median(dt)) if max_gap_s is None else float(max_gap_s)
    cuts = np.flatnonzero(dt > limit) + 1
    bounds = np.concatenate([[0], cuts, [t.size]])
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]


def uniform_grid(t_start_s: float, t_end_s: float, fs_hz: float) -> np.ndarray:
    """Stamps ``t_start_s + k / fs_hz`` up to ``t_end_s`` (inclusive within 1e-9 of a period). (M,) s."""
    if not fs_hz > 0:
        raise ValueError(f"fs_hz must be > 0, got {fs_hz}")
    n = int(np.floor((t_end_s - t_start_s) * fs_hz + 1e-9)) + 1
    return t_start_s + np.arange(max(n, 0)) / fs_hz


def resample(t_s: np.ndarray, values: np.ndarray, t_new: np.ndarray, method: str = "linear",
             fill: float = np.nan, outside: str = "fill") -> np.ndarray:
    """Values of a time series at new stamps: the one resampler of qlog.

    Parameters
    ----------
    t_s : (N,) float, s, strictly increasing
    values : (N, ...) time-major
    t_new : (M,) float, s
    method : ``"linear"`` or ``"cubic"`` (not-a-knot cubic spline; for band-limited signals)
    fill : value outside ``[t_s[0], t_s[-1]]`` when ``outside="fill"``
    outside : what a stamp outside the span gets: ``"fill"`` (``fill``, NaN by default) or ``"hold"``
        (the first / last value; a single sample is held everywhere)

    Returns
    -------
    (M, ...) float
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    tn = np.asarray(t_new, dtype=float)
    if t.size == 0 or v.shape[0] != t.size:
        raise ValueError(f"values have {v.shape[0]} rows for {t.size} stamps (need at least one)")
    if method not in ("linear", "cubic"):
        raise ValueError(f"method must be 'linear' or 'cubic', got {method!r}")
    if outside not in ("fill", "hold"):
        raise ValueError(f"outside must be 'fill' or 'hold', got {outside!r}")
    flat = v.reshape(t.size, -1)
    if outside == "hold":
        tn = np.clip(tn, t[0], t[-1])
    if method == "cubic" and t.size >= 4:
        out = np.asarray(CubicSpline(t, flat, axis=0, extrapolate=False)(tn))
    elif t.size == 1:
        out = np.repeat(flat, tn.size, axis=0)
    else:
        i = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, t.size - 2)
        s = np.clip((tn - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)[:, None]
        out = flat[i] * (1.0 - s) + flat[i + 1] * s
    if outside == "fill":
        out[(tn < t[0]) | (tn > t[-1])] = fill
    return out.reshape((tn.size,) + v.shape[1:])


def map_time(t_s: np.ndarray | float, offset_s: float, drift: float = 0.0) -> np.ndarray:
    """Stamps on the target clock: ``(1 + drift) * t_s + offset_s``. (N,) s -> (N,) s."""
    return (1.0 + drift) * np.asarray(t_s, dtype=float) + offset_s


def unmap_time(t_s: np.ndarray | float, offset_s: float, drift: float = 0.0) -> np.ndarray:
    """Inverse of :func:`map_time`: target-clock stamps back onto the source clock."""
    return (np.asarray(t_s, dtype=float) - offset_s) / (1.0 + drift)
