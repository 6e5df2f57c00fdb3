"""sqlite3 storage of ROS 2 bags (``.db3``): topics, definitions and messages in bulk, recovered when damaged.

The messages are fetched straight from the ``messages`` table in row order,
FETCH rows per query concatenated by sqlite itself, and decoded per topic by
:mod:`qlog.io.ros.cdr`. zstd file compression is decompressed to a temporary
file first, message compression row by row; other compression goes through
``rosbags.rosbag2.Reader``.

Damage: a database shorter than its header declares is read as far as sqlite
can (rows are fetched in rowid ranges and unreadable ranges are skipped), with
the missing bytes reported (status truncated); unreadable rows inside the file
make it malformed.
"""

from __future__ import annotations

import sqlite3
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from qlog.errors import FormatError
from qlog.io.report import ImportReport
from qlog.io.ros.cdr import RawBatch
from qlog.io.ros.importer import TopicLog, one_line
from qlog.io.ros.msgs import base_typestore, typestore_for

SQL_ERRORS = (sqlite3.Error, UnicodeDecodeError, OverflowError, MemoryError)
"""What sqlite raises on a damaged database (its error text can itself be undecodable)."""
FETCH = 20_000
"""Messages per sqlite query: bounds the raw bytes held at once."""


def read_sqlite(p: Path, files: list[Path], log: TopicLog, rep: ImportReport, distro: str,
                meta: dict[str, Any], counts: dict[str, int], found: dict[str, int]) -> str:
    """Read the storage ``files`` of the bag ``p``; returns a layout description.

    ``counts``: declared messages per topic (preallocation hints); ``found`` is incremented by the
    messages read per topic, and ``""`` by the rows of the messages tables.
    """
    mode = str(meta.get("compression_mode") or "").lower()
    mode = "" if mode == "none" else mode
    zstd = str(meta.get("compression_format") or "").lower() == "zstd"
    if mode not in ("", "file", "message") or mode and not zstd:
        return _read_with_rosbags(p, log, rep, distro, meta, mode)
    for f in files:
        if mode == "file":
            with tempfile.TemporaryDirectory() as tmp:
                db, cut = _unzstd(f, Path(tmp) / (f.stem or "storage.db3"), rep)
                _read_db(db, log, rep, distro, counts, found, cut=cut, origin=f.name)
        else:
            _read_db(f, log, rep, distro, counts, found, per_message_zstd=mode == "message")
    how = f", zstd {mode} compression" if mode else ""
    return f"rosbag2 v{meta.get('version', '?')} sqlite3 storage, {len(files)} file(s){how}"


def _unzstd(src: Path, dst: Path, rep: ImportReport) -> tuple[Path, bool]:
    """Decompress a file-compressed storage file; a damaged or cut stream keeps what decompressed before it.

    Returns the decompressed file and whether the stream was incomplete.
    """
    import zstandard

    cut = False
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = zstandard.ZstdDecompressor().stream_reader(fin, read_across_frames=True)
        while True:
            try:
                block = reader.read(1 << 20)
            except (zstandard.ZstdError, OSError, MemoryError) as e:
                cut = True
                rep.notes.append(f"{src.name}: the zstd stream breaks after {fout.tell()} decompressed bytes "
                                 f"({one_line(e)}); the database is read as far as it goes")
                break
            if not block:
                break
            fout.write(block)
        if not cut and fout.tell() == 0:
            cut = True
            rep.notes.append(f"{src.name}: the zstd stream holds no data")
    if cut:
        rep.lose(0, src.stat().st_size, f"{src.name}: damaged or incomplete zstd stream")
    return dst, cut


