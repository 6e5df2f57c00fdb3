"""What ``qlog info`` shows: a JSON-able description of a flight."""

from __future__ import annotations

from typing import Any

from qlog.flight import Flight


def describe(flight: Flight, path: str = "") -> dict[str, Any]:
    """Streams (rows, rate, duration, fields), integrity report and issues of a flight.

    Returns a JSON-able dict; times in s, rates in Hz.
    """
    t0, t1 = flight.t_range_s
    rep = dict(flight.meta.report)
    streams = {}
    for name, s in flight.streams.items():
        sr = (rep.get("streams") or {}).get(name, {})
        streams[name] = {
            "kind": s.kind, "rows": len(s), "rate_hz": round(s.rate_hz, 3),
            "nominal_hz": sr.get("nominal_hz"), "t_start_s": float(s.t_s[0]) if len(s) else None,
            "duration_s": round(s.duration_s, 6), "fields": list(s.arrays()), "attrs": dict(s.attrs),
            "gaps": len(sr.get("gaps", [])), "duplicates": sr.get("duplicates", 0),
            "out_of_order": sr.get("out_of_order", 0), "saturation": sr.get("saturation", {}),
            "stale_channels": sr.get("stale_channels", []),
        }
    return {
        "path": path, "name": flight.meta.name, "format": rep.get("format") or
        (flight.meta.sources[0].format if flight.meta.sources else "qlog flight"),
        "status": rep.get("status", "complete"), "duration_s": round(t1 - t0, 6), "t0_ns": flight.meta.t0_ns,
        "clock": flight.meta.clock, "sources": [s.to_dict() for s in flight.meta.sources],
        "vehicle": flight.meta.vehicle, "streams": streams, "segments": [list(s) for s in flight.meta.segments],
        "report": {k: v for k, v in rep.items() if k != "streams"},
        "issues": [i.to_dict() for i in flight.meta.issues],
    }
