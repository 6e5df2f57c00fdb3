"""ROS 2 bags: a folder with ``metadata.yaml`` and sqlite3 (``.db3``) or MCAP storage files.

metadata.yaml is read and checked here (the keys of its version, their shapes,
its message counts); sqlite3 storage is read by :mod:`qlog.io.ros.rosbag2_sqlite`,
MCAP storage file by file through :func:`qlog.io.ros.mcap.read_into`, so a bag cut
off mid-recording is recovered the same way as a plain MCAP file. A bare
``.db3`` file (no metadata.yaml) is read too. Bags without embedded definitions
(metadata before v4) are decoded with the rosbags store of their ROS distro.

Damage: an unreadable or incomplete metadata.yaml is reported and the storage
files in the folder are read without it; a listed storage file that is absent is
missing (status truncated). The message counts metadata.yaml declares (per
topic, in total) are checked against what the storage holds.
"""

from __future__ import annotations

import re
import sqlite3
from pathlib import Path
from typing import Any

from qlog.errors import FormatError
from qlog.flight import Flight
from qlog.io import ImportOptions
from qlog.io.report import ImportReport
from qlog.io.ros.importer import TopicLog, one_line
from qlog.io.ros.rosbag2_sqlite import SQL_ERRORS, read_sqlite

NAME = "rosbag2"
SQLITE_MAGIC = b"SQLite format 3\x00"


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
    except SQL_ERRORS:
        # a cut or damaged database refuses queries, but its schema (page 1) still names the bag's tables;
        # read() then recovers what the rest of the file holds
        with open(p, "rb") as f:
            head = f.read(1 << 16)
        names = {m.decode() for m in re.findall(rb'CREATE TABLE "?(\w+)', head)}
    return {"messages", "topics"} <= names


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a ROS 2 bag folder (sqlite3 or mcap storage) or a bare ``.db3`` file."""
    p = Path(path)
    rep = ImportReport(format=NAME)
    log = TopicLog(p, NAME, __name__, options, rep)
    meta = _metadata_or_files(p, rep) if p.is_dir() else {}
    storage = meta.get("storage_identifier", "sqlite3")
    distro = _distro(meta)
    found: dict[str, int] = {}
    if storage == "mcap":
        from qlog.io.ros.mcap import read_into
        files = _storage_files(p, meta, rep)
        layouts = [read_into(f, log, rep, distro, found) for f in files]
        layout = (f"rosbag2 v{meta.get('version', '?')} mcap storage, {len(files)} file(s): "
                  + "; ".join(layouts))
    elif storage == "sqlite3":
        files = _storage_files(p, meta, rep)
        counts = _counts(meta) if len(files) == 1 else {}
        layout = read_sqlite(p, files, log, rep, distro, meta, counts, found)
    else:
        raise FormatError(p, f"storage plugin {storage!r} is not supported (expected sqlite3 or mcap)")
    if meta.get("version") is not None:
        _check_counts(p, meta, found, rep)
    return log.flight(layout, params={"ros_distro": distro, "rosbag2_version": meta.get("version")})


def _storage_files(p: Path, meta: dict[str, Any], rep: ImportReport | None = None) -> list[Path]:
    """The storage files metadata.yaml lists; absent ones (a split bag cut short) are reported to ``rep``."""
    files = [p / Path(x).name for x in meta.get("relative_file_paths", [])] if p.is_dir() else [p]
    there = [x for x in files if x.is_file()]
    if not there or len(there) < len(files) and rep is None:
        missing = [str(x) for x in files if not x.is_file()]
        raise FormatError(p, f"metadata.yaml lists storage files that are missing: {missing or 'none listed'}")
    for x in files:
        if not x.is_file() and rep is not None:
            rep.miss(0, None, f"{x.name}: listed in metadata.yaml, absent from the folder")
    return there


REQUIRED = {1: ("version", "storage_identifier", "relative_file_paths", "duration", "starting_time",
                "message_count", "topics_with_message_count"),
            3: ("compression_format", "compression_mode"), 5: ("files",), 6: ("custom_data",),
            8: ("ros_distro",)}
"""metadata.yaml keys by the version that introduced them (rosbag2's version history)."""


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _ns(key: str) -> Any:
    return lambda d: isinstance(d, dict) and _is_int(d.get(key))


def _topic_entry(x: Any) -> bool:
    m = x.get("topic_metadata") if isinstance(x, dict) else None
    return (isinstance(m, dict) and _is_int(x.get("message_count"))
            and all(isinstance(m.get(k), str) for k in ("name", "type", "serialization_format")))


def _file_entry(x: Any) -> bool:
    return (isinstance(x, dict) and isinstance(x.get("path"), str) and _is_int(x.get("message_count"))
            and _ns("nanoseconds")(x.get("duration")) and _ns("nanoseconds_since_epoch")(x.get("starting_time")))


_SHAPES = {
    "duration": _ns("nanoseconds"), "starting_time": _ns("nanoseconds_since_epoch"), "message_count": _is_int,
    "topics_with_message_count": lambda v: isinstance(v, list) and all(map(_topic_entry, v)),
    "compression_format": lambda v: isinstance(v, str), "compression_mode": lambda v: isinstance(v, str),
    "files": lambda v: isinstance(v, list) and all(map(_file_entry, v)),
    "custom_data": lambda v: v is None or isinstance(v, dict), "ros_distro": lambda v: isinstance(v, str),
}
"""What each metadata.yaml value must look like (rosbag2's metadata schema)."""


def _metadata_or_files(p: Path, rep: ImportReport) -> dict[str, Any]:
    """metadata.yaml, checked; if it is unusable, the storage files found in the folder (and a report)."""
    where = p / "metadata.yaml"
    try:
        meta, problems = _metadata(p)
    except FormatError as e:
        files = sorted(p.glob("*.db3")) or sorted(p.glob("*.mcap"))
        if not files:
            raise
        found = f"read the {len(files)} storage file(s) in the folder without it"
        if where.is_file():
            rep.lose(0, where.stat().st_size, f"metadata.yaml: {e.problem}; {found}")
        else:
            rep.status = "truncated"              # rosbag2 writes metadata.yaml when a recording is closed
            rep.notes.append(f"no metadata.yaml (the recording was not closed); {found}")
        return {"storage_identifier": "mcap" if files[0].suffix == ".mcap" else "sqlite3",
                "relative_file_paths": [f.name for f in files]}
    if problems:
        rep.lose(0, where.stat().st_size, "metadata.yaml: " + "; ".join(problems))
    return meta


def _metadata(p: Path) -> tuple[dict[str, Any], list[str]]:
    """The bag information of metadata.yaml and what is missing or inconsistent in it."""
    from ruamel.yaml import YAML, YAMLError

    where = p / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(where.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError, ValueError, RecursionError) as e:
        raise FormatError(where, f"not a readable rosbag2 metadata file ({one_line(e)})") from e
    files = info.get("relative_file_paths", []) if isinstance(info, dict) else None
    if not (isinstance(info, dict) and isinstance(files, list) and all(isinstance(x, str) for x in files)):
        raise FormatError(where, "rosbag2_bagfile_information must be a mapping with a list of "
                                 "relative_file_paths")
    version = info.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= 99:
        raise FormatError(where, f"version {version!r} is not a rosbag2 metadata version")
    if not isinstance(info.get("storage_identifier", "sqlite3"), str):
        raise FormatError(where, "storage_identifier is not a string")
    problems = []
    need = [k for v, keys in REQUIRED.items() if version >= v for k in keys if k not in info]
    if need:
        problems.append(f"keys missing for version {version}: {', '.join(need)}")
    bad = [k for k, ok in _SHAPES.items() if k in info and not ok(info[k])]
    if bad:
        problems.append(f"values of the wrong shape: {', '.join(bad)}")
    topics = _counts(info)
    total = info.get("message_count")
    if isinstance(total, int) and "topics_with_message_count" in info and sum(topics.values()) != total:
        problems.append(f"message_count {total} but the topics' counts sum to {sum(topics.values())}")
    per_file = info.get("files")
    if version >= 5 and isinstance(per_file, list) and len(per_file) != len(files):
        problems.append(f"{len(files)} relative_file_paths but {len(per_file)} files entries")
    return info, problems


def _check_counts(p: Path, meta: dict[str, Any], found: dict[str, int], rep: ImportReport) -> None:
    """Compare the message counts metadata.yaml declares with the messages in the storage files.

    ``found`` holds per-topic counts of what was read (sqlite3: the decoded topics, plus ``""`` for the
    table's row count; mcap: every topic).
    """
    declared = _counts(meta)
    total = found.pop("", None)
    pairs = [(t, n, found[t]) for t, n in declared.items() if t in found]
    if total is not None and total >= 0 and isinstance(meta.get("message_count"), int):
        pairs.append(("(all topics)", int(meta["message_count"]), total))
    fewer = [f"{t}: {n} declared, {k} read" for t, n, k in pairs if k < n]
    more = [f"{t}: {n} declared, {k} read" for t, n, k in pairs if k > n]
    if not (fewer or more) or rep.lost_bytes or rep.missing_bytes:
        if fewer or more:
            rep.notes.append("metadata.yaml message counts not met (explained by the damage reported): "
                             + "; ".join(fewer + more))
        return
    if fewer:                                    # the storage is whole by its own account: damage inside
        rep.status = "malformed"
        rep.notes.append(f"metadata.yaml declares more messages than the storage holds, which is whole by its "
                         f"own header ({'; '.join(fewer)}): rows lost inside it, or a wrong metadata.yaml")
    if more:
        rep.lose(0, (p / "metadata.yaml").stat().st_size, f"metadata.yaml declares fewer messages than the "
                                                          f"storage holds ({'; '.join(more)})")


def _distro(meta: dict[str, Any]) -> str:
    if meta.get("ros_distro"):
        return str(meta["ros_distro"])
    return "foxy" if int(meta.get("version", 9) or 9) <= 4 else "humble"


def _counts(meta: dict[str, Any]) -> dict[str, int]:
    """Message count per topic from metadata.yaml: declarations to check, and preallocation hints."""
    out: dict[str, int] = {}
    entries = meta.get("topics_with_message_count")
    for x in entries if isinstance(entries, list) else []:
        try:
            out[str(x["topic_metadata"]["name"])] = int(x["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return out
