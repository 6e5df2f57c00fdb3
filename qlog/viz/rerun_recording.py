"""A qlog Rerun recording: the rerun stream plus what was logged to it, part by part.

Every time series goes through :meth:`Recording.send` (``rr.send_columns``, one call per
block of rows, never one ``rr.log`` per sample) on the single timeline ``"time"``: a
duration in seconds equal to the flight's ``t_s``.
"""

from __future__ import annotations

import hashlib
import re
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.errors import MissingDependencyError
from qlog.flight import Flight

try:
    import rerun as rr
except ImportError as err:  # pragma: no cover - rerun-sdk is a declared dependency
    raise MissingDependencyError("Rerun output needs rerun-sdk: pip install 'rerun-sdk>=0.41'") from err

APPLICATION_ID = "qlog"
TIMELINE = "time"
MAX_ROWS_PER_CHUNK = 1 << 17
"""Rows per send_columns call: ~65 s at 2 kHz, so a viewer can load a long flight lazily."""

PART_KINDS = ("flight", "spectrogram", "notch", "model", "gap")

TURBO = np.array([[0.19, 0.07, 0.23], [0.27, 0.50, 0.98], [0.10, 0.90, 0.60], [0.85, 0.85, 0.20],
                  [0.96, 0.35, 0.10], [0.48, 0.02, 0.01]])
MAGMA = np.array([[0.00, 0.00, 0.02], [0.23, 0.06, 0.44], [0.55, 0.16, 0.51], [0.87, 0.29, 0.41],
                  [0.99, 0.62, 0.36], [0.99, 0.99, 0.75]])
AXIS_COLOURS = ((230, 80, 80), (80, 190, 80), (80, 130, 240))
SERIES_COLOURS = ((0, 229, 255), (255, 79, 216), (182, 255, 59), (255, 176, 0), (255, 59, 59),
                  (143, 125, 255), (255, 255, 255), (59, 255, 157))


@dataclass
class Recording:
    """A Rerun recording stream and the bookkeeping qlog needs to lay it out.

    Attributes
    ----------
    stream : rr.RecordingStream
        Buffers everything until :func:`qlog.viz.rerun_log.write_recording` attaches the sinks.
    application_id, recording_id : str
        Recordings with the same ids merge when opened together in the viewer.
    parts : dict
        Part kind ("flight", "spectrogram", "notch", "model", "gap") -> entity roots logged.
    rows : dict
        Entity path -> rows logged on the ``time`` timeline (0 for static-only entities).
    """

    stream: rr.RecordingStream
    application_id: str
    recording_id: str
    parts: dict[str, list[str]] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)

    def add_part(self, kind: str, root: str) -> None:
        """Register an entity root under a part kind (once)."""
        if kind not in PART_KINDS:
            raise ValueError(f"part kind must be one of {PART_KINDS}, got {kind!r}")
        roots = self.parts.setdefault(kind, [])
        if root not in roots:
            roots.append(root)

    def send(self, path: str, t_s: np.ndarray, columns_for: Any) -> None:
        """Send rows at times ``t_s`` (s), in blocks of at most ``MAX_ROWS_PER_CHUNK``.

        ``columns_for(i0, i1)`` returns the component columns of rows ``i0:i1``.
        """
        t_s = np.asarray(t_s, dtype=np.float64)
        for i0 in range(0, t_s.size, MAX_ROWS_PER_CHUNK):
            i1 = min(i0 + MAX_ROWS_PER_CHUNK, t_s.size)
            self.stream.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t_s[i0:i1])],
                                     columns=columns_for(i0, i1))
        self.rows[path] = self.rows.get(path, 0) + int(t_s.size)

    def send_scalars(self, path: str, t_s: np.ndarray, values: np.ndarray, names: Sequence[str],
                     colours: Sequence[Sequence[int]] | None = None, widths: Sequence[float] | None = None) -> None:
        """A time series entity: values (N,) or (N, k) plus its static legend (names, colours)."""
        v = np.asarray(values, dtype=np.float64)
        v2 = v.reshape(v.shape[0], -1)
        if len(names) != v2.shape[1]:
            raise ValueError(f"{path}: {v2.shape[1]} series but {len(names)} names")
        style: dict[str, Any] = {"names": list(names)}
        if colours is not None:
            style["colors"] = [list(c) for c in colours]
        if widths is not None:
            style["widths"] = list(widths)
        self.log_static(path, rr.SeriesLines(**style))
        self.send(path, t_s, lambda i0, i1: rr.Scalars.columns(scalars=v2[i0:i1]))

    def log_static(self, path: str, *archetypes: Any) -> None:
        """Log archetypes once, without time (geometry, legends, documents)."""
        self.stream.log(path, *archetypes, static=True)
        self.rows.setdefault(path, 0)

    def entities_under(self, root: str) -> list[str]:
        """Logged entity paths equal to or below ``root``."""
        return [p for p in self.rows if p == root or p.startswith(root + "/")]


