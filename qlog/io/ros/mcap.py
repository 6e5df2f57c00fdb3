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
from qlog.io.ros.cdr import RawBatch
from qlog.io.ros.importer import TopicLog, one_line
from qlog.io.ros.mcap_records import (
    MAGIC,
    MAX_OPCODE,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_SCHEMA,
    decompress,
    from_index,
    resync,
    walk_records,
)
from qlog.io.ros.mcap_summary import check_declared, summary_counts
from qlog.io.ros.msgs import typestore_for
from qlog.io.sniff import head_bytes

NAME = "mcap"
_BATCH = 20_000


def detect(path: Path) -> bool:
    """A file starting with the MCAP magic."""
    return head_bytes(path, len(MAGIC)) == MAGIC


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
            data = decompress(rec)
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
        msgs = from_index(buf, pend.index, self.channels) if pend.index else None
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

        if op not in (OP_SCHEMA, OP_CHANNEL):
            return
        try:
            rec = (Schema if op == OP_SCHEMA else Channel).read(ReadDataStream(BytesIO(body)))
        except Exception:  # noqa: BLE001 - a garbled schema/channel record is skipped and counted
            self.rep.skip("unreadable schema or channel record")
            return
        self.schema(rec) if op == OP_SCHEMA else self.channel(rec)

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
    r.counts = summary_counts(p)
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
                if op == 0 or op > MAX_OPCODE:
                    nxt = resync(mm, pos + 1, size)
                    rep.lose(pos, nxt, f"invalid record opcode 0x{op:02x}; skipped to the next valid chunk")
                    pos = nxt
                    continue
                if end > size:
                    if op == OP_CHUNK and pos + 37 <= size:
                        t0, t1 = struct.unpack_from("<QQ", mm, pos + 9)
                        rep.notes.append(f"the last chunk (messages {t0}..{t1} ns) is cut off; its messages "
                                         f"are lost")
                    rep.truncated_tail_bytes = size - pos
                    break
                if op == OP_FOOTER:                     # no data end record: the summary checks start here
                    data_end = (pos, 0)
                    break
                if op not in (OP_CHUNK, OP_MESSAGE_INDEX):
                    r.settle()
                body = mm[pos + 9:end] if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_HEADER,
                                                  OP_MESSAGE_INDEX) else b""
                try:
                    stream = ReadDataStream(BytesIO(body))
                    if op == OP_CHUNK:
                        r.settle()
                        rec = Chunk.read(stream)
                        if len(rec.data) != length - 40 - len(rec.compression.encode()):
                            raise ValueError("chunk data length disagrees with the record length")
                        r.chunk(rec, pos, end)
                    elif op == OP_MESSAGE:
                        r.loose_message(Message.read(stream, length))
                    elif op == OP_SCHEMA:
                        r.schema(Schema.read(stream))
                    elif op == OP_CHANNEL:
                        r.channel(Channel.read(stream))
                    elif op == OP_HEADER:
                        r.profile = Header.read(stream).profile
                    elif op == OP_MESSAGE_INDEX:
                        r.message_index(body, end)
                except (ValueError, UnicodeDecodeError, struct.error, EOFError, OverflowError, MemoryError,
                        IndexError, KeyError) as e:
                    rep.lose(pos, end, f"record with opcode 0x{op:02x} unreadable ({one_line(e)})")
                    if op == OP_CHUNK:
                        rep.skip("damaged chunk")
                        r.pending = _Pending(pos, end, None)
                except Exception as e:
                    if type(e).__module__.startswith("mcap"):
                        rep.lose(pos, end, f"record with opcode 0x{op:02x} unreadable ({type(e).__name__})")
                    else:
                        raise
                if op == OP_DATA_END:
                    data_end = (pos, struct.unpack_from("<I", mm, pos + 9)[0] if length >= 4 else 0)
                    pos = end
                    break
                pos = end
            r.settle()
            r.flush()
            if data_end is not None:
                check_declared(mm, pos, data_end, rep, len(rep.lost_bytes) > lost0, found=r.found,
                               chunks=r.chunks, chunk_at=r.chunk_at)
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
