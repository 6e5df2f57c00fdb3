"""Rerun output of qlog: ``qlog view`` and every pipeline's ``--rerun out.rrd``.

Typical use::

    rec = log_flight(flight, vehicle=vehicle)                  # 3D + time series, column-wise
    log_spectrogram(rec, f_hz, t_s, psd_db, lines, aliased)    # any pipeline parts
    write_recording("flight.rrd", rec)                         # atomic .rrd with its blueprint

The default output is a file (headless, no viewer); ``spawn`` also streams to a native
viewer and ``web`` serves the web viewer on localhost. Open a file with ``rerun flight.rrd``
(files of the same flight merge: ``rerun flight.rrd spectrogram.rrd``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qlog.atomic import output_errors
from qlog.errors import FormatError, OutputError
from qlog.flight import Flight, Imu
from qlog.vehicle import Vehicle, load_vehicle
from qlog.viz.rerun_blueprint import make_blueprint
from qlog.viz.rerun_flight import log_flight
from qlog.viz.rerun_pipelines import (
    log_gap,
    log_model_prediction,
    log_notch_responses,
    log_spectrogram,
    log_spectrogram_result,
)
from qlog.viz.rerun_recording import PART_KINDS, Recording, new_recording, recording_id_for, rr

if TYPE_CHECKING:
    from rerun.chunk import Chunk

VIEWER_PORT = 9876
WEB_GRPC_PORT = 9877

__all__ = ["Recording", "log_flight", "log_gap", "log_model_prediction", "log_notch_responses", "log_spectrogram",
           "log_spectrogram_result", "make_blueprint", "new_recording", "recording_id_for", "view_flight", "write_recording"]


def write_recording(path: str | os.PathLike | None, rec: Recording, spawn: bool = False, web: bool = False,
                    append: bool = False, blueprint: Any = None, web_port: int | None = None,
                    grpc_port: int = WEB_GRPC_PORT, open_browser: bool = True) -> dict[str, Any]:
    """Write everything logged to ``rec`` (with its blueprint) and/or show it in a viewer.

    The file is written atomically: a temporary file beside ``path``, then ``os.replace``; an
    unwritable ``path`` raises :class:`qlog.errors.OutputError` and leaves an existing file as it was.
    Afterwards the recording's buffer is spent; log a new recording for new output.

    Parameters
    ----------
    path : output .rrd (None: viewer only, needs ``spawn`` or ``web``)
    rec : the recording
    spawn : also start a native viewer and stream to it
    web : also host a gRPC server on localhost and serve the web viewer connected to it
        (both live as long as this process)
    append : keep what an existing ``path`` holds, except the entity roots ``rec`` logs again,
        so pipelines can add their parts to one file; the blueprint covers every part.
        The file must hold the same recording (flight); else :class:`qlog.errors.FormatError`
    blueprint : layout to send (default :func:`make_blueprint` of the recording's parts)
    web_port : web viewer port (default Rerun's, 9090)
    grpc_port : port of the gRPC server the web viewer reads from
    open_browser : with ``web``, open the default browser on the viewer

    Returns
    -------
    dict : path, bytes, application_id, recording_id, parts, entities {path: rows on "time"},
        web_url (or None)
    """
    if path is None and not (spawn or web):
        raise ValueError("write_recording needs a path, spawn=True or web=True")
    parts = {k: list(v) for k, v in rec.parts.items()}
    rows = dict(rec.rows)
    kept: list[Chunk] = []
    target = Path(path) if path is not None else None
    if append and target is not None and target.exists():
        kept, old_parts, old_rows = _existing(target, rec)
        for kind, roots in old_parts.items():
            parts.setdefault(kind, [])[:0] = [r for r in roots if r not in parts.get(kind, [])]
        rows = {**old_rows, **rows}
    bp = blueprint if blueprint is not None else make_blueprint(parts, rows)
    sinks: list[Any] = []
    tmp = None
    if target is not None:
        tmp = _temporary_beside(target)
        try:
            sinks.append(rr.FileSink(str(tmp)))
        except RuntimeError as err:  # Rerun reports an unwritable file as "Failed to create file"
            tmp.unlink(missing_ok=True)
            raise OutputError(f"cannot write {target}: {' '.join(str(err).split())}") from err
    if spawn:
        rec.stream.spawn(port=VIEWER_PORT, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"))
    server = None
    if web:
        server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port)
        sinks.append(server)
    try:
        rec.stream.set_sinks(*sinks)
        rec.stream.send_blueprint(bp, make_active=True, make_default=True)
        if kept:
            rec.stream.send_chunks(kept)
        # Leaving the stream's context finalises file sinks (footer written) and keeps gRPC ones streaming.
        with rec.stream:
            pass
        if tmp is not None and target is not None:
            with output_errors(target):
                os.replace(tmp, target)
    finally:
        if tmp is not None and tmp.exists():
            tmp.unlink()
    if server is not None:
        rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=server.uri)
    if not (spawn or web):
        rec.stream.disconnect()
    return {"path": None if target is None else str(target), "bytes": target.stat().st_size if target else 0,
            "application_id": rec.application_id, "recording_id": rec.recording_id, "parts": parts,
            "entities": rows, "web_url": None if server is None else server.uri}


def _temporary_beside(target: Path) -> Path:
    """An empty temporary file in ``target``'s folder (created): the OS says now if it cannot be written."""
    with output_errors(target):
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name[:200]}.", suffix=".tmp", dir=target.parent)
        os.close(fd)
    return Path(tmp)


def _existing(path: Path, rec: Recording) -> tuple[list[Chunk], dict[str, list[str]], dict[str, int]]:
    """Chunks of ``path``'s recording not under a root that ``rec`` logs, with their parts and rows."""
    from rerun.chunk import RrdReader

    new_roots = [r for roots in rec.parts.values() for r in roots]

    def replaced(e: str) -> bool:
        return any(e == r or e.startswith(r + "/") for r in new_roots)

    try:
        reader = RrdReader(path)
        stores = reader.recordings()
        chunks = list(reader.stream()) if stores else []
    except RuntimeError as err:
        raise FormatError(path, f"cannot append to it: not a readable Rerun recording ({err})") from err
    if stores and stores[0].recording_id != rec.recording_id:
        raise FormatError(path, f"cannot append to it: it holds recording {stores[0].recording_id}, "
                                f"another flight than {rec.recording_id}; write a new file")
    kept: list[Chunk] = []
    rows: dict[str, int] = {}
    for chunk in chunks:
        entity = chunk.entity_path.strip("/")
        if entity.startswith("__") or replaced(entity):
            continue
        kept.append(chunk)
        rows[entity] = rows.get(entity, 0) + (0 if chunk.is_static else chunk.num_rows)
    return kept, _parts_of(rows), rows


def _parts_of(entities: dict[str, int]) -> dict[str, list[str]]:
    """Part roots recovered from entity paths written with the default prefixes."""
    parts: dict[str, list[str]] = {}
    for e in entities:
        head, _, rest = e.partition("/")
        kind = head if head in PART_KINDS else None
        if kind is None:
            continue
        nested = kind == "spectrogram" or (kind == "model" and rest.count("/") >= 1)
        root = f"{head}/{rest.split('/', 1)[0]}" if nested else head
        if root not in parts.setdefault(kind, []):
            parts[kind].append(root)
    return parts


def view_flight(flight: Flight, out_path: str | os.PathLike | None, vehicle: Vehicle | str | os.PathLike | None = None,
                spawn: bool = False, web: bool = False, notch: Imu | dict[str, np.ndarray] | None = None,
                residual: tuple[np.ndarray, np.ndarray] | None = None,
                recording_id: str | None = None) -> dict[str, Any]:
    """``qlog view``: the flight's 3D scene and time series in one .rrd with its layout.

    Parameters
    ----------
    flight : the flight
    out_path : output .rrd (None with ``spawn`` or ``web`` only)
    vehicle : a Vehicle or vehicle.toml path (default: the file named in ``flight.meta.vehicle``, if any)
    spawn, web : see :func:`write_recording`
    notch, residual : see :func:`qlog.viz.rerun_flight.log_flight`

    Returns
    -------
    dict : the :func:`write_recording` summary (entity paths, rows per entity, file size)
    """
    if isinstance(vehicle, (str, os.PathLike)):
        vehicle = load_vehicle(Path(vehicle))
    elif vehicle is None and flight.meta.vehicle and Path(flight.meta.vehicle).is_file():
        vehicle = load_vehicle(flight.meta.vehicle)
    rec = log_flight(flight, new_recording(flight, recording_id), vehicle=vehicle, notch=notch, residual=residual)
    return write_recording(out_path, rec, spawn=spawn, web=web)
