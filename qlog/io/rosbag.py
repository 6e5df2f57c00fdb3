"""ROS 1 bags (``#ROSBAG V2.0``): indexed through rosbags, unindexed or damaged ones by scanning.

An indexed bag is opened with ``rosbags.rosbag1.Reader`` (connections with their
message definitions, chunk positions and compression); each chunk is then read
and decompressed on its own, so a corrupted chunk is skipped with a report
instead of ending the import. A bag without a usable index (recording killed,
truncated tail) is scanned record by record from the start, the way
``rosbag reindex`` does, and the report says how to reindex it for other tools.
Records are parsed with rosbags' ``Header``; message payloads stay in the
chunk buffer and go to :mod:`qlog.io.cdr_fast` one batch per topic and chunk.
"""

from __future__ import annotations

import struct
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Reader
from rosbags.rosbag1.reader import Header, ReaderError, decompressors
from rosbags.typesys.msg import normalize_msgtype

from ..errors import FormatError
from ..flight import Flight
from ..report import ImportReport
from . import ImportOptions
from .cdr_fast import RawBatch
from .ros_msgs import typestore_for
from .rosimport import TopicLog, one_line

NAME = "rosbag1"
MAGIC = b"#ROSBAG V2.0\n"
_OP_MSG, _OP_BAGHEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNKINFO, _OP_CONN = 2, 3, 4, 5, 6, 7
_DAMAGE = (ReaderError, struct.error, EOFError, UnicodeDecodeError, OverflowError, MemoryError, ValueError, OSError)
"""What parsing damaged bytes raises."""
REINDEX_HINT = "reindex it with `rosbag reindex FILE` (ROS 1) for tools that need the index"


