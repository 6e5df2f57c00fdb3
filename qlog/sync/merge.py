"""One flight from several recorders: streams on the primary's clock, every source recorded with its alignment.

::

    from qlog.io import load
    from qlog.sync.merge import merge_flights
    flight = merge_flights([load("flight.bin", vehicle="vehicle.toml"), load("odom.mcap")])
    flight.meta.sources[1].alignment     # method, offset_s, drift_ppm, sharpness, confidence, signals

The primary is the flight with the highest IMU rate (unless given); its ``t0_ns``, clock and
segments are the merged flight's. Every other flight is mapped by ``t' = (1 + drift) t + offset_s``
(:mod:`qlog.sync.align`). A stream name carried by several flights keeps its plain name on the
highest-rate copy (the primary's on a tie); the others get ``_<k>``, k the flight's 1-based
position with the primary first (``imu_2``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from qlog.clock import shift_flight
from qlog.errors import Issue
from qlog.flight import Flight, FlightMeta, Source
from qlog.sync.align import Alignment, align_flights
from qlog.timebase import map_time

ALIGN_MODES = ("auto", "none", "clock")
STATUS_ORDER = ("complete", "truncated", "malformed")
LOW_CONFIDENCE = 0.9
"""An automatic alignment below this confidence, or with an offset uncertainty above
:data:`UNCERTAIN_OFFSET_MS`, is accepted but reported as an Issue."""
UNCERTAIN_OFFSET_MS = 1.0


def merge_flights(flights: Sequence[Flight], align: str | float | Sequence[float] = "auto",
                  primary: int | None = None, *, min_overlap_s: float | None = None,
                  drift: bool | None = None) -> Flight:
    """Merge flights of one physical flight recorded by different recorders onto one clock.

    Parameters
    ----------
    flights : two or more flights (one alone is returned unchanged)
    align : how the other flights' clocks map onto the primary's:
        ``"auto"`` by content (:func:`qlog.sync.align.align_flights`: offset and drift);
        ``"none"`` each keeps its own ``t_s`` (no alignment, reported as an Issue);
        ``"clock"`` absolute stamps are comparable (offset = t0_ns difference);
        a float (or a string of one, as typed): the offset, s, of every other flight (its
        ``t_s = 0`` is at the primary's ``t_s = offset``); a sequence of floats: one offset per
        other flight, in order
    primary : index of the primary in ``flights`` (default: the highest IMU rate, else the
        highest stream rate; the first on a tie)
    min_overlap_s, drift : passed to :func:`~qlog.sync.align.align_flights` (``align="auto"``)

    Returns
    -------
    Flight
        The primary's ``t0_ns`` and clock; ``meta.sources`` lists every source with its
        ``offset_s`` and ``alignment`` dict (JSON-able); ``meta.report["merge"]`` maps each
        merged stream to its flight and original name.

    Raises
    ------
    qlog.sync.align.AlignmentError
        ``align="auto"`` and a flight cannot be aligned (no common signal, no overlap, no clear peak).
    """
    flights = list(flights)
    if not flights:
        raise ValueError("merge_flights needs at least one flight")
    if len(flights) == 1:
        return flights[0]
    ip = _primary_index(flights) if primary is None else int(primary)
    if not 0 <= ip < len(flights):
        raise ValueError(f"primary must be an index into the {len(flights)} flights, got {primary}")
    order = [ip] + [i for i in range(len(flights)) if i != ip]
    ordered = [flights[i] for i in order]
    alignments = _alignments(ordered, align, min_overlap_s, drift)
    shifted = [ordered[0]] + [shift_flight(f, a.offset_s, a.drift) if (a.offset_s or a.drift) else f
                              for f, a in zip(ordered[1:], alignments)]
    names = _stream_names(shifted)
    streams = {names[(k, n)]: s for k, f in enumerate(shifted) for n, s in f.streams.items()}
    return Flight(_meta(ordered, shifted, alignments, names), streams)


def _primary_index(flights: list[Flight]) -> int:
    def key(i: int) -> tuple[float, float]:
        f = flights[i]
        imu = max((s.rate_hz for s in f.streams.values() if s.kind == "imu"), default=0.0)
        return (imu, max((s.rate_hz for s in f.streams.values()), default=0.0))

    return max(range(len(flights)), key=lambda i: (key(i), -i))


def _alignments(ordered: list[Flight], align: str | float | Sequence[float], min_overlap_s: float | None,
                drift: bool | None) -> list[Alignment]:
    ref, others = ordered[0], ordered[1:]
    if isinstance(align, str) and align not in ALIGN_MODES:
        try:
            align = float(align)
        except ValueError:
            raise ValueError(f"align must be one of {', '.join(ALIGN_MODES)} or an offset in s, "
                             f"got {align!r}") from None
    if isinstance(align, str):
        if align == "auto":
            return [align_flights(ref, f, min_overlap_s=min_overlap_s, drift=drift) for f in others]
        if align == "none":
            return [Alignment("none", 0.0, 0.0, {"note": "no alignment: the streams keep their own clock's t_s"})
                    for _ in others]
        return [Alignment("clock", (f.meta.t0_ns - ref.meta.t0_ns) / 1e9, 0.0,
                          {"note": "absolute stamps taken as one clock", "source_clock": f.meta.clock,
                           "source_t0_ns": int(f.meta.t0_ns), "primary_t0_ns": int(ref.meta.t0_ns)})
                for f in others]
    offsets = [float(align)] * len(others) if isinstance(align, (int, float)) else [float(a) for a in align]
    if len(offsets) != len(others):
        raise ValueError(f"align gives {len(offsets)} offsets for {len(others)} flights to align")
    return [Alignment("given", o, 0.0, {"note": "offset given by the user"}) for o in offsets]


def _stream_names(flights: list[Flight]) -> dict[tuple[int, str], str]:
    """(flight position, stream name) -> merged name."""
    holders: dict[str, list[int]] = {}
    for k, f in enumerate(flights):
        for n in f.streams:
            holders.setdefault(n, []).append(k)
    taken = set(holders)
    out = {}
    for n, ks in holders.items():
        keep = max(ks, key=lambda k: (flights[k].streams[n].rate_hz, -k))
        for k in ks:
            if k == keep:
                out[(k, n)] = n
                continue
            new, extra = f"{n}_{k + 1}", 1
            while new in taken:
                new, extra = f"{n}_{k + 1}_{extra}", extra + 1
            taken.add(new)
            out[(k, n)] = new
    return out


def _meta(ordered: list[Flight], shifted: list[Flight], alignments: list[Alignment],
          names: dict[tuple[int, str], str]) -> FlightMeta:
    ref = ordered[0]
    sources = [dataclasses.replace(s, alignment={"method": "reference", "offset_s": 0.0, "drift_ppm": 0.0})
               if not s.alignment else s for s in _sources(ref, 0)]
    issues = list(ref.meta.issues)
    stream_reports: dict[str, Any] = {}
    flights_info = []
    params = dict(ref.meta.params)
    for k, (f, g) in enumerate(zip(ordered, shifted)):
        a = alignments[k - 1] if k else Alignment("reference", 0.0)
        label = _label(f, k)
        renamed = {n: names[(k, n)] for n in f.streams}
        if k:
            sources += [_aligned_source(s, a) for s in _sources(f, k)]
            issues += [dataclasses.replace(i, where=renamed.get(i.where) or f"{label}: {i.where or 'flight'}")
                       for i in f.meta.issues]
            issues += _alignment_issues(a, label)
            params[f"flight{k + 1}"] = dict(f.meta.params)
        for n, rep in (f.meta.report.get("streams") or {}).items():
            if n in renamed:
                stream_reports[renamed[n]] = _shift_report(rep, a) if k else rep
        flights_info.append({"flight": k + 1, "name": f.meta.name, "format": f.meta.report.get("format", ""),
                             "t0_ns": int(f.meta.t0_ns), "clock": f.meta.clock, "method": a.method,
                             "offset_s": a.offset_s, "drift_ppm": a.drift_ppm, "streams": renamed,
                             "report": {x: v for x, v in f.meta.report.items() if x != "streams"}})
    statuses = [f.meta.report.get("status", "complete") for f in ordered]
    report = {"format": "+".join(str(f.meta.report.get("format") or
                                     (f.meta.sources[0].format if f.meta.sources else "flight")) for f in ordered),
              "status": max(statuses, key=lambda s: STATUS_ORDER.index(s) if s in STATUS_ORDER else 0),
              "streams": stream_reports, "merge": {"primary": ref.meta.name, "flights": flights_info}}
    if "segmentation" in ref.meta.report:
        report["segmentation"] = ref.meta.report["segmentation"]
    segments = ref.meta.segments or next((g.meta.segments for g in shifted[1:] if g.meta.segments), ())
    return FlightMeta(t0_ns=ref.meta.t0_ns, clock=ref.meta.clock, name="+".join(_label(f, k) for k, f in
                                                                              enumerate(ordered)),
                      sources=tuple(sources), vehicle=next((f.meta.vehicle for f in ordered if f.meta.vehicle), None),
                      report=report, issues=tuple(issues), params=params, segments=segments)


def _sources(f: Flight, k: int) -> tuple[Source, ...]:
    """The flight's sources; an in-memory flight without any stands for itself."""
    return f.meta.sources or (Source(_label(f, k), "", "memory", "", ""),)


def _label(f: Flight, k: int) -> str:
    return f.meta.name or f"flight{k + 1}"


def _aligned_source(s: Source, a: Alignment) -> Source:
    """A source of an aligned flight; a source already aligned inside it gets the composed mapping."""
    inner_drift = 1e-6 * float(s.alignment.get("drift_ppm", 0.0)) if s.alignment else 0.0
    offset = (1.0 + a.drift) * s.offset_s + a.offset_s
    drift_ppm = 1e6 * ((1.0 + a.drift) * (1.0 + inner_drift) - 1.0)
    d = a.to_dict()
    if s.alignment and s.alignment.get("method") != "reference":
        d["via"] = dict(s.alignment)
    d.update(offset_s=offset, drift_ppm=drift_ppm)
    return dataclasses.replace(s, offset_s=offset, alignment=d)


def _alignment_issues(a: Alignment, label: str) -> list[Issue]:
    if a.method == "none":
        return [Issue("unaligned", f"{label} is not aligned: its streams keep their own clock's t_s", label)]
    if a.method != "cross-correlation":
        return []
    conf, std = a.details.get("confidence"), a.details.get("offset_std_ms")
    if (conf is not None and conf < LOW_CONFIDENCE) or (std is not None and std > UNCERTAIN_OFFSET_MS):
        return [Issue("alignment", f"{label} aligned with low certainty: offset {a.offset_s:+.6f} s "
                                   f"+- {std if std is not None else float('nan'):.2f} ms, confidence "
                                   f"{conf if conf is not None else float('nan'):.2f}", label)]
    return []


def _shift_report(rep: dict[str, Any], a: Alignment) -> dict[str, Any]:
    """A stream report with its gap and stale-channel times on the primary clock."""
    out = dict(rep)
    for key in ("gaps", "stale_channels"):
        if out.get(key):
            out[key] = [{**g, "t_s": float(map_time(g["t_s"], a.offset_s, a.drift))} if "t_s" in g else g
                        for g in out[key]]
    return out
