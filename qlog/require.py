"""Pipelines ask for the streams they need; a missing one is a MissingDataError that says what the log has.

The one implementation is :meth:`qlog.flight.Flight.require` (and the typed accessors ``flight.imu``,
``flight.motors``, ...); :func:`require_stream` is its function form.
"""

from __future__ import annotations

from qlog.flight import Flight, Stream


def require_stream(flight: Flight, name: str, fields: tuple[str, ...] = ()) -> Stream:
    """``flight.require(name, *fields)``: the stream ``name`` with every field in ``fields`` present.

    Raises
    ------
    MissingDataError
        The stream or a field is missing; the message lists what the flight has.
    """
    return flight.require(name, *fields)
