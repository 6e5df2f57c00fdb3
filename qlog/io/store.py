"""Saved flights: a ``NAME.qlog/`` directory of one Parquet file per stream plus manifest.json.

Layout (the one PX4's flight-review-rs uses)::

    NAME.qlog/
      manifest.json      schemas/manifest.schema.json
      imu.parquet        columns from schemas/flight.schema.json (t, gyro_x, ...)
      motors.parquet
      ...

Saving is atomic: until the new flight is complete, the old one stays loadable at its path, and a
save killed at any point leaves one or the other (the loader checks every file's row count and
SHA-256 against the manifest, so a partial flight never loads).

1. Every file is written and fsynced into a sibling temporary folder ``.NAME.<owner>.tmp``, the
   manifest last.
2. No flight at the path: the folder is renamed into place. On Linux an existing flight is swapped
   with it in one step (``renameat2(RENAME_EXCHANGE)``) and then deleted from the temporary name.
3. Where folders cannot be swapped (macOS, Windows, filesystems answering EINVAL such as NFS), the new
   stream files move into the existing flight folder under new names (``imu.<owner>.parquet``) and
   the manifest, which names the files it describes, is replaced by one file rename (atomic on every
   system); the old stream files are deleted after.

``<owner>`` is ``PID@HOST.START-RANDOM``. Each save first deletes the temporaries of its path whose
owner cannot still be running (its process is gone on this host, or it is older than
:data:`STALE_AFTER_S`), never those of a running save. Loading never deletes anything.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import hashlib
import json
import os
import platform
import re
import secrets
import shutil
import socket
import stat
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from qlog._version import __version__
from qlog.errors import Issue, OutputError, SchemaError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, Stream, kind_of
from qlog.jsonable import to_jsonable
from qlog.schema import field_columns, flight_schema

NAME = "flight"
MANIFEST = "manifest.json"
VERSION = 1

STALE_AFTER_S = 6 * 3600
"""A temporary this old is stale even if a process with its PID runs (PID reuse, another host)."""

_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:6]
_OWNER = r"(?P<owner>(?P<pid>\d+)@(?P<host>[0-9a-f]{6})\.(?P<t>\d+)-[0-9a-f]{6})"
_STAGED = re.compile(r"(?:\.manifest|\w+)\." + _OWNER + r"\.(?:parquet|tmp)")
"""Files an in-place save (step 3) stages inside a flight folder."""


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


def _checkpoint(step: str) -> None:
    """Called after every filesystem step of a save; the kill tests replace it to die at one step."""


def save_flight(flight: Flight, path: str | Path) -> Path:
    """Write ``flight`` to the directory ``path`` atomically, replacing a flight saved there.

    A symbolic link is followed: the flight is written where it points.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        ``path`` is a file or a folder that is not a saved flight (neither is touched), or the OS
        refused a step (a file where a folder is needed, a name too long, no permission, a full
        disk); nothing is left behind and an old flight at ``path`` is kept.
    SchemaError
        A stream has columns outside the flight schema (checked before anything is written).
    """
    dest = Path(path)
    for name, s in flight.streams.items():
        validate_stream_columns(name, s.columns().keys(), where=f"stream {name}")
    made: list[Path] = []
    try:
        target = Path(os.path.abspath(os.path.realpath(dest) if os.path.islink(dest) else dest))
        _make_parents(target.parent, made)
        existed = _check_target(target, dest)
        _remove_stale(target)
        owner = f"{os.getpid()}@{_HOST}.{int(time.time())}-{secrets.token_hex(3)}"
        tmp = target.parent / f".{_stem(target.name)}.{owner}.tmp"
        _write_and_commit(flight, tmp, target, existed, owner)
    except OSError as e:
        for d in reversed(made):  # folders this save created for nothing
            try:
                d.rmdir()
            except OSError:
                break
        raise OutputError.from_os(dest, e) from e
    return dest


def _make_parents(folder: Path, made: list[Path]) -> None:
    """``mkdir -p``, appending the folders it creates to ``made`` (outermost first)."""
    missing = []
    p = folder
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:  # made by someone else meanwhile, or a file (the error says so)
            if not d.is_dir():
                raise
            continue
        made.append(d)


def _check_target(target: Path, shown: Path) -> bool:
    """Whether something is at ``target`` that a save may replace: a flight or an empty folder.

    Raises
    ------
    OutputError
        A file, or a folder holding anything but a flight.
    """
    if not target.name:
        raise OutputError(f"cannot write {shown}: not a folder name")
    try:
        st = os.stat(target)  # also raises ENAMETOOLONG and ENOTDIR before anything is written
    except FileNotFoundError:
        return False
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{shown}: is a file, not a saved qlog flight; refusing to overwrite it")
    if detect(target) or _only_staged(target):
        return True
    raise OutputError(f"{shown}: exists and is not a saved qlog flight (no qlog manifest.json); "
                      "refusing to overwrite it")


def _only_staged(folder: Path) -> bool:
    """An empty folder, or one holding only files an interrupted in-place save staged."""
    return all(_STAGED.fullmatch(n) for n in os.listdir(folder))


def _stem(name: str) -> str:
    """``name`` as it appears in temporary names, shortened so that they stay under 255 bytes."""
    if len(os.fsencode(name)) <= 200:
        return name
    return name[:40] + "~" + hashlib.sha256(os.fsencode(name)).hexdigest()[:12]


def _write_and_commit(flight: Flight, tmp: Path, target: Path, existed: bool, owner: str) -> None:
    manifest = manifest_of(flight)
    os.mkdir(tmp)
    _checkpoint("temp_created")
    ours = True  # whether tmp holds something this save may delete
    try:
        for name, s in flight.streams.items():
            fname = f"{name}.parquet"
            pq.write_table(_table(s), tmp / fname, compression="zstd")
            _fsync_file(tmp / fname)
            arrays = s.arrays()
            widths = {a.shape[1] for a in arrays.values() if a.ndim == 2 and s.kind == "motors"}
            manifest["streams"][name] = {
                "file": fname, "kind": s.kind, "rows": len(s), "fields": list(arrays),
                "width": widths.pop() if widths else None, "attrs": to_jsonable(dict(s.attrs)),
                "sha256": _sha256(tmp / fname),
            }
            _checkpoint("stream_written")
        _write_json(tmp / MANIFEST, manifest)
        _fsync_dir(tmp)
        _checkpoint("manifest_written")
        if not existed:
            os.rename(tmp, target)  # fails (ENOTEMPTY, EEXIST) if another save got there meanwhile
            _checkpoint("renamed")
            _fsync_dir(target.parent)
        elif _swap(tmp, target):
            _checkpoint("swapped")
            _fsync_dir(target.parent)
            if not (detect(tmp) or _only_staged(tmp)):  # replaced by someone else since it was checked
                ours = False
                _swap_back(tmp, target)
                ours = True
                raise OutputError(f"{target}: replaced by something that is not a saved qlog flight "
                                  "during the save; left as it is")
        else:
            _commit_in_place(tmp, target, manifest, owner)
    finally:
        if ours:  # the new flight when the save failed, the old one after a swap, empty after step 3
            _rmtree(tmp)
    _checkpoint("done")


def _swap_back(tmp: Path, target: Path) -> None:
    """Put back a folder that is not ours; if that fails, move it out of the stale-temporary names."""
    try:
        if not _swap(tmp, target):
            raise OSError(errno.ENOTSUP, "cannot swap the folders back", str(tmp))
    except OSError:
        kept = target.with_name(f"{target.name}.kept-{tmp.name.rsplit('.', 2)[-2]}")
        try:
            os.rename(tmp, kept)
        except OSError:
            kept = tmp
        raise OutputError(f"{target}: replaced by something that is not a saved qlog flight during the save; "
                          f"that folder is now at {kept}") from None
    _fsync_dir(target.parent)


def _commit_in_place(tmp: Path, target: Path, manifest: dict[str, Any], owner: str) -> None:
    """Step 3: move the stream files into ``target`` under new names, then switch its manifest."""
    old = _manifest_files(target) or set()
    staged: list[Path] = []
    switched = False
    try:
        for name, info in manifest["streams"].items():
            fname = f"{name}.{owner}.parquet"
            os.rename(tmp / info["file"], target / fname)
            staged.append(target / fname)
            info["file"] = fname
            _checkpoint("stream_staged")
        staged.append(target / f".manifest.{owner}.tmp")
        _write_json(staged[-1], manifest)
        _fsync_dir(target)
        _checkpoint("manifest_staged")
        os.replace(staged[-1], target / MANIFEST)
        switched = True
        _checkpoint("manifest_switched")
        _fsync_dir(target)
    except BaseException:
        if not switched:
            for p in staged:
                _unlink(p)
        raise
    for fname in sorted(old - {info["file"] for info in manifest["streams"].values()}):
        _unlink(target / fname)
        _checkpoint("old_stream_removed")


def _manifest_files(folder: Path) -> set[str] | None:
    """The files a folder's manifest names (plain Parquet names only), or None if it has none."""
    try:
        streams = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))["streams"]
        files = {str(info["file"]) for info in streams.values()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return {f for f in files if _plain_name(f) and f.endswith(".parquet")}


def _remove_stale(target: Path) -> None:
    """Delete what killed saves of ``target`` left: temporary folders beside it whose owner cannot
    still be running; then, inside it, files the manifest does not name that were staged by a save
    whose temporary folder is gone (a save keeps that folder until it has finished), and stream files
    of an earlier manifest."""
    now = time.time()
    stem = _stem(target.name)
    temp = re.compile(re.escape(f".{stem}.") + _OWNER + r"\.tmp")
    for entry in list(os.scandir(target.parent)):
        m = temp.fullmatch(entry.name)
        if m and _stale(m, now):
            _rmtree(Path(entry.path))
            _checkpoint("stale_temp_removed")
    if not target.is_dir():
        return
    live = _manifest_files(target)
    names = os.listdir(target)
    if live is None and not all(_STAGED.fullmatch(n) for n in names):
        return  # not our folder, or a damaged manifest: leave everything for the user to look at
    for n in names:
        if n == MANIFEST or n in (live or ()):
            continue
        m = _STAGED.fullmatch(n)
        if m:
            orphan = not os.path.lexists(target.parent / f".{stem}.{m['owner']}.tmp")
        else:
            orphan = live is not None and _stream_file(n)
        if orphan:
            _unlink(target / n)
            _checkpoint("stale_file_removed")


def _stream_file(name: str) -> bool:
    """``imu.parquet``, ``motors_2.parquet``: a file an exchange or rename save wrote."""
    if not name.endswith(".parquet"):
        return False
    try:
        kind_of(name[: -len(".parquet")])
    except ValueError:
        return False
    return "." not in name[: -len(".parquet")]


def _stale(m: re.Match[str], now: float) -> bool:
    """Whether the save that made a temporary cannot still be running."""
    if now - int(m["t"]) > STALE_AFTER_S:
        return True
    if m["host"] != _HOST or os.name != "posix":  # a PID of another host; on Windows os.kill terminates
        return False
    pid = int(m["pid"])
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:  # EPERM: alive, another user's
        return False
    return False


def _plain_name(name: str) -> bool:
    return bool(name) and name not in (".", "..") and not any(c in name for c in "/\\\0")


def _rmtree(p: Path) -> None:
    if p.is_symlink() or p.is_file():
        _unlink(p)
    elif p.exists():
        shutil.rmtree(p, ignore_errors=True)


def _unlink(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def _write_json(path: Path, obj: dict[str, Any]) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=1, sort_keys=False, allow_nan=False)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDWR)  # Windows flushes only handles open for writing
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """Make renames in ``path`` durable (POSIX; Windows cannot open a folder for this)."""
    if os.name != "posix":
        return
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):  # some filesystems cannot
            raise
    finally:
        os.close(fd)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_SYS_RENAMEAT2 = {"x86_64": 316, "amd64": 316, "aarch64": 276, "arm64": 276}
