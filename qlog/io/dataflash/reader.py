"""ArduPilot DataFlash (``.bin``) importer: pymavlink's DFReader decodes the messages,
:mod:`qlog.io.dataflash.streams` converts them.

Time is the messages' boot clock: ``TimeUS`` (µs) in modern logs, ``TimeMS`` (ms) in legacy (2014-era)
logs; a legacy GPS message's ``TimeMS`` is GPS-week time and is never used as boot time. The importer
walks the message framing itself to report skipped bytes and an incomplete last message (a truncated
file keeps everything before the damage). Segments come from the land-detector events
(EV 28 NOT_LANDED / 18 LAND_COMPLETE / 11 DISARMED), else from :mod:`qlog.io.segments`' heuristics.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import math
import os
import re
import sys
import tempfile
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.errors import FormatError, Issue, MissingDataError, MissingDependencyError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, kind_of
from qlog.io import ImportOptions, sha256_of
from qlog.io.dataflash import repair as dfr
from qlog.io.dataflash import streams as dfs
from qlog.io.report import ImportReport, StreamReport, finish_report
from qlog.io.segments import with_segments
from qlog.io.sniff import head_bytes

NAME = "dataflash"
IMPORTER_VERSION = f"{__version__}+dataflash1"
CLOCK = "ArduPilot time since boot"
HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LEN = 89


def detect(path: Path) -> bool:
    """A file starting with a DataFlash FMT message (0xA3 0x95 0x80, length 89)."""
    head = head_bytes(path, 5)
    return len(head) == 5 and head[:3] == HEAD + bytes([FMT_TYPE]) and head[4] == FMT_LEN


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a DataFlash log.

    Raises
    ------
    FormatError
        Not a DataFlash log, or no message could be decoded.
    MissingDataError
        None of the messages the importer converts is logged.
    """
    p = Path(path)
    rep = ImportReport(format=NAME)
    data = _read_bytes(p)
    found: list[tuple[int, int]] = []
    _scan_framing(data, rep, found)
    try:
        msgs, params, printed = _collect(p)
    except FormatError as e:
        msgs, params, printed = _reread(p, data, found, e, rep)
    _chatter(printed, rep)
    if not msgs:
        raise FormatError(p, "no DataFlash messages could be decoded")
    legacy = not any("TimeUS" in cols for cols in msgs.values())
    rep.time_source = ("legacy TimeMS (ms since boot; GPS TimeMS is GPS-week time and not used)" if legacy
                       else "TimeUS (µs since boot)")
    rep.layout = "DataFlash, " + ("legacy TimeMS messages" if legacy else "TimeUS messages with FMTU units")
    rep.records_read = int(msgs.pop("_count", {}).get("n", 0))
    dfr.drop_time_spikes(msgs, rep, _lose)
    series = dfs.series(msgs, params, rep)
    if not series:
        raise MissingDataError(f"{p}: no IMU, motor, EKF, attitude, throttle or battery message found; logged: "
                               f"{', '.join(sorted(msgs))}")
    t0_us = math.floor(min(s.t_us[0] for s in series.values()))
    streams = {}
    for name, s in series.items():
        rep.streams[name] = StreamReport(0, 0.0, 0.0, duplicates=s.duplicates, out_of_order=s.out_of_order,
                                         time_handling=f"{s.attrs.get('source', '')} {s.attrs.get('time_field', '')}"
                                                       f"; sorted, first of duplicated stamps kept")
        streams[name] = STREAM_TYPES[kind_of(name)]((s.t_us - t0_us) * 1e-6, attrs=s.attrs, **s.fields)
    used = {str(s.attrs.get("source", "")).split("[")[0].split(" ")[0] for s in series.values()}
    rep.records_kept = int(sum(len(c["_boot_us"]) for k, c in msgs.items() if k in used or
                               (k in ("ISBH", "ISBD") and "ISBH/ISBD" in used)))
    info = dfs.info(msgs, t0_us)
    meta = FlightMeta(t0_ns=int(t0_us) * 1000, clock=CLOCK, name=p.stem,
                      sources=(Source(str(p), sha256_of(p), NAME, __name__, IMPORTER_VERSION),),
                      params={**params.first, "changed_parameters": params.changes(t0_us), "info": info})
    end_issue = _end_evidence(msgs, t0_us, rep)
    flight = finish_report(Flight(meta, streams), rep, nominal_hz=dfs.nominal(params, streams))
    if end_issue is not None:
        flight = flight.add_issues(end_issue)
    land = dfs.landed(msgs, t0_us)
    return with_segments(flight, landed=land)


