"""ROS 1 bags (``#ROSBAG V2.0``): every record read from the start, checked against what the bag declares.

The data section is walked record by record (the way ``rosbag reindex``
does), so a bag without a usable index (recording killed, truncated tail) is
read like an indexed one. Each chunk is decompressed on its own, so a
corrupted chunk is skipped with a report instead of ending the import. What
the bag declares is then checked: the bag header's ``index_pos``,
``conn_count`` and ``chunk_count``, each chunk's uncompressed ``size`` and the
per-connection message counts of its index records and of the chunk info
records. A declaration that is not met makes the status truncated (declared
bytes beyond the end of the file) or malformed (inconsistent bytes inside it).
Records are parsed with rosbags' ``Header``; message payloads stay in the
chunk buffer and go to :mod:`qlog.io.ros.cdr` one batch per topic and chunk.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1.reader import Header, ReaderError, decompressors
from rosbags.typesys.msg import normalize_msgtype

from qlog.errors import FormatError
from qlog.flight import Flight
from qlog.io import ImportOptions
from qlog.io.report import ImportReport
from qlog.io.ros.cdr import RawBatch
from qlog.io.ros.importer import TopicLog
from qlog.io.ros.msgs import typestore_for
from qlog.io.sniff import head_bytes

NAME = "rosbag1"
MAGIC = b"#ROSBAG V2.0\n"
_OP_MSG, _OP_BAGHEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNKINFO, _OP_CONN = 2, 3, 4, 5, 6, 7
_DAMAGE = (ReaderError, struct.error, EOFError, UnicodeDecodeError, OverflowError, MemoryError, ValueError,
           OSError, KeyError)
"""What parsing damaged bytes raises (OSError: lz4 on a damaged block; KeyError: a missing field)."""
REINDEX_HINT = "reindex it with `rosbag reindex FILE` (ROS 1) for tools that need the index"
MAX_CHUNK_BYTES = 1 << 32
"""A chunk claiming to decompress to more than this is damage, not data."""


def detect(path: Path) -> bool:
    """A file starting with the ROS 1 bag v2.0 magic line."""
    return head_bytes(path, len(MAGIC)) == MAGIC


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a ROS 1 bag; unindexed and damaged bags are recovered by scanning."""
    p = Path(path)
    rep = ImportReport(format=NAME)
    log = TopicLog(p, NAME, __name__, options, rep)
    with open(p, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise FormatError(p, f"not a ROS 1 bag: expected the magic line {MAGIC!r}")
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            layout = _Bag(p, log, rep, mm).read()
        finally:
            mm.close()
    return log.flight(layout)


@dataclass
class _Chunk:
    """What one chunk record held: its end, messages read per connection, its index records' counts."""

    end: int
    read: dict[int, int] | None                # None: the chunk could not be read
    indexed: dict[int, int] = field(default_factory=dict)


@dataclass
class _Record:
    header: Any
    op: int
    body: int
    end: int


class _Bag:
    def __init__(self, path: Path, log: TopicLog, rep: ImportReport, mm: Any) -> None:
        self.path = path
        self.log = log
        self.rep = rep
        self.mm = mm
        self.size = len(mm)
        self.conns: dict[int, tuple[str, str, Any, bool]] = {}
        self.chunks: dict[int, _Chunk] = {}
        self.compression: set[str] = set()
        self.index_complete = False

    def connection(self, cid: int, topic: str, msgtype: str, msgdef: str) -> None:
        if cid in self.conns:
            return
        msgtype = normalize_msgtype(msgtype)
        ts = typestore_for(msgtype, msgdef, "msg", "noetic")
        wanted = self.log.declare(topic, msgtype)
        if wanted and msgtype not in ts.fielddefs:
            self.rep.notes.append(f"{topic}: the bag carries no usable definition of {msgtype}; "
                                  f"topic ignored")
            wanted = False
        self.conns[cid] = (topic, msgtype, ts, wanted)

    def record(self, pos: int, limit: int, whole: bool = True) -> _Record:
        """The record at ``pos``; EOFError if it runs past ``limit``, another _DAMAGE if it is garbled.

        ``whole=False`` accepts a record whose data (not its header) runs past ``limit``.
        """
        if pos + 4 > limit:
            raise EOFError
        (hlen,) = struct.unpack_from("<I", self.mm, pos)
        if pos + 8 + hlen > limit:
            raise EOFError
        header = Header.read(BytesIO(self.mm[pos:pos + 4 + hlen]))
        op = header.get_uint8("op")
        (dlen,) = struct.unpack_from("<I", self.mm, pos + 4 + hlen)
        body = pos + 8 + hlen
        if whole and body + dlen > limit:
            raise EOFError
        return _Record(header, op, body, body + dlen)

    # ------------------------------------------------------------------------------------------

    def read(self) -> str:
        rep, size = self.rep, self.size
        start = len(MAGIC)
        declared = None
        try:
            r = self.record(start, size)
            if r.op != _OP_BAGHEADER:
                raise ReaderError(f"op {r.op}")
            h = r.header
            declared = (h.get_uint64("index_pos"), h.get_uint32("conn_count"), h.get_uint32("chunk_count"))
            start = r.end
        except EOFError:
            rep.truncated_tail_bytes = size - start
            rep.notes.append("the bag header record is cut off; nothing else is in the file")
            try:                                 # its fields may be whole (the padding cut off)
                r = self.record(start, size, whole=False)
                h = r.header
                rep.miss(size, None, f"the bag header declares {h.get_uint32('chunk_count')} chunk(s), "
                                     f"{h.get_uint32('conn_count')} connection(s) and an index at byte "
                                     f"{h.get_uint64('index_pos')}")
            except _DAMAGE:
                rep.miss(size, None, "the rest of the bag header record and everything it declares")
            return "rosbag v2.0, bag header cut off, 0 chunk(s)"
        except _DAMAGE:
            nxt = _next_chunk(self.mm, start + 1)
            rep.lose(start, nxt if nxt is not None else size, "bag header record unreadable")
            start = nxt if nxt is not None else size
        index_pos, conn_count, chunk_count = declared or (0, 0, 0)
        infos = None
        if declared is not None:
            infos = self.read_index(index_pos, conn_count, chunk_count, start)
        limit = index_pos if infos is not None else size
        self.scan(start, limit, sorted(infos or ()))
        if declared is not None:
            self.check(index_pos, conn_count, chunk_count, infos)
        comp = "/".join(sorted(self.compression)) or "none"
        how = "indexed" if infos is not None else "scanned without index"
        return f"rosbag v2.0, {how}, {len(self.chunks)} chunk(s) ({comp})"

    def read_index(self, index_pos: int, conn_count: int, chunk_count: int,
                   data_start: int) -> dict[int, dict[int, int]] | None:
        """Connection and chunk info records at ``index_pos``: chunk position -> {conn: count}; None if unusable."""
        rep, size = self.rep, self.size
        if index_pos == 0:
            rep.status = "truncated"
            rep.notes.append(f"the bag header's index_pos is 0: the recording was not closed and the bag has no "
                             f"index; scanned the records instead; {REINDEX_HINT}")
            return None
        if index_pos > size:
            rep.miss(size, None, f"the bag header puts the index ({conn_count} connection and {chunk_count} "
                                 f"chunk info records) at byte {index_pos}; the file ends at byte {size}")
            rep.notes.append(f"the bag is cut off before its index; scanned the records instead; {REINDEX_HINT}")
            return None
        if index_pos < data_start:
            rep.notes.append(f"bag index unusable (index_pos {index_pos} is inside the bag header); scanned the "
                             f"records instead; {REINDEX_HINT}")
            rep.lose(len(MAGIC), data_start, f"bag header: index_pos {index_pos} is inside the bag header")
            return None
        infos: dict[int, dict[int, int]] = {}
        pos, conns, n_info = index_pos, 0, 0
        while pos < size and (conns < conn_count or n_info < chunk_count):
            try:
                r = self.record(pos, size)
                if r.op == _OP_CONN:
                    self._conn_record(r.header, self.mm[r.body:r.end])
                    conns += 1
                elif r.op == _OP_CHUNKINFO:
                    info = _chunk_info(r.header, self.mm[r.body:r.end])
                    infos[info[0]] = info[1]
                    n_info += 1
                else:
                    raise ReaderError(f"op {r.op} in the index")
            except _DAMAGE as e:
                if isinstance(e, EOFError) and self._starts_record(pos, (_OP_CONN, _OP_CHUNKINFO)):
                    rep.truncated_tail_bytes = size - pos      # an index record cut off by the end of the file
                elif pos == index_pos:               # nothing there is an index: the header's pointer is wrong
                    rep.lose(len(MAGIC), data_start, f"bag header: index_pos {index_pos} points at no index "
                                                     f"record ({type(e).__name__})")
                    rep.notes.append(f"bag index unusable; scanned the records instead; {REINDEX_HINT}")
                    return None
                else:
                    rep.lose(pos, size, f"bag index record unreadable ({type(e).__name__}); the index after it "
                                        f"is lost")
                break
            pos = r.end
        if conns < conn_count or n_info < chunk_count:
            what = (f"the bag header declares {conn_count} connection and {chunk_count} chunk info records; "
                    f"{conns} and {n_info} were read")
            if pos >= size or rep.truncated_tail_bytes:
                rep.miss(size, None, what)
            elif rep.lost_bytes and rep.lost_bytes[-1]["start"] == pos:
                rep.lost_bytes[-1]["reason"] += f"; {what}"
            else:
                rep.lose(pos, size, what)
        else:
            self.index_complete = True
            if pos < size:
                rep.lose(pos, size, "bytes after the bag's index")
        for cid, (topic, msgtype, _, _) in self.conns.items():
            total = sum(c.get(cid, 0) for c in infos.values())
            self.log.declare(topic, msgtype, total)    # now the count is known: preallocate
        if not infos and chunk_count:
            rep.notes.append(f"bag index unusable; scanned the records instead; {REINDEX_HINT}")
            return None
        return infos

    def check(self, index_pos: int, conn_count: int, chunk_count: int,
              infos: dict[int, dict[int, int]] | None) -> None:
        """Compare what was read with the counts the bag declares."""
        rep, size = self.rep, self.size
        if infos is None:
            if len(self.chunks) < chunk_count and index_pos != 0:
                rep.notes.append(f"the bag header declares {chunk_count} chunk(s); {len(self.chunks)} found "
                                 f"before the end of the file")
            elif len(self.chunks) < chunk_count:
                rep.notes.append(f"the bag header declares {chunk_count} chunk(s); {len(self.chunks)} found")
        declared = infos or {}
        for pos, counts in sorted(declared.items()):
            ch = self.chunks.get(pos)
            if ch is None:
                n = sum(counts.values())
                if pos >= size:
                    rep.miss(size, None, f"chunk info: chunk at byte {pos} with {n} message(s)")
                else:
                    rep.lose(pos, _after(declared, pos, index_pos), f"chunk info: no readable chunk at byte {pos} "
                                                               f"({n} message(s) lost)")
            elif ch.read is not None and ch.read != {c: k for c, k in counts.items() if k}:
                rep.lose(pos, ch.end, f"chunk at byte {pos}: {sum(ch.read.values())} message(s) read, its chunk "
                                      f"info declares {sum(counts.values())}")
        last = max(self.chunks, default=None)
        for pos, ch in sorted(self.chunks.items()):
            if self.index_complete and pos not in declared:
                rep.lose(pos, ch.end, f"chunk at byte {pos} is missing from the bag's index")
            if ch.read is not None and ch.read != {c: k for c, k in ch.indexed.items() if k}:
                what = (f"chunk at byte {pos}: {sum(ch.read.values())} message(s) read, its index records "
                        f"declare {sum(ch.indexed.values())}")
                if infos is None and pos == last:      # the file ends among the chunk's index records
                    rep.miss(size, None, what)
                else:
                    rep.lose(pos, ch.end, what)

    # scan -------------------------------------------------------------------------------------

    def scan(self, pos: int, limit: int, declared: list[int]) -> None:
        """Read every record in [pos, limit); on damage resume at the next declared (else found) chunk."""
        rep = self.rep
        last: _Chunk | None = None
        while pos < limit:
            try:
                r = self.record(pos, limit)
            except _DAMAGE as e:
                nxt = next((c for c in declared if pos < c < limit), None) or _next_chunk(self.mm, pos + 1, limit)
                if nxt is None and isinstance(e, EOFError) and limit == self.size:
                    rep.truncated_tail_bytes = limit - pos
                    if self._is_chunk(pos):
                        rep.notes.append("the last chunk is cut off; its messages are lost")
                    break
                nxt = limit if nxt is None else nxt
                rep.lose(pos, nxt, "unreadable record; skipped to the next chunk")
                pos, last = nxt, None
                continue
            if r.op == _OP_CHUNK:
                last = self.chunk(pos, r)
            elif r.op == _OP_INDEX and last is not None:
                try:
                    last.indexed[r.header.get_uint32("conn")] = r.header.get_uint32("count")
                except _DAMAGE:
                    rep.lose(pos, r.end, "unreadable index data record")
            elif r.op == _OP_CONN:
                self._conn_record(r.header, self.mm[r.body:r.end])
            pos = r.end

    def _is_chunk(self, pos: int) -> bool:
        return self._starts_record(pos, (_OP_CHUNK,))

    def _starts_record(self, pos: int, ops: tuple[int, ...]) -> bool:
        """Whether a record with one of ``ops`` starts at ``pos`` as far as the file goes (it may be cut)."""
        try:
            (hlen,) = struct.unpack_from("<I", self.mm, pos)
        except struct.error:
            return pos < self.size                 # too few bytes left to tell: take it as cut
        head = self.mm[pos + 4:min(pos + 4 + hlen, self.size)]
        return 0 < hlen < 1 << 16 and any(b"op=" + bytes([op]) in head for op in ops)

    def _conn_record(self, header: Any, body: bytes) -> None:
        try:
            cid = header.get_uint32("conn")
            topic = header.get_string("topic")
            h2 = Header.read(BytesIO(struct.pack("<I", len(body)) + body))
            self.connection(cid, topic, h2.get_string("type"), h2.get_string("message_definition"))
        except _DAMAGE:
            self.rep.skip("unreadable connection record")

    # chunks -----------------------------------------------------------------------------------

    def chunk(self, start: int, r: _Record) -> _Chunk:
        """Decompress one chunk and feed its messages, per connection."""
        ch = _Chunk(r.end, None)
        self.chunks[start] = ch
        n_chunk = len(self.chunks)
        try:
            comp = r.header.get_string("compression")
            decompressor = decompressors[comp]
            declared = r.header.get_uint32("size")
            if declared > MAX_CHUNK_BYTES:
                raise ValueError(f"implausible uncompressed size {declared}")
            self.compression.add(comp)
            data = decompressor(self.mm[r.body:r.end])
            if len(data) != declared:
                raise ValueError(f"decompressed to {len(data)} bytes, header says {declared}")
        except Exception as e:  # noqa: BLE001 - bz2/lz4 raise their own types on damaged bytes
            self.rep.lose(start, r.end, f"chunk {n_chunk}: decompression failed ({type(e).__name__})")
            self.rep.skip("damaged chunk")
            return ch
        bio = BytesIO(data)
        n = len(data)
        pos = 0
        by_conn: dict[int, tuple[list[int], list[int], list[int]]] = {}
        while pos < n:
            bio.seek(pos)
            try:
                header = Header.read(bio)
                op = header.get_uint8("op")
                (dlen,) = struct.unpack("<I", _exact(bio, 4))
                body_at = bio.tell()
                if body_at + dlen > n:
                    raise EOFError
                if op == _OP_MSG:
                    cid = header.get_uint32("conn")
                    t = header.get_time("time")
                    b = by_conn.setdefault(cid, ([], [], []))
                    b[0].append(body_at)
                    b[1].append(dlen)
                    b[2].append(t)
                elif op == _OP_CONN:
                    self._conn_record(header, data[body_at:body_at + dlen])
            except _DAMAGE:
                self.rep.lose(start, r.end, f"chunk {n_chunk}: record frame broken at uncompressed offset "
                                            f"{pos} of {n}; the messages after it are lost")
                break
            pos = body_at + dlen
        ch.read = {cid: len(b[0]) for cid, b in by_conn.items()}
        buf = np.frombuffer(data, np.uint8)
        for cid, (starts, sizes, times) in by_conn.items():
            self.rep.records_read += len(starts)
            if cid not in self.conns:
                self.rep.skip("message on an unknown connection", len(starts))
                continue
            topic, _, ts, wanted = self.conns[cid]
            if wanted:
                self.log.add(topic, RawBatch(buf, np.asarray(starts, np.int64), np.asarray(sizes, np.int64),
                                             np.asarray(times, np.int64)), ts, cdr=False)
        return ch


def _chunk_info(header: Any, body: bytes) -> tuple[int, dict[int, int]]:
    """(chunk position, {connection: message count}) of a chunk info record."""
    if header.get_uint32("ver") != 1:
        raise ReaderError("chunk info version is not 1")
    pos = header.get_uint64("chunk_pos")
    n = header.get_uint32("count")
    if len(body) != 8 * n:
        raise ReaderError(f"chunk info lists {n} connections in {len(body)} bytes")
    pairs = struct.unpack(f"<{2 * n}I", body)
    return pos, dict(zip(pairs[::2], pairs[1::2]))


def _after(infos: dict[int, dict[int, int]], pos: int, index_pos: int) -> int:
    """Where the chunk declared at ``pos`` ends at the latest: the next declared chunk, else the index."""
    return min((p for p in infos if p > pos), default=index_pos)


def _exact(bio: BytesIO, n: int) -> bytes:
    b = bio.read(n)
    if len(b) != n:
        raise EOFError
    return b


def _next_chunk(data: Any, start: int, stop: int | None = None) -> int | None:
    """Offset of the next record whose header parses as a chunk (``op=\\x05`` and a compression field)."""
    stop = len(data) if stop is None else stop
    pos = start
    while True:
        i = data.find(b"op=\x05", pos, stop)
        if i < 0:
            return None
        for back in range(8, 128):
            h = i - back
            if h < start:                        # never resync at or before the failed record
                break
            (hlen,) = struct.unpack_from("<I", data, h)
            if hlen < 16 or hlen > 4096 or h + 4 + hlen > stop or not (h + 4 <= i < h + 4 + hlen):
                continue
            try:
                header = Header.read(BytesIO(data[h:h + 4 + hlen]))
                if header.get_uint8("op") == _OP_CHUNK and "compression" in header:
                    return h
            except _DAMAGE:
                continue
        pos = i + 1
