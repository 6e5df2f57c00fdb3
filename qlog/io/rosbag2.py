"""ROS 2 bags: a folder with ``metadata.yaml`` and sqlite3 (``.db3``) or MCAP storage files.

sqlite3 storage: ``rosbags.rosbag2.Reader`` reads the metadata, topics and message
definitions; the messages are then fetched in bulk, straight from the
``messages`` table in row order, and decoded per topic by :mod:`qlog.io.cdr_fast`.
MCAP storage: each file goes through :func:`qlog.io.mcap.read_into`, so a bag cut
off mid-recording is recovered the same way as a plain MCAP file. A bare
``.db3`` file (no metadata.yaml) is read too. Bags without embedded definitions
(metadata before v4) are decoded with the rosbags store of their ROS distro.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError
from ..flight import Flight
from ..report import ImportReport
from . import ImportOptions
from .cdr_fast import RawBatch
from .ros_msgs import base_typestore, typestore_for
from .rosimport import TopicLog, one_line

NAME = "rosbag2"
SQLITE_MAGIC = b"SQLite format 3\x00"
_SQL_ERRORS = (sqlite3.Error, UnicodeDecodeError, OverflowError, MemoryError)
"""What sqlite raises on a damaged database (its error text can itself be undecodable)."""
FETCH = 20_000
"""Messages per sqlite query: bounds the raw bytes held at once."""


def detect(path: Path) -> bool:
    """A folder whose metadata.yaml describes a rosbag2, or a rosbag2 sqlite3 file."""
    p = Path(path)
    if p.is_dir():
        m = p / "metadata.yaml"
        try:
            return m.is_file() and "rosbag2_bagfile_information" in m.read_text(errors="replace")[:4096]
        except OSError:
            return False
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        if f.read(16) != SQLITE_MAGIC:
            return False
    try:
        con = sqlite3.connect(f"file:{p}?immutable=1", uri=True)
        try:
            names = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except _SQL_ERRORS:
        return False
    return {"messages", "topics"} <= names


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a ROS 2 bag folder (sqlite3 or mcap storage) or a bare ``.db3`` file."""
    p = Path(path)
    rep = ImportReport(format=NAME)
    log = TopicLog(p, NAME, __name__, options, rep)
    meta = _metadata(p) if p.is_dir() else {}
    storage = meta.get("storage_identifier", "sqlite3")
    distro = _distro(meta)
    if storage == "mcap":
        from .mcap import read_into

        files = [p / Path(x).name for x in meta.get("relative_file_paths", [])]
        missing = [str(x) for x in files if not x.is_file()]
        if missing or not files:
            raise FormatError(p, f"metadata.yaml lists storage files that are missing: "
                                 f"{missing or 'none listed'}")
        layouts = [read_into(f, log, rep, distro) for f in files]
        layout = (f"rosbag2 v{meta.get('version', '?')} mcap storage, {len(files)} file(s): "
                  + "; ".join(layouts))
    elif storage == "sqlite3":
        layout = _read_sqlite(p, log, rep, distro, meta)
    else:
        raise FormatError(p, f"storage plugin {storage!r} is not supported (expected sqlite3 or mcap)")
    return log.flight(layout, params={"ros_distro": distro, "rosbag2_version": meta.get("version")})


def _metadata(p: Path) -> dict[str, Any]:
    from ruamel.yaml import YAML, YAMLError

    where = p / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(where.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError) as e:
        raise FormatError(where, f"not a readable rosbag2 metadata file ({one_line(e)})") from e
    files = info.get("relative_file_paths", []) if isinstance(info, dict) else None
    if not (isinstance(info, dict) and isinstance(files, list) and all(isinstance(x, str) for x in files)):
        raise FormatError(where, "rosbag2_bagfile_information must be a mapping with a list of "
                                 "relative_file_paths")
    try:
        int(info.get("version", 9) or 9)
    except (TypeError, ValueError) as e:
        raise FormatError(where, f"version {info.get('version')!r} is not an integer") from e
    if not isinstance(info.get("storage_identifier", "sqlite3"), str):
        raise FormatError(where, "storage_identifier is not a string")
    return info


def _distro(meta: dict[str, Any]) -> str:
    if meta.get("ros_distro"):
        return str(meta["ros_distro"])
    return "foxy" if int(meta.get("version", 9) or 9) <= 4 else "humble"


def _read_sqlite(p: Path, log: TopicLog, rep: ImportReport, distro: str, meta: dict[str, Any]) -> str:
    mode = str(meta.get("compression_mode") or "").lower()
    if mode not in ("", "none"):
        return _read_with_rosbags(p, log, rep, distro, meta, mode)
    files = [p / Path(x).name for x in meta.get("relative_file_paths", [])] if p.is_dir() else [p]
    missing = [str(x) for x in files if not x.is_file()]
    if missing or not files:
        raise FormatError(p, f"metadata.yaml lists storage files that are missing: "
                             f"{missing or 'none listed'}")
    counts = _counts(meta) if len(files) == 1 else {}
    for f in files:
        _read_db(f, log, rep, distro, counts)
    return f"rosbag2 v{meta.get('version', '?')} sqlite3 storage, {len(files)} file(s)"


