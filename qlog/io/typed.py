"""A flight's streams as their own types, for the format writers.

``Flight.streams`` is typed ``Mapping[str, Stream]``; the writers need the fields of ``Imu``, ``Odometry``
and ``Motors``. ``Flight`` already refuses a stream whose class does not match its name's kind, so a
mismatch here is a programming error (``TypeError``), not bad data.
"""

from __future__ import annotations

from typing import TypeVar

from qlog.errors import MissingDataError
from qlog.flight import Flight, Stream

S = TypeVar("S", bound=Stream)


def stream_as(flight: Flight, name: str, cls: type[S]) -> S | None:
    """The stream ``name`` of ``flight`` as a ``cls``, or None if the flight has no stream of that name."""
    s = flight.get(name)
    if s is None:
        return None
    if not isinstance(s, cls):
        raise TypeError(f"stream {name!r} is a {type(s).__name__}, not a {cls.__name__}")
    return s


def require_as(flight: Flight, name: str, cls: type[S]) -> S:
    """The stream ``name`` of ``flight`` as a ``cls``; MissingDataError naming the streams there if absent."""
    s = stream_as(flight, name, cls)
    if s is None:
        raise MissingDataError(f"no stream {name!r} in the flight (streams: {', '.join(sorted(flight.streams))})")
    return s