def detect(path: Path) -> bool:
    """A file starting with the ROS 1 bag v2.0 magic line."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        return f.read(len(MAGIC)) == MAGIC


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a ROS 1 bag; unindexed and damaged bags are recovered by scanning."""
    p = Path(path)
    rep = ImportReport(format=NAME)
    log = TopicLog(p, NAME, __name__, options, rep)
    bag = _Bag(p, log, rep)
    with open(p, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise FormatError(p, f"not a ROS 1 bag: expected the magic line {MAGIC!r}")
    layout = bag.read_indexed()
    if layout is None:
        layout = bag.scan()
    return log.flight(layout)


class _Bag:
    def __init__(self, path: Path, log: TopicLog, rep: ImportReport) -> None:
        self.path = path
        self.log = log
        self.rep = rep
        self.conns: dict[int, tuple[str, str, Any, bool]] = {}
        self.chunks = 0
        self.compression: set[str] = set()

    def connection(self, cid: int, topic: str, msgtype: str, msgdef: str, count: int | None = None) -> None:
        if cid in self.conns:
            return
        msgtype = normalize_msgtype(msgtype)
        ts = typestore_for(msgtype, msgdef, "msg", "noetic")
        wanted = self.log.declare(topic, msgtype, count)
        if wanted and msgtype not in ts.fielddefs:
            self.rep.notes.append(f"{topic}: the bag carries no usable definition of {msgtype}; "
                                  f"topic ignored")
            wanted = False
        self.conns[cid] = (topic, msgtype, ts, wanted)

    # indexed ----------------------------------------------------------------------------------

    def read_indexed(self) -> str | None:
        """Read through the bag's index; None if the bag has no usable index."""
        try:
            reader = Reader(self.path)
            reader.open()
        except (*_DAMAGE, KeyError, IndexError, AssertionError) as e:
            self.rep.notes.append(f"bag index unusable ({one_line(e)}); scanned the records instead; "
                                  f"{REINDEX_HINT}")
            return None
        names = {id(v): k for k, v in decompressors.items()}
        try:
            for c in reader.connections:
                self.connection(c.id, c.topic, c.msgtype, c.msgdef.data, c.msgcount)
            with open(self.path, "rb") as f:
                for pos in sorted(reader.chunks):
                    ch = reader.chunks[pos]
                    f.seek(ch.datapos)
                    comp = names.get(id(ch.decompressor), "?")
                    self.compression.add(comp)
                    self.chunk(f.read(ch.datasize), ch.decompressor, pos, ch.datapos + ch.datasize, comp)
        finally:
            reader.close()
        comp = "/".join(sorted(self.compression)) or "none"
        return f"rosbag v2.0, indexed, {self.chunks} chunk(s) ({comp})"

    # scan -------------------------------------------------------------------------------------

    def scan(self) -> str:
        """Read every record from the start (no index needed)."""
        data = self.path.read_bytes()
        size = len(data)
        bio = BytesIO(data)
        pos = len(MAGIC)
        while pos < size:
            bio.seek(pos)
            try:
                header = Header.read(bio)
                op = header.get_uint8("op")
                (dlen,) = struct.unpack("<I", _exact(bio, 4))
            except _DAMAGE:
                nxt = _next_chunk(data, pos + 1)
                if nxt is None:
                    self.rep.truncated_tail_bytes = size - pos
                    break
                self.rep.lose(pos, nxt, "unreadable record; skipped to the next chunk")
                pos = nxt
                continue
            body_at = bio.tell()
            end = body_at + dlen
            if end > size:
                self.rep.truncated_tail_bytes = size - pos
                if op == _OP_CHUNK:
                    self.rep.notes.append("the last chunk is cut off; its messages are lost")
                break
            if op == _OP_CHUNK:
                try:
                    comp = header.get_string("compression")
                    decomp = decompressors[comp]
                except (ReaderError, KeyError):
                    self.rep.lose(pos, end, "chunk with unknown compression")
                    self.rep.skip("damaged chunk")
                else:
                    self.compression.add(comp)
                    self.chunk(data[body_at:end], decomp, pos, end, comp)
            elif op == _OP_CONN:
                self._conn_record(header, data[body_at:end])
            pos = end
        return (f"rosbag v2.0, scanned without index, {self.chunks} chunk(s) "
                f"({'/'.join(sorted(self.compression)) or 'none'})")

    def _conn_record(self, header: Any, body: bytes) -> None:
        try:
            cid = header.get_uint32("conn")
            topic = header.get_string("topic")
            h2 = Header.read(BytesIO(struct.pack("<I", len(body)) + body))
            self.connection(cid, topic, h2.get_string("type"), h2.get_string("message_definition"))
        except _DAMAGE:
            self.rep.skip("unreadable connection record")

    # chunks -----------------------------------------------------------------------------------

    def chunk(self, raw: bytes, decompressor: Any, start: int, end: int, comp: str) -> None:
        """Decompress one chunk and feed its messages, per connection."""
        self.chunks += 1
        try:
            data = decompressor(raw)
        except Exception as e:  # noqa: BLE001 - bz2/lz4 errors on damaged bytes
            self.rep.lose(start, end, f"chunk {self.chunks} ({comp}): decompression failed "
                                      f"({type(e).__name__})")
            self.rep.skip("damaged chunk")
            return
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
                self.rep.lose(start, end, f"chunk {self.chunks}: record frame broken at uncompressed offset "
                                          f"{pos} of {n}; the messages after it are lost")
                break
            pos = body_at + dlen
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


def _exact(bio: BytesIO, n: int) -> bytes:
    b = bio.read(n)
    if len(b) != n:
        raise EOFError
    return b


def _next_chunk(data: bytes, start: int) -> int | None:
    """Offset of the next record whose header parses as a chunk (``op=\\x05`` and a compression field)."""
    pos = start
    while True:
        i = data.find(b"op=\x05", pos)
        if i < 0:
            return None
        for back in range(8, 128):
            h = i - back
            if h < start:                        # never resync at or before the failed record
                break
            (hlen,) = struct.unpack_from("<I", data, h)
            if hlen < 16 or hlen > 4096 or h + 4 + hlen > len(data) or not (h + 4 <= i < h + 4 + hlen):
                continue
            try:
                header = Header.read(BytesIO(data[h:h + 4 + hlen]))
                if header.get_uint8("op") == _OP_CHUNK and "compression" in header:
                    return h
            except _DAMAGE:
                continue
        pos = i + 1