def _read_with_rosbags(p: Path, log: TopicLog, rep: ImportReport, distro: str, meta: dict[str, Any],
                       mode: str) -> str:
    """Compressed bags: rosbags' reader decompresses (file or per message); messages batched from its loop."""
    from rosbags.rosbag2 import Reader

    damage = _rosbags_damage()
    try:
        reader = Reader(p)
        reader.open()
    except damage as e:
        raise FormatError(p, f"rosbag2 storage unreadable: {one_line(e)}") from e
    try:
        conns = {}
        for c in reader.connections:
            ts = _typestore(c.msgtype, c.msgdef.data, c.msgdef.format.name, distro)
            if log.declare(c.topic, c.msgtype) and _known(ts, c.topic, c.msgtype, rep, distro):
                conns[c.id] = (c, ts)
        rep.records_read += int(reader.message_count)
        pending: dict[int, tuple[list[bytes], list[int]]] = {}
        try:
            for c, t, raw in reader.messages([c for c, _ in conns.values()]):
                raws, times = pending.setdefault(c.id, ([], []))
                raws.append(raw)
                times.append(t)
                if len(raws) >= FETCH:
                    log.add(c.topic, RawBatch.from_messages(raws, times), conns[c.id][1])
                    pending[c.id] = ([], [])
        except damage as e:
            rep.status = "malformed"
            rep.notes.append(f"{p}: reading stopped early ({one_line(e)}); kept what was read")
        for cid, (raws, times) in pending.items():
            if raws:
                log.add(conns[cid][0].topic, RawBatch.from_messages(raws, times), conns[cid][1])
    finally:
        reader.close()
    return f"rosbag2 v{meta.get('version', '?')} sqlite3 storage, {mode} compression (read through rosbags)"


def _rosbags_damage() -> tuple[type[BaseException], ...]:
    """What rosbags' reader raises on damaged storage (its sqlite is apsw, its zstd backports.zstd)."""
    from rosbags.rosbag2.errors import ReaderError

    errs: list[type[BaseException]] = [ReaderError, OSError, ValueError, KeyError, TypeError, IndexError, EOFError,
                                       MemoryError, sqlite3.Error]
    try:
        import apsw

        errs.append(apsw.Error)
    except ImportError:
        pass
    try:
        from backports import zstd
    except ImportError:
        try:
            from compression import zstd  # type: ignore[import-not-found,no-redef]
        except ImportError:
            zstd = None  # type: ignore[assignment]
    if zstd is not None:
        errs.append(zstd.ZstdError)
    return tuple(errs)


def _typestore(msgtype: str, text: str, fmt: str, distro: str) -> Any:
    if not text:
        return base_typestore(distro)
    return typestore_for(msgtype, text, "idl" if fmt.upper().endswith("IDL") else "msg", distro)


def _known(ts: Any, topic: str, msgtype: str, rep: ImportReport, distro: str) -> bool:
    if msgtype in ts.fielddefs:
        return True
    rep.notes.append(f"{topic}: no definition of {msgtype} in the bag or the {distro} store; topic ignored")
    return False


