"""SD-card logs of the in-house firmware (thesis Appendix A.2.1): detect, read, write.

A log is a stream of C structs, each starting with a type byte: type 1 (imu:
u64 microseconds since boot, int16 gyro[3], int16 accel[3]) and type 2 (rpm:
uint16 commanded RPM[4], stamped with the preceding type 1's time). Record
layouts and their meaning come from ``schemas/sdlog.records.json`` (or a
user's copy, ``record_schema=PATH``); packing and byte order are detected.
Files are read in chunks of :data:`CHUNK_BYTES`; record boundaries, losses
and resynchronisation are found by :mod:`qlog.io.sdlog.scan`.
"""

from __future__ import annotations

import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from io import BufferedIOBase
from pathlib import Path

import numpy as np

from qlog.errors import FormatError, QlogError
from qlog.flight import Flight
from qlog.io import ImportOptions
from qlog.io.sdlog.assemble import assemble_flight
from qlog.io.sdlog.buffer import padding
from qlog.io.sdlog.decode import Decoded
from qlog.io.sdlog.layout import Layout, RecordSchema, load_record_schema
from qlog.io.sdlog.scan import ChunkResult, ScanState, margin, scan_chunk
from qlog.io.sdlog.writer import write_sdlog

NAME = "sdlog"
CHUNK_BYTES = 16 << 20
HEAD_BYTES = 1 << 18
DETECT_BYTES = 4096
FOREIGN_MAGIC = (b"ULog", b"#ROSBAG", b"\x89MCAP", b"H Product:", b"SQLite format 3\x00", b"\xa3\x95")
"""Starts of other formats' files (ULog, ROS 1 bag, MCAP, Betaflight, rosbag2, ArduPilot): never sdlog."""

__all__ = ["NAME", "detect", "read", "write_sdlog"]


def detect(path: str | Path) -> bool:
    """Whether ``path`` is a regular file whose first records parse consistently under some layout.

    Needs ``run_records`` consistent records from byte 0 (or, for a tiny file,
    the whole file with at least two stamped records).
    """
    p = Path(path)
    try:
        if not p.is_file():
            return False
        with open(p, "rb") as fh:
            head = fh.read(DETECT_BYTES)
            final = not fh.read(1)
    except OSError:
        return False
    if not head or head.startswith(FOREIGN_MAGIC):
        return False
    for lay in load_record_schema().all_layouts():
        res, buf = _scan_head(head, lay, final)
        pos = res.positions()
        losses = [a for a, b, _ in res.lost if b > a]
        if not pos.size or pos[0] != 0:
            continue
        run = pos[pos < min(losses)] if losses else pos
        if run.size >= lay.checks.run_records:
            return True
        if final and not losses and not res.tail and np.count_nonzero(lay.timed_lut[buf[run]]) >= 2:
            return True
    return False


