"""Low-pass filters and grids for measured channels (time-major arrays, axis 0 is time)."""

from __future__ import annotations

import numpy as np
from scipy import signal as sps

from qlog.timebase import estimate_rate, resample

__all__ = ["block_mean", "butter_lowpass", "filtfilt_sos", "hold_last", "lowpass", "to_grid"]

MIN_FILTER_SAMPLES = 30
"""Shorter signals are returned unfiltered by :func:`lowpass` (the filter would be all transient)."""


def butter_lowpass(cutoff_hz: float, fs_hz: float, order: int = 4) -> np.ndarray:
    """Butterworth low-pass as second-order sections, (order / 2, 6)."""
    return np.asarray(sps.butter(order, cutoff_hz, fs=fs_hz, output="sos"))


def filtfilt_sos(x: np.ndarray, sos: np.ndarray) -> np.ndarray:
    """Zero-phase (forward-backward) second-order-sections filter along axis 0, odd padding.

    Parameters
    ----------
    x : (N, ...) samples;  sos : (S, 6) sections

    Returns
    -------
    (N, ...) float
    """
    a = np.asarray(x, dtype=float)
    pad = min(a.shape[0] - 1, 3 * (2 * len(sos) + 1) * 8)
    return np.asarray(sps.sosfiltfilt(sos, a, axis=0, padtype="odd", padlen=pad))


def lowpass(x: np.ndarray, fs_hz: float, cutoff_hz: float, zero_phase: bool = True) -> np.ndarray:
    """4th-order Butterworth low-pass, zero-phase (forward-backward, scipy's padding) or causal.

    A no-op (float copy) when ``cutoff_hz >= 0.45 fs_hz`` or for fewer than
    :data:`MIN_FILTER_SAMPLES` samples. (N, ...) -> (N, ...).
    """
    a = np.asarray(x, dtype=float)
    if cutoff_hz >= 0.45 * fs_hz or a.shape[0] < MIN_FILTER_SAMPLES:
        return a
    sos = butter_lowpass(cutoff_hz, fs_hz)
    return np.asarray(sps.sosfiltfilt(sos, a, axis=0) if zero_phase else sps.sosfilt(sos, a, axis=0))


def to_grid(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Linear resampling onto ``t_grid`` (ends held), zero-phase low-passed at 0.4 x the grid rate first
    when the source is more than 2.5 x faster (anti-alias). (N, ...) at t_src -> (M, ...) at t_grid."""
    if t_src.size > MIN_FILTER_SAMPLES and t_grid.size > 1:
        f_src, f_grid = estimate_rate(t_src), estimate_rate(t_grid)
        if f_src > 2.5 * f_grid:
            x = lowpass(x, f_src, 0.4 * f_grid)
    return resample(t_src, x, t_grid, outside="hold")


def hold_last(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Zero-order hold (the last sample at or before each grid stamp): causal resampling."""
    i = np.clip(np.searchsorted(t_src, t_grid, side="right") - 1, 0, t_src.size - 1)
    return x[i]


def block_mean(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray, hold: bool = False) -> np.ndarray:
    """Exact average over each bin [g - h/2, g + h/2) of a uniform grid of the continuous signal.

    The signal between samples is the linear interpolant (sampled continuous quantities: IMU,
    measured rotor speeds) or, with ``hold``, the zero-order hold (commands held until the
    next one). Averaging the integral, not the samples, keeps the bins centred on the grid
    stamps whatever the ratio of the rates: a zero-phase boxcar anti-alias filter.

    Parameters
    ----------
    t_src : (N,) s increasing;  x : (N, ...) values;  t_grid : (M,) uniform stamps, s
    hold : zero-order hold instead of linear interpolation

    Returns
    -------
    (M, ...) float (the signal is held constant outside its span)
    """
    t = np.asarray(t_src, dtype=float)
    v = np.asarray(x, dtype=float)
    g = np.asarray(t_grid, dtype=float)
    flat = v.reshape(t.size, -1)
    if g.size < 2 or t.size < 2:
        return resample(t, v, g, outside="hold")
    h = float(g[1] - g[0])
    dt = np.diff(t)[:, None]
    slope = np.zeros_like(flat) if hold else np.vstack([np.diff(flat, axis=0) / dt, np.zeros((1, flat.shape[1]))])
    seg = flat[:-1] * dt + (0.0 if hold else 0.5 * slope[:-1] * dt * dt)
    cum = np.vstack([np.zeros((1, flat.shape[1])), np.cumsum(seg, axis=0)])

    def integral(e: np.ndarray) -> np.ndarray:
        ec = np.clip(e, t[0], t[-1])
        k = np.clip(np.searchsorted(t, ec, side="right") - 1, 0, t.size - 1)
        d = (ec - t[k])[:, None]
        out = cum[k] + flat[k] * d + 0.5 * slope[k] * d * d
        return out + flat[0] * np.minimum(e - t[0], 0.0)[:, None] + flat[-1] * np.maximum(e - t[-1], 0.0)[:, None]

    edges = np.concatenate([g - 0.5 * h, [g[-1] + 0.5 * h]])
    ie = integral(edges)
    out = (ie[1:] - ie[:-1]) / h
    return out.reshape((g.size,) + v.shape[1:])