def _read_db(path: Path, log: TopicLog, rep: ImportReport, distro: str, counts: dict[str, int],
             found: dict[str, int], per_message_zstd: bool = False, cut: bool = False,
             origin: str | None = None) -> None:
    """One .db3 file: its topics and definitions, then the wanted messages in row order, in bulk.

    ``per_message_zstd``: every message blob is a zstd frame (message compression); ``cut``: the file
    is what a damaged compressed stream gave (its own size check is moot then), ``origin`` its name.
    """
    if cut and path.stat().st_size < 16:
        raise FormatError(origin or path, "no sqlite database could be decompressed")
    short = _check_size(path, rep) if not cut else True
    try:
        con = sqlite3.connect(f"file:{path}?immutable=1", uri=True)
        # sqlite refuses a file shorter than its header's page count unless the schema is "writable";
        # the connection is immutable (read-only), so this only lets it read the pages that are there
        con.execute("PRAGMA writable_schema=ON")
    except SQL_ERRORS as e:
        raise FormatError(path, f"sqlite database unreadable ({one_line(e)})") from e
    con.text_factory = lambda b: b.decode("utf-8", errors="replace")
    try:
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not tables:
                raise FormatError(path, "the sqlite schema (page 1) lists no tables: damaged, or not a rosbag2 "
                                        "database (expected tables messages and topics)")
            if not {"messages", "topics"} <= tables:
                raise FormatError(path, f"not a rosbag2 database: tables {sorted(tables)}, expected messages "
                                        f"and topics")
            topic_rows = con.execute("SELECT id, name, type, serialization_format FROM topics "
                                     "ORDER BY id").fetchall()
        except SQL_ERRORS as e:
            raise FormatError(path, f"sqlite database unreadable ({one_line(e)})") from e
        defs = {}
        try:
            if "message_definitions" in tables:
                defs = {r[0]: (r[1], r[2]) for r in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions")}
        except SQL_ERRORS as e:
            _damaged(rep, short, f"{path.name}: message_definitions unreadable ({one_line(e)}); the "
                                 f"{distro} store's definitions used")
        try:
            (total,) = con.execute("SELECT COUNT(*) FROM messages").fetchone()
            found[""] = found.get("", 0) + int(total)
            rep.records_read += int(total)
        except SQL_ERRORS as e:
            total = None
            found[""] = -1 << 62                 # unknown: never compared
            _damaged(rep, short, f"{path.name}: the messages table cannot be counted ({one_line(e)})")
        topics: dict[int, tuple[str, Any]] = {}
        for tid, name, msgtype, ser in topic_rows:
            if not (isinstance(name, str) and isinstance(msgtype, str) and isinstance(tid, int)):
                _damaged(rep, short, f"{path.name}: a garbled row of the topics table skipped")
                continue
            wanted = log.declare(name, msgtype, counts.get(name))
            if ser != "cdr":
                rep.notes.append(f"{name}: serialization {ser!r} is not CDR; topic ignored")
                continue
            enc, text = defs.get(msgtype, ("", ""))
            ts = _typestore(msgtype, str(text or ""), str(enc or ""), distro)
            if wanted and _known(ts, name, msgtype, rep, distro):
                topics[int(tid)] = (name, ts)
        read = _read_messages(con, path, topics, log, rep, found, short, per_message_zstd) if topics else 0
        if total is None:
            rep.records_read += read
    finally:
        con.close()


def _check_size(path: Path, rep: ImportReport) -> bool:
    """Report a database shorter than its header declares (a cut file); True if it is."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(100)
    if len(head) < 100:
        rep.miss(size, 100, f"{path.name}: the sqlite header is cut off")
        return True
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    valid = pages and head[24:28] == head[92:96]  # the in-header size is valid only with matching counters
    if page < 512 or page & (page - 1):
        return False                              # a garbled header: sqlite itself will complain
    if valid and size < pages * page:
        rep.miss(size, pages * page, f"{path.name}: the sqlite header declares {pages} pages of {page} bytes")
        return True
    if valid and size > pages * page:
        rep.lose(pages * page, size, f"{path.name}: bytes beyond the {pages} pages the sqlite header declares")
        return False
    if size % page:
        rep.miss(size, size + page - size % page, f"{path.name}: the last sqlite page is incomplete")
        return True
    return False


def _damaged(rep: ImportReport, short: bool, why: str) -> None:
    """Damage inside a database: malformed, unless the file is cut (then the cut explains it)."""
    rep.notes.append(why)
    if not short:
        rep.status = "malformed"


_BULK = ("SELECT CAST(group_concat(data, x'') AS BLOB), group_concat(length(data)), group_concat(timestamp), "
         "{tids}, max(id), count(*) FROM (SELECT id, topic_id, timestamp, data FROM messages "
         "WHERE id > ? AND topic_id IN ({ids}) ORDER BY id LIMIT {n})")
"""One query per FETCH messages; the subquery's ORDER BY id fixes the order every aggregate sees."""
_ROWS = ("SELECT id, topic_id, timestamp, data FROM messages WHERE id > ? AND topic_id IN ({ids}) ORDER BY id "
         "LIMIT {n}")
"""Message compression: the rows one by one (each blob is decompressed on its own)."""
_NEXT = "SELECT id, data FROM messages WHERE id > ? AND topic_id IN ({ids}) ORDER BY id LIMIT 1"


def _read_messages(con: sqlite3.Connection, path: Path, topics: dict[int, tuple[str, Any]], log: TopicLog,
                   rep: ImportReport, found: dict[str, int], short: bool, per_message_zstd: bool = False) -> int:
    """Fetch up to FETCH rows per query, concatenated by sqlite itself (no Python object per message).

    A query that meets an unreadable page is retried on fewer rows until the readable rows before the
    page are in; the rows on the page are then skipped (:func:`_next_readable`) and reported. Returns
    the number of rows read.
    """
    single = len(topics) == 1
    queries: dict[int, str] = {}
    last, read, n, lost = -1, 0, FETCH, []
    while True:
        q = queries.get(n) or queries.setdefault(n, (_ROWS if per_message_zstd else _BULK).format(
            tids="min(topic_id)" if single else "group_concat(topic_id)", ids=",".join(map(str, topics)), n=n))
        try:
            if per_message_zstd:
                rows = con.execute(q, (last,)).fetchall()
                count = len(rows)
                if count:
                    _add_compressed(rows, topics, log, rep, found)
                    last, read, n = int(rows[-1][0]), read + count, FETCH
                    continue
            else:
                data, lens, stamps, tids, last_id, count = con.execute(q, (last,)).fetchone()
        except SQL_ERRORS:
            if n > 1:
                n = max(1, n // 16)
                continue
            nxt = _next_readable(con, _NEXT.format(ids=",".join(map(str, topics))), last)
            lost.append((last + 1, nxt))
            if nxt is None:
                break
            # nxt reads on its own; should the bulk query still fail there, skip that row too
            last, n = (nxt - 1 if nxt > last + 1 else nxt), FETCH
            continue
        if not count:
            break
        size = _ints(lens)
        if not isinstance(data, bytes) or int(size.sum()) != len(data) or size.size != count:
            raise FormatError(path, "messages table holds non-blob data; not a rosbag2 database")
        start = np.zeros(size.size, np.int64)
        np.cumsum(size[:-1], out=start[1:])
        buf = np.frombuffer(data, np.uint8)
        t = _ints(stamps)
        tid = np.full(size.size, int(tids), np.int64) if single else _ints(tids)
        groups = [int(tid[0])] if single or np.all(tid == tid[0]) else np.unique(tid).tolist()
        for i in groups:
            sel = slice(None) if len(groups) == 1 else tid == i
            name, ts = topics[i]
            found[name] = found.get(name, 0) + (int(count) if len(groups) == 1 else int(np.count_nonzero(tid == i)))
            log.add(name, RawBatch(buf, start[sel], size[sel], t[sel]), ts, cdr=True)
        last = int(last_id)
        read += int(count)
        n = FETCH
    if lost:
        spans = ", ".join(f"{a}..{b - 1 if b is not None else 'end'}" for a, b in lost[:10])
        _damaged(rep, short, f"{path.name}: rows with id {spans} unreadable (database disk image is "
                             f"malformed); {read} messages of the decoded topics read")
    return read


def _add_compressed(rows: list[tuple], topics: dict[int, tuple[str, Any]], log: TopicLog, rep: ImportReport,
                    found: dict[str, int]) -> None:
    """Decompress message-compressed rows and feed them per topic; an undecompressable message is skipped."""
    import zstandard

    dctx = zstandard.ZstdDecompressor()
    per: dict[int, tuple[list[bytes], list[int]]] = {}
    for _, tid, stamp, blob in rows:
        try:
            raw = dctx.decompressobj().decompress(bytes(blob))
        except (zstandard.ZstdError, TypeError, MemoryError):
            rep.skip("undecompressable zstd message")
            continue
        raws, times = per.setdefault(int(tid), ([], []))
        raws.append(raw)
        times.append(int(stamp))
    for tid, (raws, times) in per.items():
        name, ts = topics[tid]
        found[name] = found.get(name, 0) + len(raws)
        log.add(name, RawBatch.from_messages(raws, times), ts, cdr=True)


def _next_readable(con: sqlite3.Connection, query: str, last: int) -> int | None:
    """The first readable row id after the unreadable row that follows ``last``; None if there is none.

    Steps ahead exponentially until a seek past the damaged page succeeds, then bisects back to the
    first row after it.
    """
    def probe(x: int) -> int | None | bool:
        try:
            row = con.execute(query, (x,)).fetchone()
        except SQL_ERRORS:
            return False
        return None if row is None else int(row[0])

    step, bad = 1, last
    while True:
        got = probe(bad + step)
        if got is not False:
            break
        bad += step
        step *= 2
        if bad > 1 << 62:
            return None
    good, hit = bad + step, got
    while good - bad > 1:                       # probe(bad) fails, probe(good) answers: narrow the gap
        mid = (bad + good) // 2
        got = probe(mid)
        if got is False:
            bad = mid
        else:
            good, hit = mid, got
    return hit


def _ints(text: str | int) -> np.ndarray:
    """The integers of a group_concat result ("1,2,3")."""
    if isinstance(text, int):
        return np.array([text], np.int64)
    return np.fromstring(text, dtype=np.int64, sep=",") if text else np.zeros(0, np.int64)