def _read_bytes(p: Path) -> bytes:
    try:
        data = p.read_bytes()
    except OSError as e:
        raise FormatError(p, f"cannot read the file: {e}") from e
    if not data.startswith(HEAD + bytes([FMT_TYPE])):
        raise FormatError(p, f"not a DataFlash log: expected the FMT header a3 95 80, found {data[:3].hex(' ')}", 0)
    return data


def _reread(p: Path, data: bytes, found: list[tuple[int, int]], error: FormatError,
            rep: ImportReport) -> tuple[dict[str, dict[str, Any]], Params, str]:
    """Read a copy of the accepted messages without unusable definitions, after pymavlink failed on the file."""
    clean, new_at, old_at, dropped = dfr.sanitized(data, found)
    if clean == data or not clean:
        raise error
    with tempfile.TemporaryDirectory() as d:
        q = Path(d) / p.name
        q.write_bytes(clean)
        try:
            msgs, params, printed = _collect(q)
        except FormatError:
            raise error from None
    for cols in msgs.values():
        if "_start" in cols:
            k = np.clip(np.searchsorted(new_at, cols["_start"], side="right") - 1, 0, max(len(new_at) - 1, 0))
            cols["_start"] = old_at[k] + (cols["_start"] - new_at[k])
    rep.notes.append(f"pymavlink failed on the file ({str(error).split('; ', 1)[-1]}); re-read without the "
                     f"damaged bytes and {dropped} unusable format definition(s)")
    return msgs, params, printed


def _scan_framing(data: bytes, rep: ImportReport, found: list[tuple[int, int]] | None = None) -> None:
    """Walk the messages (lengths from the FMT messages) to find skipped bytes and a truncated last message;
    ``found`` receives (start, size) of every accepted message."""
    lengths = {FMT_TYPE: FMT_LEN}
    n = len(data)
    pos = 0
    while pos + 3 <= n:
        if data[pos:pos + 2] == HEAD and data[pos + 2] in lengths:
            typ = data[pos + 2]
            size = lengths[typ]
            if pos + size > n:
                rep.truncated_tail_bytes = n - pos
                return
            if typ == FMT_TYPE and data[pos + 4] >= 3:
                lengths[data[pos + 3]] = data[pos + 4]
            if found is not None:
                found.append((pos, size))
            pos += size
            continue
        nxt = data.find(HEAD, pos + 1)
        while nxt >= 0 and nxt + 2 < n and data[nxt + 2] not in lengths:
            nxt = data.find(HEAD, nxt + 1)
        stop = n if nxt < 0 else nxt
        if stop == n and n - pos < 3 + 1:
            rep.truncated_tail_bytes = n - pos
            return
        _lose(rep, pos, stop, "bytes outside any known message (unknown type or lost framing)")
        pos = stop
    if pos < n:
        rep.truncated_tail_bytes = n - pos


