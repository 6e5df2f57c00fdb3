"""Streams and flights on other stamps or clocks: overlap, resampling, clock shifts.

The array-level time base (rates, gaps, resample, map_time) is :mod:`qlog.timebase`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from qlog import rotations as rot
from qlog.flight import Flight, Stream
from qlog.timebase import map_time, resample

__all__ = ["overlap", "resample_stream", "shift_flight", "shift_stream"]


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
