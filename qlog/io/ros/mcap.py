"""Plain MCAP files (ROS 2 CDR or ROS 1 messages, schemas embedded), read like ``mcap recover`` does.

The data section is read record by record from the start (the summary is not
needed, so a file cut off by a crash reads up to its last complete record).
What the file declares is then checked: the data end record's CRC, the footer
and closing magic, the summary CRC, and the summary's statistics (message,
chunk and per-channel counts) and chunk indexes against what was read; a file
without its footer is truncated, a declaration not met is truncated (beyond
the end of the file) or malformed.
Records are parsed with the ``mcap`` package's record classes; the messages
inside a chunk are located in bulk: a run of records with equal length is
found with one vectorised check, and each topic's messages go to
:mod:`qlog.io.ros.cdr` as one batch per chunk. A chunk whose CRC or
decompression fails is skipped and reported with the messages its message
index says were in it; a damaged record frame is skipped by resynchronising
on the next valid chunk.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from qlog.errors import FormatError, MissingDependencyError
from qlog.flight import Flight
from qlog.io import ImportOptions
from qlog.io.report import ImportReport
from qlog.io.ros.cdr import RawBatch, _gather_typed
from qlog.io.ros.importer import TopicLog, one_line
from qlog.io.ros.msgs import typestore_for

NAME = "mcap"
MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL = 1, 2, 3, 4
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 5, 6, 7
_OP_CHUNK_INDEX, _OP_STATISTICS = 8, 11
_OP_DATA_END = 0x0F
_SUMMARY_OPS = frozenset({_OP_SCHEMA, _OP_CHANNEL, _OP_CHUNK_INDEX, 10, _OP_STATISTICS, 13, 14})
"""Records allowed between the data end record and the footer (schema ... summary offset)."""
_MAX_OPCODE = 0x0F
_BATCH = 20_000


def detect(path: Path) -> bool:
    """A file starting with the MCAP magic."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        return f.read(8) == MAGIC


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a plain ``.mcap`` file."""
    p = Path(path)
    rep = ImportReport(format=NAME)
    log = TopicLog(p, NAME, __name__, options, rep)
    layout = read_into(p, log, rep)
    return log.flight(layout)


@dataclass
class _Channel:
    topic: str
    msgtype: str
    typestore: Any
    cdr: bool
    wanted: bool


class _Reader:
    """One pass over an MCAP data section, feeding a :class:`TopicLog`."""

    def __init__(self, path: Path, log: TopicLog, rep: ImportReport, distro: str) -> None:
        self.path = path
        self.log = log
        self.rep = rep
        self.distro = distro
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, _Channel] = {}
        self.loose: dict[int, tuple[list[bytes], list[int]]] = {}
        self.chunks = 0
        self.compression: set[str] = set()
        self.profile = ""
        self.pending: _Pending | None = None
        self.counts: dict[int, int] = {}
        self.found: dict[int, int] = {}            # messages per channel in the data section
        self.chunk_at: dict[int, int] = {}         # chunk record start -> end
        self.damaged = False                       # bytes of the data section already reported lost

    # records -----------------------------------------------------------------------------------

    def schema(self, rec: Any) -> None:
        self.schemas[rec.id] = rec

    def channel(self, rec: Any) -> None:
        if rec.id in self.channels:
            return
        schema = self.schemas.get(rec.schema_id)
        name = schema.name if schema is not None else ""
        enc = rec.message_encoding
        if enc not in ("cdr", "ros1") or schema is None:
            msgtype = f"{enc or 'unknown'}:{name or 'no schema'}"
            self.log.declare(rec.topic, msgtype)
            self.channels[rec.id] = _Channel(rec.topic, msgtype, None, False, False)
            return
        from rosbags.typesys.msg import normalize_msgtype

        msgtype = normalize_msgtype(name)
        text = schema.data.decode("utf-8", errors="replace")
        distro = "noetic" if enc == "ros1" else self.distro
        ts = typestore_for(msgtype, text, "idl" if schema.encoding == "ros2idl" else "msg", distro)
        known = msgtype in ts.fielddefs
        wanted = self.log.declare(rec.topic, msgtype, self.counts.get(rec.id))
        if wanted and not known:
            self.rep.notes.append(f"{rec.topic}: no usable definition of {msgtype} in the file; "
                                  f"topic ignored")
            wanted = False
        self.channels[rec.id] = _Channel(rec.topic, msgtype, ts, enc == "cdr", wanted)

    def messages(self, data: np.ndarray, chan: np.ndarray, log_time: np.ndarray, start: np.ndarray,
                 size: np.ndarray) -> None:
        self.rep.records_read += int(chan.size)
        if not chan.size:
            return
        ids = [int(chan[0])] if np.all(chan == chan[0]) else np.unique(chan).tolist()
        for cid in ids:
            n = int(chan.size) if len(ids) == 1 else int(np.count_nonzero(chan == cid))
            self.found[cid] = self.found.get(cid, 0) + n
            ch = self.channels.get(cid)
            if ch is None:
                self.rep.skip("message on an undeclared channel", int(np.count_nonzero(chan == cid)))
                continue
            if not ch.wanted:
                continue
            sel = slice(None) if len(ids) == 1 else chan == cid
            self.log.add(ch.topic, RawBatch(data, start[sel], size[sel], log_time[sel]), ch.typestore, ch.cdr)

    def loose_message(self, rec: Any) -> None:
        self.rep.records_read += 1
        self.found[rec.channel_id] = self.found.get(rec.channel_id, 0) + 1
        ch = self.channels.get(rec.channel_id)
        if ch is None:
            self.rep.skip("message on an undeclared channel")
            return
        if ch.wanted:
            raws, times = self.loose.setdefault(rec.channel_id, ([], []))
            raws.append(rec.data)
            times.append(rec.log_time)
            if len(raws) >= _BATCH:
                self.flush()

    def flush(self) -> None:
        for cid, (raws, times) in self.loose.items():
            if raws:
                ch = self.channels[cid]
                self.log.add(ch.topic, RawBatch.from_messages(raws, times), ch.typestore, ch.cdr)
        self.loose.clear()

    # chunks -----------------------------------------------------------------------------------
    # A chunk is settled only when the next non-index record arrives: the message index records
    # that follow it give every message's offset, so no walk over the chunk's records is needed.

    def chunk(self, rec: Any, start: int, end: int) -> None:
        self.settle()
        self.chunks += 1
        self.chunk_at[start] = end
        self.compression.add(rec.compression or "none")
        pend = self.pending = _Pending(start, end, rec)
        try:
            data = _decompress(rec)
        except MissingDependencyError:
            raise
        except Exception as e:  # noqa: BLE001 - any decompressor failure is damage in this chunk
            self._lose_chunk(pend, f"decompression failed ({type(e).__name__}: {one_line(e)})")
            return
        if len(data) != rec.uncompressed_size:
            self._lose_chunk(pend, f"decompressed to {len(data)} bytes, header says {rec.uncompressed_size}")
            return
        if rec.uncompressed_crc and zlib.crc32(data) != rec.uncompressed_crc:
            self._lose_chunk(pend, "CRC mismatch")
            return
        pend.data = data

    def message_index(self, body: bytes, end: int) -> None:
        """Collect a message index record of the pending chunk: (channel, log times, offsets)."""
        if self.pending is None or len(body) < 6:
            return
        self.pending.index_end = end
        cid, length = struct.unpack_from("<HI", body, 0)
        n = min(length, len(body) - 6) // 16
        pairs = np.frombuffer(body, "<u8", count=2 * n, offset=6).reshape(n, 2).astype(np.int64)
        self.pending.index.append((cid, pairs[:, 0], pairs[:, 1]))

    def settle(self) -> None:
        """Feed (or report as lost) the pending chunk."""
        pend, self.pending = self.pending, None
        if pend is None:
            return
        if pend.data is None:
            lost = sum(t.size for _, t, _ in pend.index)
            what = (f"{lost} message(s) lost (from its message index)" if pend.index
                    else "message count unknown (no message index)")
            self.rep.notes.append(f"chunk at byte {pend.start}: {what}")
            return
        buf = np.frombuffer(pend.data, np.uint8)
        msgs = _from_index(buf, pend.index, self.channels) if pend.index else None
        if msgs is None:
            msgs, others, broken = walk_records(buf)
            for op, off, length in others:
                self._inner_record(op, pend.data[off:off + length])
            if broken is not None:
                self.damaged = True
                self.rep.lose(pend.start, pend.end, f"chunk {self.chunks}: record frame broken at "
                                                    f"uncompressed offset {broken} of {buf.size}; the "
                                                    f"messages after it are lost")
            elif pend.index:
                listed = sum(t.size for _, t, _ in pend.index)
                if listed != msgs[0].size:
                    self.damaged = True
                    self.rep.lose(pend.start, pend.index_end, f"chunk {self.chunks}: its message index lists "
                                                              f"{listed} message(s), the chunk holds "
                                                              f"{msgs[0].size}")
        self.messages(buf, *msgs)

    def _inner_record(self, op: int, body: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        if op not in (_OP_SCHEMA, _OP_CHANNEL):
            return
        try:
            rec = (Schema if op == _OP_SCHEMA else Channel).read(ReadDataStream(BytesIO(body)))
        except Exception:  # noqa: BLE001 - a garbled schema/channel record is skipped and counted
            self.rep.skip("unreadable schema or channel record")
            return
        self.schema(rec) if op == _OP_SCHEMA else self.channel(rec)

    def _lose_chunk(self, pend: _Pending, why: str) -> None:
        rec = pend.rec
        self.damaged = True
        self.rep.lose(pend.start, pend.end, f"chunk {self.chunks} ({rec.compression or 'uncompressed'}, "
                                            f"messages {rec.message_start_time}..{rec.message_end_time} ns): "
                                            f"{why}")
        self.rep.skip("damaged chunk")


@dataclass
class _Pending:
    start: int
    end: int
    rec: Any
    data: bytes | None = None
    index: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)
    index_end: int = 0


def _from_index(buf: np.ndarray, index: list[tuple[int, np.ndarray, np.ndarray]],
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
    ok = ((buf[safe] == _OP_MESSAGE) & (length >= 22) & (safe + 9 + length <= n)
          & (_gather_typed(buf, safe + 9, "<u2", 1)[:, 0] == chan)
          & (_gather_typed(buf, safe + 15, "<u8", 1)[:, 0].astype(np.int64) == times))
    if not ok.all():
        return None
    return chan, times, offs + 31, length - 22


MAX_CHUNK_BYTES = 1 << 32
"""A chunk claiming to decompress to more than this is damage, not data."""


def _decompress(rec: Any) -> bytes:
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
        if op == 0 or op > _MAX_OPCODE or pos + 9 + length > n:
            broken = pos
            break
        if op == _OP_MESSAGE and length >= 22:
            stride = 9 + length
            run = _run_length(buf, pos, stride, length)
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


def _run_length(buf: np.ndarray, pos: int, stride: int, length: int) -> int:
    """How many consecutive message records of this length start at pos (at least 1).

    Probes a few records one by one (runs are short when channels interleave), then gallops with
    vectorised checks (one channel per chunk gives one run per chunk).
    """
    avail = (buf.size - pos) // stride
    run = 1
    while run < min(avail, 8):
        at = pos + stride * run
        if buf[at] != _OP_MESSAGE or struct.unpack_from("<Q", buf.data, at + 1)[0] != length:
            return run
        run += 1
    k = 16
    while run < avail:
        k = min(k, avail - run)
        ats = pos + stride * (run + np.arange(k, dtype=np.int64))
        ok = (buf[ats] == _OP_MESSAGE) & (_gather_typed(buf, ats + 1, "<u8", 1)[:, 0] == length)
        if ok.all():
            run += k
            k *= 4
        else:
            run += int(np.argmin(ok))
            break
    return run


def read_into(path: Path, log: TopicLog, rep: ImportReport, distro: str = "humble",
              found: dict[str, int] | None = None) -> str:
    """Read one MCAP file's data section into ``log``; returns a layout description.

    ``found``, if given, is incremented by the number of messages per topic in the data section.

    Raises
    ------
    FormatError
        Not an MCAP file (bad magic).
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Header, Message, Schema

    p = Path(path)
    r = _Reader(p, log, rep, distro)
    r.counts = _summary_counts(p)
    size = p.stat().st_size
    data_end: tuple[int, int] | None = None       # (position, data section CRC) of the data end record
    lost0 = len(rep.lost_bytes)
    with open(p, "rb") as f:
        if f.read(8) != MAGIC:
            raise FormatError(p, "not an MCAP file: expected magic 89 4D 43 41 50 30 0D 0A")
        pos = 8
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size > 8 else None
        try:
            while mm is not None and pos < size:  # mm is None only for a file of just the magic
                if pos + 9 > size:
                    rep.truncated_tail_bytes = size - pos
                    break
                op = mm[pos]
                (length,) = struct.unpack_from("<Q", mm, pos + 1)
                end = pos + 9 + length
                if op == 0 or op > _MAX_OPCODE:
                    nxt = _resync(mm, pos + 1, size)
                    rep.lose(pos, nxt, f"invalid record opcode 0x{op:02x}; skipped to the next valid chunk")
                    pos = nxt
                    continue
                if end > size:
                    if op == _OP_CHUNK and pos + 37 <= size:
                        t0, t1 = struct.unpack_from("<QQ", mm, pos + 9)
                        rep.notes.append(f"the last chunk (messages {t0}..{t1} ns) is cut off; its messages "
                                         f"are lost")
                    rep.truncated_tail_bytes = size - pos
                    break
                if op == _OP_FOOTER:                     # no data end record: the summary checks start here
                    data_end = (pos, 0)
                    break
                if op not in (_OP_CHUNK, _OP_MESSAGE_INDEX):
                    r.settle()
                body = mm[pos + 9:end] if op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_HEADER,
                                                  _OP_MESSAGE_INDEX) else b""
                try:
                    stream = ReadDataStream(BytesIO(body))
                    if op == _OP_CHUNK:
                        r.settle()
                        rec = Chunk.read(stream)
                        if len(rec.data) != length - 40 - len(rec.compression.encode()):
                            raise ValueError("chunk data length disagrees with the record length")
                        r.chunk(rec, pos, end)
                    elif op == _OP_MESSAGE:
                        r.loose_message(Message.read(stream, length))
                    elif op == _OP_SCHEMA:
                        r.schema(Schema.read(stream))
                    elif op == _OP_CHANNEL:
                        r.channel(Channel.read(stream))
                    elif op == _OP_HEADER:
                        r.profile = Header.read(stream).profile
                    elif op == _OP_MESSAGE_INDEX:
                        r.message_index(body, end)
                except (ValueError, UnicodeDecodeError, struct.error, EOFError, OverflowError, MemoryError,
                        IndexError, KeyError) as e:
                    rep.lose(pos, end, f"record with opcode 0x{op:02x} unreadable ({one_line(e)})")
                    if op == _OP_CHUNK:
                        rep.skip("damaged chunk")
                        r.pending = _Pending(pos, end, None)
                except Exception as e:
                    if type(e).__module__.startswith("mcap"):
                        rep.lose(pos, end, f"record with opcode 0x{op:02x} unreadable ({type(e).__name__})")
                    else:
                        raise
                if op == _OP_DATA_END:
                    data_end = (pos, struct.unpack_from("<I", mm, pos + 9)[0] if length >= 4 else 0)
                    pos = end
                    break
                pos = end
            r.settle()
            r.flush()
            if data_end is not None:
                _check_declared(mm, pos, data_end, r, len(rep.lost_bytes) > lost0)
        finally:
            if mm is not None:
                mm.close()
    r.settle()
    r.flush()
    if found is not None:
        for cid, n in r.found.items():
            ch = r.channels.get(cid)
            if ch is not None:
                found[ch.topic] = found.get(ch.topic, 0) + n
    if data_end is None:
        rep.notes.append("no data-end/footer record: the recording was cut off; every complete message "
                         "before the cut was recovered (as `mcap recover` does)")
        rep.miss(size, None, "the data end record, summary, footer and closing magic of the MCAP file")
    comp = "/".join(sorted(r.compression)) or "none"
    return f"mcap profile {r.profile or '?'}, {r.chunks} chunk(s) ({comp}), {len(r.channels)} channel(s)"


