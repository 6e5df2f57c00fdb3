"""Pipelines ask for the streams they need; a missing one is a MissingDataError that says what the log has."""

from __future__ import annotations

from qlog.errors import MissingDataError
from qlog.flight import Flight, Stream


def require_stream(flight: Flight, name: str, fields: tuple[str, ...] = ()) -> Stream:
    """The stream ``name`` of ``flight`` (with every field in ``fields`` present).

    Raises
    ------
    MissingDataError
        The stream or a field is missing. The message lists the flight's streams and, for logs
        with topics (ROS bags, MCAP), every topic with its message type, and how to map one.
    """
    s = flight.streams.get(name)
    missing = [f for f in fields if s is not None and getattr(s, f, None) is None]
    if s is not None and not missing:
        return s
    what = f"stream {name!r}" if s is None else f"{name}.{', '.join(missing)}"
    have = ", ".join(f"{k} ({len(v)} samples)" for k, v in flight.streams.items()) or "no streams"
    topics = dict(flight.meta.params.get("topics") or {})
    msg = f"{flight.meta.name or 'flight'}: needs {what}; it has {have}"
    if topics:
        listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items()))
        msg += f"; the log's topics: {listed}; map one with --map {name}=TOPIC"
    why = (flight.meta.report.get("unavailable") or {}).get(name)
    if why:
        msg += f" ({why})"
    raise MissingDataError(msg)
