"""qlog: quadrotor flight-log analysis and offline model fitting.

The library is the product; ``qlog.cli`` is a thin adapter over it::

    import qlog
    flight = qlog.load("flight.bin", vehicle="vehicle.toml")   # any importable source
    qlog.save(flight, "flight.qlog")
"""

from __future__ import annotations

from qlog._numba_cache import configure as _configure_numba

_configure_numba()  # before any kernel module is imported: numba picks cache folders while decorating

from qlog._version import __version__
from qlog.errors import FormatError, Issue, QlogError, SchemaError, UnknownFormatError, VehicleError
from qlog.flight import Battery, Flight, FlightMeta, Imu, Motors, Odometry, Reference, Source, Stream, Thrust


def load(path, **options) -> Flight:
    """Import any supported source (or a saved ``.qlog`` flight). See :func:`qlog.io.load`."""
    from qlog.io import load as _load
    return _load(path, **options)


def save(flight: Flight, path) -> None:
    """Save a flight atomically as a ``NAME.qlog/`` directory. See :func:`qlog.io.store.save_flight`."""
    from qlog.io.store import save_flight
    save_flight(flight, path)


__all__ = [
    "Battery", "Flight", "FlightMeta", "FormatError", "Imu", "Issue", "Motors", "Odometry", "QlogError",
    "Reference", "SchemaError", "Source", "Stream", "Thrust", "UnknownFormatError", "VehicleError",
    "__version__", "load", "save",
]