def _check_declared(mm: Any, pos: int, data_end: tuple[int, int], r: _Reader, damaged: bool) -> None:
    """Check the file's end (summary, footer, magic) and what it declares against what was read.

    ``pos`` is where the summary starts (just after the data end record, or the footer when there is
    none); ``damaged``: bytes of the data section were already reported lost, so missing messages are
    explained and only noted.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import ChunkIndex, Footer, Statistics

    rep, size = r.rep, len(mm)
    end_at, data_crc = data_end
    summary_at = pos
    if data_crc and not damaged and zlib.crc32(mm[:end_at]) != data_crc:
        rep.lose(8, end_at, "data section CRC mismatch (the data end record's CRC)")
        damaged = True
    stats, indexes, footer, footer_at = None, [], None, size
    while pos < size:
        op = mm[pos]
        if pos + 9 > size or (op in _SUMMARY_OPS or op == _OP_FOOTER) and \
                pos + 9 + struct.unpack_from("<Q", mm, pos + 1)[0] > size:
            rep.truncated_tail_bytes = size - pos
            rep.miss(size, None, "the rest of the summary, the footer and the closing magic")
            return
        if op != _OP_FOOTER and op not in _SUMMARY_OPS:
            rep.lose(pos, size, f"record with opcode 0x{op:02x} after the data section; expected summary "
                                f"records and the footer")
            return
        end = pos + 9 + struct.unpack_from("<Q", mm, pos + 1)[0]
        try:
            stream = ReadDataStream(BytesIO(mm[pos + 9:end]))
            if op == _OP_STATISTICS:
                stats = Statistics.read(stream)
            elif op == _OP_CHUNK_INDEX:
                indexes.append(ChunkIndex.read(stream))
            elif op == _OP_FOOTER:
                footer, footer_at = Footer.read(stream), pos
        except Exception as e:  # noqa: BLE001 - mcap's own errors, struct/unicode errors on garbled bytes
            rep.lose(pos, end, f"summary record with opcode 0x{op:02x} unreadable ({type(e).__name__})")
        pos = end
        if op == _OP_FOOTER:
            break
    if footer is None:
        rep.miss(size, None, "the footer and the closing magic")
        return
    tail = bytes(mm[pos:size])
    if tail != MAGIC:
        if MAGIC.startswith(tail):
            rep.truncated_tail_bytes = len(tail)
            rep.miss(size, pos + len(MAGIC), "the closing magic")
        else:
            rep.lose(pos, size, "the closing magic expected after the footer")
    if footer.summary_start not in (0, summary_at):
        rep.lose(footer_at, pos, f"footer: summary_start {footer.summary_start}, the summary starts at byte "
                                 f"{summary_at}")
    elif footer.summary_start and footer.summary_crc and \
            zlib.crc32(mm[summary_at:footer_at + 9 + 16]) != footer.summary_crc:
        rep.lose(summary_at, pos, "summary CRC mismatch")
    found = {c: n for c, n in r.found.items() if n}
    problems = []
    if stats is not None:
        declared = {c: n for c, n in stats.channel_message_counts.items() if n}
        if stats.message_count != sum(found.values()) or declared != found:
            problems.append(f"the statistics declare {stats.message_count} message(s) "
                            f"{_per_channel(declared)}; the data section holds {sum(found.values())} "
                            f"{_per_channel(found)}")
        if stats.chunk_count != r.chunks:
            problems.append(f"the statistics declare {stats.chunk_count} chunk(s); the data section holds "
                            f"{r.chunks}")
    at = {ci.chunk_start_offset: ci.chunk_start_offset + ci.chunk_length for ci in indexes}
    if indexes and at != r.chunk_at:
        gone = sorted(set(at) - set(r.chunk_at))
        problems.append(f"the chunk indexes list {len(at)} chunk(s), {len(r.chunk_at)} found"
                        + (f"; none at byte(s) {', '.join(map(str, gone[:5]))}" if gone else ""))
    for what in problems:
        if damaged:
            rep.notes.append(f"{what} (explained by the damage reported)")
        else:
            rep.lose(8, end_at, what)


def _per_channel(counts: dict[int, int]) -> str:
    return "(" + ", ".join(f"channel {c}: {n}" for c, n in sorted(counts.items())[:8]) + ")"


def _summary_counts(path: Path) -> dict[int, int]:
    """Messages per channel from the summary's statistics record, if the file has an intact summary.

    Only a preallocation hint: every message is still read from the data section.
    """
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return dict(summary.statistics.channel_message_counts) if summary and summary.statistics else {}
    except Exception:  # noqa: BLE001 - a missing or damaged summary just means no hint
        return {}


def _resync(mm: Any, start: int, size: int) -> int:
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