def _end_evidence(msgs: dict[str, dict[str, Any]], t0_us: float, rep: ImportReport) -> Issue | None:
    """Whether the log ends where logging ended: DataFlash has no end marker or message count, so the evidence
    is the vehicle's state at the end (ArduPilot logs the ARMED/DISARMED and land-detector events).

    Sets ``rep.truncated_reason`` when the log ends armed or airborne; returns an Issue when the end is unmarked.
    """
    ev = msgs.get("EV", {})
    ids = ev["Id"].astype(int) if "Id" in ev else np.zeros(0, dtype=int)
    t = ev.get("_boot_us", np.zeros(0))
    if rep.truncated_tail_bytes:
        return None

    def last(kinds: tuple[int, ...]) -> tuple[int, float] | None:
        k = np.flatnonzero(np.isin(ids, kinds))
        return (int(ids[k[-1]]), float(t[k[-1]])) if len(k) else None

    def at(t_us: float) -> str:
        return f"t = {(t_us - t0_us) * 1e-6:.2f} s" if math.isfinite(t_us) else "an unknown time"

    arm = last((dfs.EV_ARMED, dfs.EV_DISARMED))
    land = last((dfs.EV_NOT_LANDED, dfs.EV_LAND_COMPLETE))
    if arm is not None and arm[0] == dfs.EV_DISARMED:
        return None
    what = None
    if arm is not None:
        what = f"armed (ARMED event at {at(arm[1])}, no DISARMED after it)"
    elif land is not None and land[0] == dfs.EV_NOT_LANDED:
        what = f"airborne (NOT_LANDED event at {at(land[1])}, no LAND_COMPLETE or DISARMED after it)"
    if what is not None:
        rep.truncated_reason = (f"the log ends while the vehicle is {what}: the file was cut or logging stopped "
                                f"before disarming")
        return None
    return Issue("unmarked_end", "the log's end is unmarked: DataFlash has no end marker and the log holds no "
                                 "ARMED/DISARMED event, so a file cut at a message boundary cannot be detected",
                 "file")


_BAD_HEADER = re.compile(r"^bad header", re.MULTILINE)
_SKIPPED = re.compile(r"Skipped (\d+) bad bytes")
_UNKNOWN = re.compile(r"^unknown msg type", re.MULTILINE)


def _chatter(printed: str, rep: ImportReport) -> None:
    """What pymavlink printed while parsing, as counts and a few distinct notes."""
    bad, unknown = len(_BAD_HEADER.findall(printed)), len(_UNKNOWN.findall(printed))
    skipped = sum(int(n) for n in _SKIPPED.findall(printed))
    if bad or unknown or skipped:
        rep.notes.append(f"pymavlink resynchronised: {bad} bad message header(s), {unknown} unknown message "
                         f"type(s), {skipped} byte(s) skipped")
    rest = [x.strip() for x in printed.splitlines() if x.strip() and not _BAD_HEADER.match(x.strip())
            and not _UNKNOWN.match(x.strip()) and "Skipped" not in x]
    rep.notes.extend(list(dict.fromkeys(rest))[:5])


@contextlib.contextmanager
def _quiet() -> Iterator[io.StringIO]:
    """Capture what pymavlink writes, from Python and from its C indexer, on stdout and stderr."""
    buf = io.StringIO()
    for f in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            f.flush()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:
        saved = None
    with tempfile.TemporaryFile() as tmp:
        if saved is not None:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
        try:
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                yield buf
        finally:
            if saved is not None:
                with contextlib.suppress(Exception):
                    ctypes.CDLL(None).fflush(None)
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                os.close(saved[0])
                os.close(saved[1])
                tmp.seek(0)
                buf.write(tmp.read().decode("utf-8", "replace"))


def _lose(rep: ImportReport, start: int, end: int, reason: str) -> None:
    if len(rep.lost_bytes) >= 100:
        last = rep.lost_bytes[-1]
        last.update(end=int(end), reason="further damaged regions merged: " + reason)
        return
    rep.lose(start, end, reason)