_NO_EXCHANGE = {errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EPERM}
"""renameat2 errors meaning "cannot swap here" (old kernel, seccomp, filesystem) rather than a failure."""


@functools.cache
def _renameat2_call(use_libc: bool = True) -> Callable[[bytes, bytes, int], int] | None:
    """``renameat2(AT_FDCWD, a, AT_FDCWD, b, flags)`` through ctypes: glibc's wrapper (2.28+), else the
    raw system call on x86_64 and aarch64; None off Linux."""
    if sys.platform != "linux":
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    fn = getattr(libc, "renameat2", None) if use_libc else None
    if fn is not None:
        fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
        fn.restype = ctypes.c_int
        return lambda a, b, flags: fn(_AT_FDCWD, a, _AT_FDCWD, b, flags)
    nr = _SYS_RENAMEAT2.get(platform.machine().lower())
    syscall = getattr(libc, "syscall", None)
    if nr is None or syscall is None:
        return None
    syscall.restype = ctypes.c_long
    return lambda a, b, flags: syscall(ctypes.c_long(nr), ctypes.c_long(_AT_FDCWD), ctypes.c_char_p(a),
                                       ctypes.c_long(_AT_FDCWD), ctypes.c_char_p(b), ctypes.c_ulong(flags))


def _renameat2(src: Path, dst: Path, flags: int) -> None:
    """Raises OSError (ENOSYS where there is no renameat2)."""
    call = _renameat2_call()
    if call is None:
        raise OSError(errno.ENOSYS, "renameat2 is not available", str(src))
    if call(os.fsencode(src), os.fsencode(dst), flags) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), str(src), None, str(dst))


def _swap(a: Path, b: Path) -> bool:
    """Exchange two folders in one step; False where this system or filesystem cannot."""
    try:
        _renameat2(a, b, _RENAME_EXCHANGE)
    except OSError as e:
        if e.errno in _NO_EXCHANGE:
            return False
        raise
    return True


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
        if not isinstance(info.get("file"), str) or not _plain_name(info["file"]):
            raise SchemaError(f"{mpath}: stream {name}: file {info.get('file')!r} is not a plain file name")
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