def _read_with_rosbags(p: Path, log: TopicLog, rep: ImportReport, distro: str, meta: dict[str, Any],
                       mode: str) -> str:
    """Compressed bags: rosbags' reader decompresses (file or per message); messages batched from its loop."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    try:
        reader = Reader(p)
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError, TypeError) as e:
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
        except (ReaderError, OSError, ValueError) as e:
            rep.status = "malformed"
            rep.notes.append(f"{p}: reading stopped early ({one_line(e)}); kept what was read")
        for cid, (raws, times) in pending.items():
            if raws:
                log.add(conns[cid][0].topic, RawBatch.from_messages(raws, times), conns[cid][1])
    finally:
        reader.close()
    return f"rosbag2 v{meta.get('version', '?')} sqlite3 storage, {mode} compression (read through rosbags)"


def _typestore(msgtype: str, text: str, fmt: str, distro: str) -> Any:
    if not text:
        return base_typestore(distro)
    return typestore_for(msgtype, text, "idl" if fmt.upper().endswith("IDL") else "msg", distro)


def _known(ts: Any, topic: str, msgtype: str, rep: ImportReport, distro: str) -> bool:
    if msgtype in ts.fielddefs:
        return True
    rep.notes.append(f"{topic}: no definition of {msgtype} in the bag or the {distro} store; topic ignored")
    return False


def _counts(meta: dict[str, Any]) -> dict[str, int]:
    """Message count per topic from metadata.yaml (a hint for preallocation; never trusted further)."""
    out: dict[str, int] = {}
    for x in meta.get("topics_with_message_count") or []:
        try:
            out[str(x["topic_metadata"]["name"])] = int(x["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return out


def _read_db(path: Path, log: TopicLog, rep: ImportReport, distro: str, counts: dict[str, int]) -> None:
    """One .db3 file: its topics and definitions, then the wanted messages in row order, in bulk."""
    try:
        con = sqlite3.connect(f"file:{path}?immutable=1", uri=True)
    except _SQL_ERRORS as e:
        raise FormatError(path, f"sqlite database unreadable ({one_line(e)})") from e
    con.text_factory = lambda b: b.decode("utf-8", errors="replace")
    try:
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"messages", "topics"} <= tables:
                raise FormatError(path, f"not a rosbag2 database: tables {sorted(tables)}, expected messages "
                                        f"and topics")
            defs = {}
            if "message_definitions" in tables:
                defs = {r[0]: (r[1], r[2]) for r in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions")}
            topic_rows = con.execute("SELECT id, name, type, serialization_format FROM topics "
                                     "ORDER BY id").fetchall()
            (total,) = con.execute("SELECT COUNT(*) FROM messages").fetchone()
        except _SQL_ERRORS as e:
            raise FormatError(path, f"sqlite database unreadable ({one_line(e)})") from e
        rep.records_read += int(total)
        topics: dict[int, tuple[str, Any]] = {}
        for tid, name, msgtype, ser in topic_rows:
            wanted = log.declare(name, msgtype, counts.get(name))
            if ser != "cdr":
                rep.notes.append(f"{name}: serialization {ser!r} is not CDR; topic ignored")
                continue
            enc, text = defs.get(msgtype, ("", ""))
            ts = _typestore(msgtype, text or "", enc or "", distro)
            if wanted and _known(ts, name, msgtype, rep, distro):
                topics[int(tid)] = (name, ts)
        if topics:
            _read_messages(con, path, topics, log, rep)
    finally:
        con.close()


_BULK = ("SELECT CAST(group_concat(data, x'') AS BLOB), group_concat(length(data)), group_concat(timestamp), "
         "{tids}, max(id), count(*) FROM (SELECT id, topic_id, timestamp, data FROM messages "
         "WHERE id > ? AND topic_id IN ({ids}) ORDER BY id LIMIT {n})")
"""One query per FETCH messages; the subquery's ORDER BY id fixes the order every aggregate sees."""


def _read_messages(con: sqlite3.Connection, path: Path, topics: dict[int, tuple[str, Any]], log: TopicLog,
                   rep: ImportReport) -> None:
    """Fetch FETCH rows per query, concatenated by sqlite itself (no Python object per message)."""
    single = len(topics) == 1
    query = _BULK.format(tids="min(topic_id)" if single else "group_concat(topic_id)",
                         ids=",".join(str(i) for i in topics), n=FETCH)
    last, read = -1, 0
    while True:
        try:
            data, lens, stamps, tids, last_id, count = con.execute(query, (last,)).fetchone()
        except _SQL_ERRORS as e:
            rep.status = "malformed"
            rep.notes.append(f"{path}: sqlite read failed after {read} messages ({one_line(e)}); "
                             f"kept what was read")
            return
        if not count:
            return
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
            log.add(name, RawBatch(buf, start[sel], size[sel], t[sel]), ts, cdr=True)
        last = int(last_id)
        read += int(count)


def _ints(text: str | int) -> np.ndarray:
    """The integers of a group_concat result ("1,2,3")."""
    if isinstance(text, int):
        return np.array([text], np.int64)
    return np.fromstring(text, dtype=np.int64, sep=",") if text else np.zeros(0, np.int64)
