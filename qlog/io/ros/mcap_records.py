"""MCAP record framing on raw bytes: opcodes, message positions in a chunk, decompression, resync.

The reader (:mod:`qlog.io.ros.mcap`) walks the file with these; nothing here knows about topics or
the import report. Layouts: https://mcap.dev/spec (an opcode byte, a little-endian u64 length, the body).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from qlog.errors import MissingDependencyError
from qlog.io.ros.cdr import _gather_typed

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 1, 2, 3, 4
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 5, 6, 7
OP_CHUNK_INDEX, OP_STATISTICS = 8, 11
OP_DATA_END = 0x0F
SUMMARY_OPS = frozenset({OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, 10, OP_STATISTICS, 13, 14})
"""Records allowed between the data end record and the footer (schema ... summary offset)."""
MAX_OPCODE = 0x0F


def from_index(buf: np.ndarray, index: list[tuple[int, np.ndarray, np.ndarray]],
               channels: dict[int, Any]) -> tuple[np.ndarray, ...] | None:
    """Message positions from a chunk's message index, checked against the records; None if they disagree.

    Within a channel, messages keep their order in the chunk (index entries are sorted by offset).
    """
    if any(cid not in channels for cid, _, _ in index):
        return None
    chan = np.concatenate([np.full(o.size, cid, np.int64) for cid, _, o in index])
    times = np.concatenate([t for _, t, _ in index])
    offs = np.concatenate([o for _, _, o in index])
    order = np.argsort(offs, kind="stable")
    chan, times, offs = chan[order], times[order], offs[order]
    n = buf.size
    if offs.size and (offs.min() < 0 or offs.max() + 31 > n):
        return None
    safe = np.clip(offs, 0, max(n - 31, 0))
    length = _gather_typed(buf, safe + 1, "<u8", 1)[:, 0].astype(np.int64)
    ok = ((buf[safe] == OP_MESSAGE) & (length >= 22) & (safe + 9 + length <= n)
          & (_gather_typed(buf, safe + 9, "<u2", 1)[:, 0] == chan)
          & (_gather_typed(buf, safe + 15, "<u8", 1)[:, 0].astype(np.int64) == times))
    if not ok.all():
        return None
    return chan, times, offs + 31, length - 22


MAX_CHUNK_BYTES = 1 << 32
"""A chunk claiming to decompress to more than this is damage, not data."""


def decompress(rec: Any) -> bytes:
    if rec.uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f"implausible uncompressed size {rec.uncompressed_size}")
    if rec.compression in ("", "none"):
        return rec.data
    if rec.compression == "zstd":
        try:
            import zstandard
        except ImportError as e:
            raise MissingDependencyError("zstd-compressed MCAP chunks need the 'zstandard' package") from e
        return zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)
    if rec.compression == "lz4":
        try:
            import lz4.frame
        except ImportError as e:
            raise MissingDependencyError("lz4-compressed MCAP chunks need the 'lz4' package") from e
        return lz4.frame.decompress(rec.data)
    raise ValueError(f"unknown compression {rec.compression!r}")


def walk_records(buf: np.ndarray) -> tuple[tuple[np.ndarray, ...], list[tuple[int, int, int]], int | None]:
    """Locate the records of an uncompressed chunk.

    Returns
    -------
    messages : (channel_id, log_time_ns, data_start, data_size) int64 arrays
    others : (opcode, body_offset, body_length) of non-message records
    broken : offset where the record framing stops making sense, or None
    """
    n = buf.size
    pos = 0
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    others: list[tuple[int, int, int]] = []
    broken = None
    while pos < n:
        if pos + 9 > n:
            broken = pos
            break
        op = int(buf[pos])
        (length,) = struct.unpack_from("<Q", buf.data, pos + 1)
        if op == 0 or op > MAX_OPCODE or pos + 9 + length > n:
            broken = pos
            break
        if op == OP_MESSAGE and length >= 22:
            stride = 9 + length
            run = run_length(buf, pos, stride, length)
            parts.append((pos + stride * np.arange(run, dtype=np.int64), np.full(run, length, np.int64)))
            pos += stride * run
        else:
            others.append((op, pos + 9, int(length)))
            pos += 9 + length
    if parts:
        starts = np.concatenate([p[0] for p in parts]) if len(parts) > 1 else parts[0][0]
        lengths = np.concatenate([p[1] for p in parts]) if len(parts) > 1 else parts[0][1]
        chan = _gather_typed(buf, starts + 9, "<u2", 1)[:, 0].astype(np.int64)
        log_time = _gather_typed(buf, starts + 15, "<u8", 1)[:, 0].astype(np.int64)
        msgs = (chan, log_time, starts + 31, lengths - 22)
    else:
        e = np.zeros(0, np.int64)
        msgs = (e, e, e, e)
    return msgs, others, broken


def run_length(buf: np.ndarray, pos: int, stride: int, length: int) -> int:
    """How many consecutive message records of this length start at pos (at least 1).

    Probes a few records one by one (runs are short when channels interleave), then gallops with
    vectorised checks (one channel per chunk gives one run per chunk).
    """
    avail = (buf.size - pos) // stride
    run = 1
    while run < min(avail, 8):
        at = pos + stride * run
        if buf[at] != OP_MESSAGE or struct.unpack_from("<Q", buf.data, at + 1)[0] != length:
            return run
        run += 1
    k = 16
    while run < avail:
        k = min(k, avail - run)
        ats = pos + stride * (run + np.arange(k, dtype=np.int64))
        ok = (buf[ats] == OP_MESSAGE) & (_gather_typed(buf, ats + 1, "<u8", 1)[:, 0] == length)
        if ok.all():
            run += k
            k *= 4
        else:
            run += int(np.argmin(ok))
            break
    return run


def resync(mm: Any, start: int, size: int) -> int:
    """Offset of the next plausible chunk record at or after ``start`` (``size`` if none)."""
    pos = start
    while True:
        pos = mm.find(b"\x06", pos, size)
        if pos < 0 or pos + 41 > size:
            return size
        (length,) = struct.unpack_from("<Q", mm, pos + 1)
        if pos + 9 + length <= size and length >= 40:
            (clen,) = struct.unpack_from("<I", mm, pos + 37)
            if clen <= 8 and pos + 41 + clen + 8 <= size:
                comp = bytes(mm[pos + 41:pos + 41 + clen])
                (dlen,) = struct.unpack_from("<Q", mm, pos + 41 + clen)
                if comp in (b"", b"zstd", b"lz4") and dlen == length - 40 - clen:
                    return pos
        pos += 1
