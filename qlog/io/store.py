"""Saved flights: a ``NAME.qlog/`` directory of one Parquet file per stream plus manifest.json.

Layout (the one PX4's flight-review-rs uses)::

    NAME.qlog/
      manifest.json      schemas/manifest.schema.json
      imu.parquet        columns from schemas/flight.schema.json (t, gyro_x, ...)
      motors.parquet
      ...

Writes are atomic: everything is written into a sibling temporary directory,
fsynced, then renamed into place; an interrupted save never leaves a
directory that loads as a valid flight (the manifest is written last and the
loader checks every file's row count and SHA-256 against it).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..errors import FormatError, Issue, SchemaError
from ..flight import STREAM_TYPES, Flight, FlightMeta, Source, Stream, kind_of
from ..jsonable import to_jsonable
from ..schema import field_columns, flight_schema

NAME = "flight"
MANIFEST = "manifest.json"
VERSION = 1


def detect(path: Path) -> bool:
    """A directory holding a qlog manifest."""
    m = Path(path) / MANIFEST
    if not m.is_file():
        return False
    try:
        return json.loads(m.read_text(encoding="utf-8")).get("schema") == "qlog.flight"
    except (OSError, ValueError):
        return False


def _table(s: Stream) -> pa.Table:
    cols = s.columns()
    return pa.table({k: pa.array(np.asarray(v, dtype=np.float64)) for k, v in cols.items()})


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_of(flight: Flight) -> dict[str, Any]:
    """The manifest dict (without per-file hashes) of a flight."""
    m = flight.meta
    return {
        "schema": "qlog.flight", "version": VERSION, "qlog_version": __version__, "name": m.name,
        "t0_ns": int(m.t0_ns), "clock": m.clock, "vehicle": m.vehicle,
        "sources": [s.to_dict() for s in m.sources], "report": to_jsonable(dict(m.report)),
        "issues": [i.to_dict() for i in m.issues], "params": to_jsonable(dict(m.params)),
        "segments": [list(map(float, s)) for s in m.segments], "streams": {},
    }


def save_flight(flight: Flight, path: str | Path) -> Path:
    """Write ``flight`` to the directory ``path`` atomically (replacing an existing flight).

    Returns the path written.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists() and not detect(dest):
        raise FormatError(dest, "exists and is not a saved qlog flight; refusing to overwrite")
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    os.chmod(tmp, 0o755)
    try:
        manifest = manifest_of(flight)
        for name, s in flight.streams.items():
            validate_stream_columns(name, s.columns().keys(), where=f"stream {name}")
            fname = f"{name}.parquet"
            pq.write_table(_table(s), tmp / fname, compression="zstd")
            arrays = s.arrays()
            widths = {a.shape[1] for a in arrays.values() if a.ndim == 2 and s.kind == "motors"}
            manifest["streams"][name] = {
                "file": fname, "kind": s.kind, "rows": len(s), "fields": list(arrays),
                "width": widths.pop() if widths else None, "attrs": to_jsonable(dict(s.attrs)),
                "sha256": _sha256(tmp / fname),
            }
        with open(tmp / MANIFEST, "w", encoding="utf-8") as fh:
            json.dump(manifest, fh, indent=1, sort_keys=False, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())
        _replace_dir(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _replace_dir(tmp: Path, dest: Path) -> None:
    """Rename tmp over dest; an old flight is moved aside first and removed after."""
    old = None
    if dest.exists():
        old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
        os.replace(dest, old)
    os.replace(tmp, dest)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    fd = os.open(dest.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def validate_stream_columns(name: str, columns, where: str) -> None:
    """Check a stream's flat columns against the flight schema.

    Raises
    ------
    SchemaError
        An unknown stream kind, a missing ``t`` column, or a column the schema does not define.
    """
    try:
        kind = kind_of(name)
    except ValueError as e:
        raise SchemaError(f"{where}: {e}") from e
    cols = list(columns)
    tcol = flight_schema()["time"]["column"]
    if not cols or cols[0] != tcol:
        raise SchemaError(f"{where}: first column must be {tcol!r}, found {cols[:1]}")
    allowed: set[str] = set()
    for f in flight_schema()["streams"][kind]["fields"]:
        width = sum(1 for c in cols if isinstance(f["columns"], str) and c.startswith(f["columns"].split("{")[0]))
        allowed.update(field_columns(kind, f["name"], max(width, 1)))
    extra = [c for c in cols[1:] if c not in allowed]
    if extra:
        raise SchemaError(f"{where}: column {extra[0]!r} is not in the {kind} schema")


def read(path: Path, options: Any = None) -> Flight:
    """Registry entry point: load a saved flight."""
    return load_flight(path)


def load_flight(path: str | Path) -> Flight:
    """Load a saved flight, validating the manifest and every stream file against it.

    Raises
    ------
    SchemaError
        Missing or damaged manifest, a stream file whose hash or row count differs, or columns
        outside the flight schema.
    """
    p = Path(path)
    mpath = p / MANIFEST
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except FileNotFoundError as e:
        raise SchemaError(f"{p}: no {MANIFEST}; not a saved qlog flight (or an interrupted save)") from e
    except (OSError, ValueError) as e:
        raise SchemaError(f"{mpath}: unreadable manifest ({e})") from e
    for key in ("schema", "version", "t0_ns", "streams", "sources"):
        if key not in manifest:
            raise SchemaError(f"{mpath}: manifest lacks {key!r}")
    if manifest["schema"] != "qlog.flight" or manifest["version"] != VERSION:
        raise SchemaError(f"{mpath}: schema {manifest['schema']!r} version {manifest['version']!r}; "
                          f"this qlog reads qlog.flight version {VERSION}")
    streams: dict[str, Stream] = {}
    for name, info in manifest["streams"].items():
        f = p / info["file"]
        where = f"{f}"
        if not f.is_file():
            raise SchemaError(f"{where}: listed in the manifest but missing")
        if _sha256(f) != info["sha256"]:
            raise SchemaError(f"{where}: content differs from the manifest (SHA-256 mismatch)")
        table = pq.read_table(f)
        if table.num_rows != info["rows"]:
            raise SchemaError(f"{where}: {table.num_rows} rows; the manifest says {info['rows']}")
        validate_stream_columns(name, table.column_names, where)
        streams[name] = _stream_from_table(name, info, table, where)
    meta = FlightMeta(
        t0_ns=int(manifest["t0_ns"]), clock=str(manifest.get("clock", "unknown")), name=str(manifest.get("name", "")),
        sources=tuple(Source.from_dict(s) for s in manifest["sources"]), vehicle=manifest.get("vehicle"),
        report=manifest.get("report", {}), issues=tuple(Issue.from_dict(i) for i in manifest.get("issues", [])),
        params=manifest.get("params", {}), segments=tuple(tuple(s) for s in manifest.get("segments", [])),
    )
    return Flight(meta, streams)


def _stream_from_table(name: str, info: dict[str, Any], table: pa.Table, where: str) -> Stream:
    cls = STREAM_TYPES[info["kind"]]
    tcol = flight_schema()["time"]["column"]
    kw: dict[str, Any] = {}
    for field in info["fields"]:
        width = info.get("width") or 1
        spec = next(s for s in flight_schema()["streams"][cls.kind]["fields"] if s["name"] == field)
        if not isinstance(spec["columns"], str):
            width = len(spec["columns"])
        cols = field_columns(cls.kind, field, width)
        missing = [c for c in cols if c not in table.column_names]
        if missing:
            raise SchemaError(f"{where}: column {missing[0]!r} of field {field} is missing")
        data = np.column_stack([table.column(c).to_numpy() for c in cols])
        kw[field] = data[:, 0] if len(cols) == 1 and not isinstance(spec["columns"], str) else data
    try:
        return cls(table.column(tcol).to_numpy(), attrs=info.get("attrs", {}), **kw)
    except ValueError as e:
        raise SchemaError(f"{where}: {e}") from e
