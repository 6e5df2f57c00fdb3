"""Importers: the FORMATS registry, content detection, and :func:`load`.

Each format module defines::

    NAME: str                        # registry key, e.g. "sdlog"
    def detect(path: Path) -> bool   # by content (magic bytes, folder layout), never by extension alone
    def read(path: Path, options: ImportOptions) -> Flight

Adding a format is adding one module and one line to ``FORMATS``.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from qlog.errors import FormatError, QlogError, UnknownFormatError
from qlog.flight import Flight
from qlog.io.segments import select_segment, with_segments
from qlog.vehicle import Vehicle, load_vehicle

FORMATS: dict[str, str] = {
    "flight": "qlog.io.store",
    "sdlog": "qlog.io.sdlog.reader",
    "ulog": "qlog.io.px4.ulog",
    "rosbag1": "qlog.io.ros.rosbag1",
    "rosbag2": "qlog.io.ros.rosbag2",
    "mcap": "qlog.io.ros.mcap",
    "blackbox": "qlog.io.blackbox.reader",
    "dataflash": "qlog.io.dataflash.reader",
}
"""Format name -> module implementing detect/read. Checked in order; ``flight`` (a saved .qlog) first."""


@dataclass(frozen=True)
class ImportOptions:
    """Options shared by importers.

    vehicle : the vehicle model (gives IMU scales for raw-LSB formats)
    gyro_scale, accel_scale : override the vehicle's [imu] scales (rad/s, m/s^2 per LSB)
    mapping : stream name -> topic/field override (``{"imu": "/topic"}``)
    """

    vehicle: Vehicle | None = None
    gyro_scale: float | None = None
    accel_scale: float | None = None
    mapping: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)


def format_module(name: str) -> ModuleType:
    """The module of a registered format (imported lazily)."""
    return importlib.import_module(FORMATS[name])


def detect(path: str | Path) -> str:
    """Name of the format whose content matches ``path``.

    Raises
    ------
    FormatError
        The path does not exist, is empty, unreadable, or not a regular file or folder (:func:`check_source`).
    UnknownFormatError
        No registered format recognises it.
    """
    p = Path(path)
    check_source(p)
    for name in FORMATS:
        mod = format_module(name)
        try:
            found = mod.detect(p)
        except (OSError, ValueError):  # detection is best effort: unreadable as this format
            found = False
        if found:
            return name
    raise UnknownFormatError(f"{p}: not a recognised flight log (tried {', '.join(FORMATS)})")


_SPECIAL = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
            (stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISSOCK, "a socket"))


def check_source(path: str | Path, what: str = "a log file or folder", folder_ok: bool = True) -> None:
    """Refuse, before anything opens it, a source that is not a readable regular file or folder.

    A FIFO or ``/dev/zero`` would block or read forever; they are recognised from ``stat`` alone.
    ``what`` names the expected input in the message; ``folder_ok=False`` refuses folders too.

    Raises
    ------
    FormatError
        The path does not exist, is a device, FIFO or socket, is an empty file, or cannot be read.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise FormatError(p, "no such file or directory") from None
    except OSError as e:
        raise FormatError(p, f"cannot be read ({e.strerror or type(e).__name__})") from e
    if stat.S_ISDIR(st.st_mode):
        if not folder_ok:
            raise FormatError(p, f"expected {what}, found a folder")
        if not os.access(p, os.R_OK | os.X_OK):
            raise FormatError(p, "folder cannot be read (permission denied)")
        return
    if not stat.S_ISREG(st.st_mode):
        kind = next((label for test, label in _SPECIAL if test(st.st_mode)), "not a regular file")
        raise FormatError(p, f"expected {what}, found {kind}")
    if st.st_size == 0:
        raise FormatError(p, "file is empty")
    try:
        with open(p, "rb"):
            pass
    except OSError as e:
        raise FormatError(p, f"cannot be read ({e.strerror or type(e).__name__})") from e


def sha256_of(path: str | Path) -> str:
    """SHA-256 of a file, or of a folder's files in sorted order."""
    p = Path(path)
    h = hashlib.sha256()
    files = sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else [p]
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def load(path: str | Path, vehicle: str | Path | Vehicle | None = None, gyro_scale: float | None = None,
         accel_scale: float | None = None, mapping: Mapping[str, str] | None = None,
         format: str | None = None, segment: int | None = None, **extra: Any) -> Flight:
    """Import any supported source into a normalized :class:`~qlog.flight.Flight`.

    Parameters
    ----------
    path : file or folder (SD log, saved ``.qlog`` flight, ...)
    vehicle : vehicle.toml path or a loaded :class:`~qlog.vehicle.Vehicle`
    gyro_scale, accel_scale : raw LSB -> rad/s and m/s^2, overriding the vehicle's [imu]
    mapping : stream -> topic overrides
    format : skip detection and use this registered format
    segment : keep only flight segment N (1-based, take-off to landing); None keeps the whole log

    Raises
    ------
    QlogError
        Bad, damaged beyond recovery, or unrecognised data (one-line message).
    """
    p = Path(path)
    veh = load_vehicle(vehicle) if isinstance(vehicle, (str, Path)) else vehicle
    if format is not None:
        check_source(p)
    name = format or detect(p)
    if name not in FORMATS:
        raise QlogError(f"unknown format {name!r}; known: {', '.join(FORMATS)}")
    opts = ImportOptions(vehicle=veh, gyro_scale=gyro_scale, accel_scale=accel_scale,
                         mapping=dict(mapping or {}), extra=extra)
    flight = format_module(name).read(p, opts)
    if veh is not None and flight.meta.vehicle is None:
        flight = flight.with_meta(vehicle=veh.source or None)
    flight = with_segments(flight)
    return flight if segment is None else select_segment(flight, segment)
