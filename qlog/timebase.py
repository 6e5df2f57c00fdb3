"""Time bases of multi-rate streams: rates, gaps, overlap, resampling and clock mapping.

A clock mapping takes stamps of one recorder onto another's clock::

    t' = (1 + drift) * t + offset_s

with ``drift`` dimensionless (``drift_ppm = 1e6 * drift``) and ``t`` the
stream's own ``t_s`` (seconds since its flight's ``meta.t0_ns``).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy.interpolate import CubicSpline

from qlog import rotations as rot
from qlog.flight import Flight, Stream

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


def overlap(*spans: tuple[float, float] | Stream) -> tuple[float, float] | None:
    """Common interval of several ``(t_start_s, t_end_s)`` spans or streams; None if they do not overlap."""
    if not spans:
        raise ValueError("overlap needs at least one span")
    lo, hi = -np.inf, np.inf
    for s in spans:
        if isinstance(s, Stream):
            if not len(s):
                return None
            s = (float(s.t_s[0]), float(s.t_s[-1]))
        lo, hi = max(lo, float(s[0])), min(hi, float(s[1]))
    return (lo, hi) if hi > lo else None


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


def resample_stream(stream: Stream, t_new: np.ndarray) -> Stream:
    """A stream at new stamps inside its span: arrays linearly, ``q_wb`` by slerp.

    Raises
    ------
    ValueError
        A stamp of ``t_new`` lies outside ``[t_s[0], t_s[-1]]``.
    """
    tn = np.asarray(t_new, dtype=float)
    if len(stream) < 2 or tn.size and (tn[0] < stream.t_s[0] or tn[-1] > stream.t_s[-1]):
        raise ValueError(f"{stream.kind}: new stamps must lie inside the stream's span "
                         f"[{stream.t_s[0] if len(stream) else 0:.6f}, {stream.t_s[-1] if len(stream) else 0:.6f}] s")
    kw = {}
    for name, a in stream.arrays().items():
        kw[name] = rot.slerp(tn, stream.t_s, a) if name == "q_wb" else resample(stream.t_s, a, tn)
    return type(stream)(tn, attrs=stream.attrs, **kw)


def map_time(t_s: np.ndarray | float, offset_s: float, drift: float = 0.0) -> np.ndarray:
    """Stamps on the target clock: ``(1 + drift) * t_s + offset_s``. (N,) s -> (N,) s."""
    return (1.0 + drift) * np.asarray(t_s, dtype=float) + offset_s


def unmap_time(t_s: np.ndarray | float, offset_s: float, drift: float = 0.0) -> np.ndarray:
    """Inverse of :func:`map_time`: target-clock stamps back onto the source clock."""
    return (np.asarray(t_s, dtype=float) - offset_s) / (1.0 + drift)


def shift_stream(stream: Stream, offset_s: float, drift: float = 0.0) -> Stream:
    """The stream with every stamp mapped by :func:`map_time` (drift must keep time increasing)."""
    if not drift > -1.0:
        raise ValueError(f"drift must be > -1, got {drift}")
    return dataclasses.replace(stream, t_s=map_time(stream.t_s, offset_s, drift))


def shift_flight(flight: Flight, offset_s: float, drift: float = 0.0) -> Flight:
    """Every stream and segment of a flight mapped onto another clock (meta otherwise unchanged)."""
    streams = {k: shift_stream(s, offset_s, drift) for k, s in flight.streams.items()}
    segs = tuple((float(map_time(a, offset_s, drift)), float(map_time(b, offset_s, drift)))
                 for a, b in flight.meta.segments)
    return Flight(dataclasses.replace(flight.meta, segments=segs), streams)
