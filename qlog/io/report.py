"""The import integrity report: what was read, kept, lost, and how each stream looks.

Every importer fills an :class:`ImportReport` with what only it knows
(records, lost byte ranges, layout, conversions, saturation of raw integers);
:func:`finish_report` adds the per-stream statistics that can be computed from
the streams themselves (rate, gaps, stale motor channels) and the status.
The report is stored JSON-able in ``flight.meta.report``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from qlog.errors import Issue
from qlog.flight import Flight, Motors, Stream

GAP_FACTOR = 5.0
"""A gap is an interval longer than GAP_FACTOR x the stream's median period."""

STALE_MIN_S = 0.5
"""A motor channel constant for at least this long while the others change is stale."""


@dataclass
class StreamReport:
    """Statistics of one stream after import."""

    samples: int
    duration_s: float
    rate_hz: float
    nominal_hz: float | None = None
    gaps: list[dict[str, float]] = field(default_factory=list)
    dropped_samples_est: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    time_handling: str = ""
    saturation: dict[str, int] = field(default_factory=dict)
    stale_channels: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class ImportReport:
    """What an import read, kept and lost.

    status is ``complete`` (nothing lost), ``truncated`` (only the tail of the
    file was lost: an incomplete last record, ``truncated_reason`` says what
    evidence shows the file ends early, or ``missing_bytes`` lists ranges the
    file declares (an index position, a stated size) that lie beyond its end)
    or ``malformed`` (bytes inside the file were lost).
    """

    format: str = ""
    status: str = "complete"
    layout: str = ""
    time_source: str = ""
    records_read: int = 0
    records_kept: int = 0
    records_skipped: int = 0
    skipped_reasons: dict[str, int] = field(default_factory=dict)
    lost_bytes: list[dict[str, Any]] = field(default_factory=list)
    truncated_tail_bytes: int = 0
    truncated_reason: str = ""
    missing_bytes: list[dict[str, Any]] = field(default_factory=list)
    conversions: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    streams: dict[str, StreamReport] = field(default_factory=dict)
    unavailable: dict[str, str] = field(default_factory=dict)

    def skip(self, reason: str, count: int = 1) -> None:
        """Count ``count`` records skipped for ``reason``."""
        if count:
            self.skipped_reasons[reason] = self.skipped_reasons.get(reason, 0) + int(count)
            self.records_skipped += int(count)

    def lose(self, start: int, end: int, reason: str) -> None:
        """Record the byte range [start, end) lost to corruption."""
        if end > start:
            self.lost_bytes.append({"start": int(start), "end": int(end), "reason": reason})

    def miss(self, start: int, end: int | None, reason: str) -> None:
        """Record the declared range [start, end) beyond the end of the file (end None: length unknown)."""
        if end is None or end > start:
            self.missing_bytes.append({"start": int(start), "end": None if end is None else int(end),
                                       "reason": reason})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sanitize_time(t: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices that make stamps strictly increasing, and what had to be done.

    Out-of-order samples are sorted (stable) into place; exact duplicate
    stamps keep their first sample.

    Returns
    -------
    index : (M,) int array into t
    duplicates : number of samples dropped for a duplicated stamp
    out_of_order : number of samples that were not in order
    """
    t = np.asarray(t)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64), 0, 0
    d = np.diff(t)
    out_of_order = int(np.count_nonzero(d < 0))
    order = np.argsort(t, kind="stable") if out_of_order else np.arange(t.size)
    ts = t[order]
    keep = np.ones(ts.size, dtype=bool)
    keep[1:] = np.diff(ts) > 0
    return order[keep], int(np.count_nonzero(~keep)), out_of_order


def stream_report(s: Stream, nominal_hz: float | None = None) -> StreamReport:
    """Rate, gaps and (for motors) stale channels of one stream."""
    n = len(s)
    rep = StreamReport(samples=n, duration_s=s.duration_s, rate_hz=s.rate_hz, nominal_hz=nominal_hz)
    if n >= 3:
        dt = np.diff(s.t_s)
        period = float(np.median(dt)) if nominal_hz is None else 1.0 / nominal_hz
        big = np.flatnonzero(dt > GAP_FACTOR * period)
        rep.gaps = [{"t_s": float(s.t_s[i]), "length_s": float(dt[i])} for i in big[:100]]
        rep.dropped_samples_est = int(np.sum(np.round(dt[dt > 1.5 * period] / period) - 1))
    if isinstance(s, Motors):
        rep.stale_channels = stale_channels(s)
    return rep


def stale_channels(m: Motors, min_s: float = STALE_MIN_S) -> list[dict[str, Any]]:
    """Motor channels that hold one value for >= min_s while another channel changes.

    Returns a list of ``{"channel": i (1-based), "t_s": start, "length_s": ...}``.
    """
    a = m.rpm if m.rpm is not None else m.command_norm
    if a is None or len(m) < 3:
        return []
    changes = np.diff(a, axis=0) != 0
    dt = np.diff(m.t_s)
    # A hold across a logging gap (between logs, a dropout) says nothing about the ESC.
    gap = dt > GAP_FACTOR * float(np.median(dt))
    n_changed = changes.sum(axis=1, dtype=np.int16)
    out = []
    for j in range(a.shape[1]):
        others = (n_changed - changes[:, j]) > 0
        held = ~changes[:, j] & ~gap
        edges = np.diff(np.concatenate([[0], held.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = m.t_s[ends] - m.t_s[starts]
        moving_cum = np.concatenate([[0], np.cumsum(others)])
        moving = moving_cum[ends] - moving_cum[starts]
        keep = (lengths >= min_s) & (a[starts, j] != 0) & (moving >= np.maximum(3, (ends - starts) // 10))
        out += [{"channel": j + 1, "t_s": float(m.t_s[s0]), "length_s": float(L)}
                for s0, L in zip(starts[keep], lengths[keep])]
    return sorted(out, key=lambda d: (d["t_s"], d["channel"]))


def finish_report(flight: Flight, rep: ImportReport, nominal_hz: dict[str, float] | None = None) -> Flight:
    """Add per-stream statistics and issues to ``rep`` and store it in the flight's meta."""
    nominal_hz = nominal_hz or {}
    issues: list[Issue] = list(flight.meta.issues)
    for name, s in flight.streams.items():
        sr = rep.streams.get(name) or StreamReport(0, 0.0, 0.0)
        fresh = stream_report(s, nominal_hz.get(name))
        for k in ("samples", "duration_s", "rate_hz", "gaps", "dropped_samples_est", "stale_channels"):
            setattr(sr, k, getattr(fresh, k))
        sr.nominal_hz = nominal_hz.get(name, sr.nominal_hz)
        rep.streams[name] = sr
        if sr.gaps:
            longest = max(g["length_s"] for g in sr.gaps)
            issues.append(Issue("gap", f"{len(sr.gaps)} gap(s) longer than {GAP_FACTOR:g}x the median period, "
                                       f"longest {longest:.3f} s", name))
        if sr.duplicates:
            issues.append(Issue("duplicate_stamps", f"{sr.duplicates} sample(s) with a repeated stamp dropped "
                                                    f"(first kept)", name))
        if sr.out_of_order:
            issues.append(Issue("out_of_order", f"{sr.out_of_order} out-of-order stamp(s) sorted into place", name))
        for axis, count in sr.saturation.items():
            if count:
                issues.append(Issue("saturation", f"{count} clipped sample(s) on {axis}", name))
        for st in sr.stale_channels:
            issues.append(Issue("stale_motor", f"motor {st['channel']} holds one value for {st['length_s']:.2f} s "
                                               f"from t = {st['t_s']:.2f} s while others change", name))
    for lost in rep.lost_bytes:
        issues.append(Issue("lost_bytes", f"bytes {lost['start']}..{lost['end']} lost: {lost['reason']}", "file"))
    if rep.truncated_tail_bytes:
        issues.append(Issue("truncated", f"last {rep.truncated_tail_bytes} byte(s) form an incomplete record", "file"))
    if rep.truncated_reason:
        issues.append(Issue("truncated", rep.truncated_reason, "file"))
    for gone in rep.missing_bytes:
        span = f"bytes {gone['start']}..{gone['end']}" if gone["end"] is not None else f"bytes from {gone['start']}"
        issues.append(Issue("truncated", f"{span} declared but missing: {gone['reason']}", "file"))
    for what, why in rep.unavailable.items():
        issues.append(Issue("unavailable", f"{what} unavailable because {why}", what))
    if rep.lost_bytes:
        rep.status = "malformed"
    elif rep.status != "malformed" and (rep.truncated_tail_bytes or rep.truncated_reason or rep.missing_bytes):
        rep.status = "truncated"
    return flight.with_meta(report=rep.to_dict(), issues=tuple(issues))