def read(path: str | Path, options: ImportOptions) -> Flight:
    """Import an SD log.

    Parameters
    ----------
    path : the log file
    options : scales (``gyro_scale``/``accel_scale``, else the vehicle's [imu]);
        ``extra["record_schema"]`` names a record schema file to use instead of the built-in one

    Returns
    -------
    Flight
        streams ``imu`` (gyro rad/s, accel m/s^2, body FLU) and ``motors``
        (commanded RPM); the import report in ``meta.report``.

    Raises
    ------
    FormatError
        Empty file, or no consistent records under any layout (one line).
    QlogError
        A scale is missing (the message names the flag and the vehicle key).
    """
    p = Path(path)
    schema = load_record_schema(options.extra.get("record_schema"))
    try:
        with open(p, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise FormatError(p, "file is empty; expected SD-log records")
            scales = resolve_scales(p, schema, options)
            head = fh.read(HEAD_BYTES)
            layout, note = choose_layout(p, head, len(head) >= size, schema)
            fh.seek(0)
            decoded = scan_file(fh, layout, scales)
    except OSError as e:
        raise FormatError(p, f"cannot read ({e.strerror or e})") from e
    decoded.notes.insert(0, note)
    return assemble_flight(p, decoded, layout, scales, options)


def resolve_scales(path: Path, schema: RecordSchema, options: ImportOptions) -> dict[str, float]:
    """Scale by key (``gyro_scale``, ...) of every mapped field that needs one: options, then vehicle."""
    out: dict[str, float] = {}
    for rec in schema.records:
        for fm in rec.mapping:
            key = fm.scale
            if key is None or key in out:
                continue
            value = getattr(options, key, None)
            if value is None:
                value = options.extra.get(key)
            if value is None and options.vehicle is not None:
                value = getattr(options.vehicle, key, None)
            if value is None:
                raise QlogError(f"{path}: no {key.replace('_', ' ')} for the raw {rec.name}.{fm.record_field} "
                                f"values; pass --{key.replace('_', '-')} or set [imu] {key} in the vehicle file")
            try:
                value = float(value)
            except (TypeError, ValueError) as e:
                raise QlogError(f"{path}: {key} must be a number, got {value!r}") from e
            if not (np.isfinite(value) and value > 0):
                raise QlogError(f"{path}: {key} must be finite and > 0, got {value}")
            out[key] = value
    return out


def choose_layout(path: Path, head: bytes, final: bool, schema: RecordSchema) -> tuple[Layout, str]:
    """The layout under which the head of the file parses best, and a note saying so.

    Raises
    ------
    FormatError
        No layout finds a run of consistent records.
    """
    scores = []
    for lay in schema.all_layouts():
        res, buf = _scan_head(head, lay, final)
        scores.append((int(lay.size_lut[buf[res.positions()]].sum()), lay))
    best, lay = max(scores, key=lambda s: s[0])
    if best == 0:
        names = ", ".join(s[1].name for s in scores)
        raise FormatError(path, f"not an SD log: no run of {schema.checks.run_records} consistent records "
                                f"under any layout ({names})", offset=0)
    others = ", ".join(f"{s[1].name} {s[0]}" for s in scores if s[1] is not lay)
    return lay, f"layout {lay.name}: its records cover {best} of the first {len(head)} bytes ({others})"


def _scan_head(head: bytes, lay: Layout, final: bool) -> tuple[ChunkResult, np.ndarray]:
    buf = np.empty(len(head) + padding(lay), dtype=np.uint8)
    buf[:len(head)] = np.frombuffer(head, dtype=np.uint8)
    return scan_chunk(buf, len(head), 0, lay, final, ScanState()), buf


def scan_file(fh: BufferedIOBase, layout: Layout, scales: dict[str, float],
              chunk_bytes: int | None = None) -> Decoded:
    """Scan and decode a whole file in chunks of ``chunk_bytes`` (default :data:`CHUNK_BYTES`).

    The unfinished end of each chunk is carried over to the next; the file's
    SHA-256 is computed on a second thread from the same reads.
    """
    chunk = max(int(chunk_bytes or CHUNK_BYTES), 4 * margin(layout))
    buf = np.empty(chunk + margin(layout) + padding(layout), dtype=np.uint8)
    view = buf.data  # a memoryview of the array's bytes
    sha = hashlib.sha256()
    state = ScanState()
    decoded = Decoded(layout, os.fstat(fh.fileno()).st_size, scales)
    base = have = 0
    with ThreadPoolExecutor(max_workers=1) as hasher:  # hashlib releases the GIL: hash while scanning
        while True:
            want = chunk + margin(layout) - have
            got = _read_into(fh, view[have:have + want])
            hashed = hasher.submit(sha.update, view[have:have + got])
            n = have + got
            final = got < want
            res = scan_chunk(buf, n, base, layout, final, state)
            decoded.add_chunk(buf, res, base + (n if final else res.carry))
            hashed.result()
            if final:
                break
            keep = n - res.carry
            buf[:keep] = buf[res.carry:n].copy()
            base, have = base + res.carry, keep
    decoded.sha256 = sha.hexdigest()
    decoded.t_first = state.t_first
    return decoded


def _read_into(fh: BufferedIOBase, view: memoryview) -> int:
    got = 0
    while got < len(view):
        k = fh.readinto(view[got:])
        if not k:
            break
        got += k
    return got