class Params:
    """PARM messages: the first value of each parameter and the later changes (t_us, name, value)."""

    def __init__(self) -> None:
        self.first: dict[str, float | str] = {}  # a non-finite value as its text ("nan"), for JSON
        self._changes: list[tuple[float, str, float]] = []

    def add(self, t_us: float | None, name: str, value: float) -> None:
        value = float(value)
        if name not in self.first:
            self.first[name] = value if math.isfinite(value) else str(value)
        elif self.first.get(name) != value and (not self._changes or self._changes[-1][1:] != (name, value)):
            self._changes.append((t_us if t_us is not None else float("nan"), name, value))

    def get(self, name: str, default: float | None = None) -> Any:
        return self.first.get(name, default)

    def changes(self, t0_us: float) -> list[list[Any]]:
        return [[round((t - t0_us) * 1e-6, 6) if math.isfinite(t) else None, k, v] for t, k, v in self._changes]


def _collect(p: Path) -> tuple[dict[str, dict[str, Any]], Params, str]:
    """Columns (name -> array or list) of every wanted message type, the parameters, pymavlink's printout."""
    try:
        from pymavlink import DFReader
    except ImportError as e:
        raise MissingDependencyError("reading DataFlash needs pymavlink: pip install pymavlink") from e
    rows: dict[str, list[list[Any]]] = defaultdict(list)
    fmts: dict[str, Any] = {}
    params = Params()
    last_boot_us = None
    count = 0
    try:
        with _quiet() as out:
            reader = DFReader.DFReader_binary(str(p), zero_time_base=True)
            while True:
                m = reader.recv_msg()
                if m is None:
                    break
                count += 1
                name = m.fmt.name
                cols = m.fmt.columns
                if cols and cols[0] == "TimeUS":
                    last_boot_us = float(m._elements[0])
                elif cols and cols[0] == "TimeMS" and name not in ("GPS", "GPS2"):
                    last_boot_us = float(m._elements[0]) * 1000.0
                if name == "PARM":
                    params.add(last_boot_us, m.Name, m.Value)
                    continue
                if name not in dfs.WANTED:
                    continue
                if name in fmts and fmts[name] is not m.fmt and fmts[name].columns != cols:
                    continue  # a redefined format: keep the first layout only
                fmts.setdefault(name, m.fmt)
                el = list(m._elements)
                el.append(last_boot_us)
                el.append(getattr(reader, "offset", 0) - m.fmt.len)
                rows[name].append(el)
    except Exception as e:  # pymavlink raises many kinds on corrupt FMT definitions; this is the adapter boundary
        if not rows:
            raise FormatError(p, f"DataFlash definitions are corrupt; pymavlink failed with "
                                 f"{type(e).__name__}: {e}") from e
        out.write(f"decoding stopped early: pymavlink failed with {type(e).__name__}: {e}\n")
    cols = {name: _columns(fmts[name], r) for name, r in rows.items()}
    if cols:
        cols["_count"] = {"n": count}
    return cols, params, out.getvalue()


def _columns(fmt: Any, rows: list[list[Any]]) -> dict[str, Any]:
    cols: dict[str, Any] = {}
    for i, (c, f, mul) in enumerate(zip(fmt.columns, fmt.format, fmt.msg_mults)):
        vals = [r[i] for r in rows]
        if f == "a":
            cols[c] = np.array([np.frombuffer(bytes(v), dtype="<i2") if isinstance(v, (bytes, bytearray))
                                else np.asarray(v, dtype=np.int16) for v in vals])
        elif f in "nNZ":
            cols[c] = [v.decode("utf-8", "replace").rstrip("\0") if isinstance(v, bytes) else str(v) for v in vals]
        else:
            a = np.asarray(vals, dtype=np.float64)
            cols[c] = a * mul if mul is not None else a
    cols["_boot_us"] = np.array([np.nan if r[-2] is None else r[-2] for r in rows], dtype=np.float64)
    cols["_start"] = np.array([r[-1] for r in rows], dtype=np.int64)
    cols["_length"] = int(fmt.len)
    return cols