def path_part(name: Any) -> str:
    """A name as one entity-path part: runs of characters other than letters, digits, '_', '-', '.' -> '_'."""
    part = re.sub(r"[^\w.\-]+", "_", str(name)).strip("_")
    if not part:
        raise ValueError(f"{name!r} is not usable as an entity name")
    return part


def recording_id_for(flight: Flight | None) -> str:
    """A recording id derived from the flight (name, t0_ns, source hashes), random without one.

    The same flight always gets the same id, so the .rrd files that ``qlog view`` and the
    pipelines' ``--rerun`` write for it merge into one recording when opened together.
    """
    if flight is None:
        return str(uuid.uuid4())
    key = "|".join([flight.meta.name, str(flight.meta.t0_ns), *(s.sha256 for s in flight.meta.sources)])
    return str(uuid.UUID(bytes=hashlib.sha256(key.encode()).digest()[:16]))


def new_recording(flight: Flight | None = None, recording_id: str | None = None,
                  application_id: str = APPLICATION_ID) -> Recording:
    """A new buffered recording; nothing is written until ``write_recording``.

    Parameters
    ----------
    flight : the flight the recording shows; sets the recording id (see :func:`recording_id_for`)
    recording_id : explicit id (overrides the flight's)
    application_id : the viewer groups recordings (and remembers layouts) by this
    """
    rid = recording_id or recording_id_for(flight)
    stream = rr.RecordingStream(application_id, recording_id=rid, send_properties=True)
    if flight is not None and flight.meta.name:
        stream.send_recording_name(flight.meta.name)
    return Recording(stream=stream, application_id=application_id, recording_id=rid)


def colormap(x: np.ndarray, anchors: np.ndarray = TURBO) -> np.ndarray:
    """RGB uint8 (..., 3) of values x in [0, 1] (clipped; NaN -> 0) by linear interpolation of anchors."""
    x = np.nan_to_num(np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0))
    grid = np.linspace(0.0, 1.0, len(anchors))
    rgb = np.stack([np.interp(x, grid, anchors[:, c]) for c in range(3)], axis=-1)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def decimate_index(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample at or after each tick of a ``rate_hz`` grid (all if slower)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.size < 2 or rate_hz <= 0:
        return np.arange(t_s.size)
    grid = np.arange(t_s[0], t_s[-1], 1.0 / rate_hz)
    idx = np.unique(np.searchsorted(t_s, grid))
    return idx[idx < t_s.size]


def require_rows(name: str, t_s: np.ndarray, arrays: Iterable[tuple[str, np.ndarray | None]],
                 width: int | None = None) -> None:
    """ValueError unless every array is (N,) or (N, width) with N = len(t_s)."""
    n = np.asarray(t_s).shape[0]
    for label, a in arrays:
        if a is None:
            continue
        a = np.asarray(a)
        if a.shape[0] != n or (width is not None and a.shape[1:] != (width,)):
            want = f"({n}, {width})" if width is not None else f"({n}, ...)"
            raise ValueError(f"{name}: {label} has shape {a.shape}; expected {want}")
