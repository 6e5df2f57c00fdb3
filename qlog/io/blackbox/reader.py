"""Betaflight / INAV / Cleanflight blackbox importer (``.bbl``, ``.bfl``, ``.txt`` flash dumps and SD logs).

Every log in the file is decoded (:mod:`qlog.io.blackbox.decode`); logs without usable main frames
(empty, header only, damaged beyond the decoder's resynchronisation) are reported with their reason and
left out. The kept logs form one flight: each keeps the flight controller's clock (µs since boot) unless it
does not start after the previous one (a reboot), in which case it is shifted to start ``LOG_GAP_S`` after
the previous log's end (the shift is in ``report["logs"]``). ``meta.segments`` are the kept logs' spans
(Betaflight starts a log on arming and ends it on disarming); ``log_index=N`` (``--opt log_index=N``,
1-based, the file's own numbering as in blackbox-log-viewer) imports only log N.

Streams: ``imu`` (pre-filter gyro from gyroUnfilt or debug GYRO_SCALED when logged, else gyroADC, with
accSmooth), ``imu_filtered`` (gyroADC, when imu holds the pre-filter gyro), ``motors`` (motor[] as
command_norm, eRPM as rpm), ``thrust`` (mixer throttle), ``battery`` (vbatLatest, amperageLatest).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.errors import FormatError, Issue, QlogError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, kind_of
from qlog.io import ImportOptions, sha256_of
from qlog.io.blackbox import decode as dec
from qlog.io.blackbox import header as bh
from qlog.io.blackbox import repair as br
from qlog.io.blackbox.streams import Columns, debug_mode_name, series
from qlog.io.px4.topics import Series
from qlog.io.report import ImportReport, StreamReport, finish_report
from qlog.io.sniff import head_bytes

NAME = "blackbox"
IMPORTER_VERSION = f"{__version__}+blackbox1"
CLOCK = "flight controller time since boot (blackbox time field)"
DETECT_BYTES = 1 << 16
LOG_GAP_S = 1.0
MIN_FRAMES = 2
_EVENT_NAMES = {0: "sync beep", 13: "in-flight adjustment", 14: "logging resume", 15: "disarm",
                30: "flight mode change", 255: "end of log"}


@dataclass
class Log:
    """One log of the file: its header and either the decoded data or why it is not used."""

    index: int
    header: bh.Header
    result: dict[str, Any] | None = None
    reason: str = ""
    streams: dict[str, Series] = field(default_factory=dict)
    offset_us: int = 0

    @property
    def ok(self) -> bool:
        return not self.reason

    @property
    def decoded(self) -> dict[str, Any]:
        """The decoder's arrays (:func:`qlog.io.blackbox.decode.run`); every usable log has them."""
        if self.result is None:
            raise ValueError(f"log {self.index} was not decoded ({self.reason or 'no reason given'})")
        return self.result


def detect(path: Path) -> bool:
    """A file whose first 64 KiB hold a blackbox log header line."""
    return bh.MAGIC in head_bytes(path, DETECT_BYTES)


def read(path: Path, options: ImportOptions) -> Flight:
    """Import the logs of a blackbox file (all usable ones, or ``options.extra["log_index"]``).

    Raises
    ------
    FormatError
        No log header, or no log with usable data.
    QlogError
        ``log_index`` names a log that does not exist or holds no usable data.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise FormatError(p, f"cannot read the file: {e}") from e
    spans = bh.split_logs(data)
    if not spans:
        raise FormatError(p, "no blackbox log header ('H Product:Blackbox flight data recorder by Nicholas "
                             "Sherlock') found")
    rep = ImportReport(format=NAME, time_source="main-frame 'time' field: µs since flight-controller boot "
                                                "(32-bit, unwrapped), one clock per log")
    rep.layout = f"{len(spans)} log(s)"
    wanted = _wanted(options, len(spans))
    if spans[0][0] and not br.padding(data[:spans[0][0]]):
        rep.lose(0, spans[0][0], "bytes before the first log header (not a blackbox log, or a damaged log start)")
    headers = [bh.parse_header(data, s, e) for s, e in spans]
    plans = [br.plan_of(h) for h in headers]
    logs = [_decode(data, i, headers, plans, rep) for i in range(len(spans)) if wanted is None or i + 1 == wanted]
    good = [lg for lg in logs if lg.ok]
    if wanted is not None and not good:
        raise QlogError(f"{p}: log {wanted} holds no usable data: {logs[0].reason}")
    if not good:
        raise FormatError(p, f"none of the {len(logs)} log(s) holds usable data: "
                             + "; ".join(f"log {lg.index}: {lg.reason}" for lg in logs[:5])
                             + (" ..." if len(logs) > 5 else ""))
    _report_bad(logs, rep)
    for lg in good:
        lg.streams = series(lg.header, Columns(lg.header.frames["I"]["name"], lg.decoded["main"]),
                            lg.decoded["main"][:, 1].astype(np.float64), rep)
    _place(good, rep)
    t0_us = int(min(min(s.t_us[0] for s in lg.streams.values()) + lg.offset_us for lg in good
                    if lg.streams))
    streams = _join(good, t0_us, rep)
    if not streams:
        raise FormatError(p, "the logs hold no gyro, accelerometer, motor, throttle or battery fields")
    first = good[0].header
    params = bh.params_of(first)
    params["blackbox_logs"] = rep_logs = [_summary(lg, t0_us) for lg in logs]
    params["debug_mode_name"] = debug_mode_name(first)
    rep.notes[:] = list(dict.fromkeys(rep.notes))
    rep.conversions[:] = list(dict.fromkeys(rep.conversions))
    meta = FlightMeta(t0_ns=t0_us * 1000, clock=CLOCK, name=p.stem,
                      sources=(Source(str(p), sha256_of(p), NAME, __name__, IMPORTER_VERSION),), params=params)
    flight = Flight(meta, streams)
    flight = finish_report(flight, rep, nominal_hz=_nominal(first, streams))
    segs = tuple((r["t_start_s"], r["t_end_s"]) for r in rep_logs if r["kept"] and r["t_end_s"] > r["t_start_s"])
    report = {**flight.meta.report, "logs": rep_logs,
              "segmentation": {"method": "blackbox logs (one per arming)", "segments": len(segs)}}
    issues = [Issue("segment", f"log {r['index']}: {r['t_start_s']:.2f}-{r['t_end_s']:.2f} s ({r['duration_s']:.1f} s)",
                    f"log {r['index']}") for r in rep_logs if r["kept"]]
    return flight.with_meta(segments=segs, report=report).add_issues(*issues)


def _wanted(options: ImportOptions, n: int) -> int | None:
    v = options.extra.get("log_index")
    if v is None:
        return None
    try:
        k = int(v)
    except (TypeError, ValueError) as e:
        raise QlogError(f"log_index must be an integer, got {v!r}") from e
    if not 1 <= k <= n:
        raise QlogError(f"log_index {k} does not exist: the file holds {n} log(s), numbered 1-{n}")
    return k


def _decode(data: bytes, k: int, headers: list[bh.Header], plans: list[Any], rep: ImportReport) -> Log:
    h, plan = br.recover(k, headers, plans, rep.notes)
    index, end = k + 1, headers[k].end
    for s0, e0, why in h.damaged:
        rep.lose(s0, e0, f"log {index}: {why}")
    lg = Log(index, h)
    if h.data_start >= end:
        last = end == len(data) or br.padding(data[h.data_start:])
        lg.reason = "header only, no data frames" + (" (the file ends inside the header)" if last else "")
        if last:
            rep.truncated_tail_bytes = max(rep.truncated_tail_bytes, len(data) - h.start)
        return lg
    if isinstance(plan, str):
        lg.reason = f"header unusable: {plan}"
        rep.lose(h.data_start, end, f"log {index}: data not decoded: header unusable: {plan}")
        return lg
    r = dec.run(data[h.data_start:end], *plan)
    lg.result = r
    st = r["stats"]
    base = h.data_start
    for s0, e0, why in r["lost"]:
        rep.lose(base + int(s0), base + int(e0), f"log {index}: {dec.LOST_REASONS.get(int(why), 'damaged')}")
    if st[dec.LOST_DROPPED]:
        rep.notes.append(f"log {index}: {int(st[dec.LOST_DROPPED])} further damaged regions not listed")
    for slot, why in ((dec.CORRUPT, "corrupt frame"), (dec.DESYNC_I, "I-frame with a time/iteration jump"),
                      (dec.DESYNC_P, "P-frame with a time/iteration jump"),
                      (dec.NOREF_P, "P-frame without a valid reference frame (after damage, before the next I-frame)"),
                      (dec.BAD_EVENT, "event frame of an unknown type"),
                      (dec.RETRACTED, "main frame decoded from a false first frame (damage at the log's start)")):
        rep.skip(why, int(st[slot]))
    rep.records_read += int(sum(st[k] for k in range(dec.VALID_I, dec.VALID_E + 1))
                            + st[dec.CORRUPT] + st[dec.DESYNC_I] + st[dec.DESYNC_P] + st[dec.NOREF_P] + st[dec.BAD_EVENT]
                            + st[dec.RETRACTED])
    if st[dec.TRUNC_AT]:
        at = base + int(st[dec.TRUNC_AT]) - 1
        if end == len(data):
            rep.truncated_tail_bytes = end - at
        else:
            rep.lose(at, end, f"log {index} ends inside a frame (logging cut off) before the next log")
    elif not st[dec.END_MARKER]:
        if end == len(data):
            rep.truncated_reason = (f"log {index} has no end-of-log marker: the file ends at a frame boundary "
                                    f"(cut, or logging stopped by power loss)")
        else:
            rep.notes.append(f"log {index}: no end-of-log marker before the next log (logging stopped by a "
                             f"reset or power loss)")
    tail = end - (base + int(st[dec.END_POS]))
    if st[dec.END_MARKER] and tail > 0 and not br.padding(data[end - tail:end]):
        rep.lose(end - tail, end, f"bytes after log {index}'s end-of-log marker that are not a log "
                                  f"(a damaged log start, or foreign data)")
    n = len(r["main"])
    if n < MIN_FRAMES:
        lg.reason = ("no main frames" if n == 0 else "only 1 main frame") + (
            " (header and events only: logging paused)" if st[dec.END_MARKER] else " (log truncated)")
    rep.records_kept += n + len(r["slow"]) if not lg.reason else 0
    if lg.reason:
        rep.skip("frame of an unused log", n + len(r["slow"]))
    _events(lg, rep)
    return lg


def _events(lg: Log, rep: ImportReport) -> None:
    ev = lg.decoded["events"]
    if not len(ev) or lg.reason:
        return
    kinds: defaultdict[str, int] = defaultdict(int)
    for t, *_ in ev:
        kinds[_EVENT_NAMES.get(int(t), f"event {int(t)}")] += 1
    rep.notes.append(f"log {lg.index} events: " + ", ".join(f"{k} x{v}" for k, v in kinds.items()))


def _report_bad(logs: list[Log], rep: ImportReport) -> None:
    by_reason: dict[str, list[int]] = defaultdict(list)
    for lg in logs:
        if not lg.ok:
            by_reason[lg.reason].append(lg.index)
    for why, idx in by_reason.items():
        rep.notes.append(f"log(s) {_ranges(idx)} not used: {why}")
        rep.unavailable[f"log {_ranges(idx)}"] = why


def _ranges(idx: list[int]) -> str:
    out, run = [], [idx[0]]
    for k in idx[1:]:
        if k == run[-1] + 1:
            run.append(k)
        else:
            out.append(run)
            run = [k]
    out.append(run)
    return ", ".join(f"{r[0]}" if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in out)


def _place(good: list[Log], rep: ImportReport) -> None:
    """Offsets that put each log after the previous one on one time axis."""
    end_us = None
    for lg in good:
        if not lg.streams:
            continue
        t_lo = min(s.t_us[0] for s in lg.streams.values())
        t_hi = max(s.t_us[-1] for s in lg.streams.values())
        if end_us is not None and t_lo <= end_us:
            lg.offset_us = math.ceil(end_us + LOG_GAP_S * 1e6 - t_lo)
            rep.notes.append(f"log {lg.index} restarts the clock (flight-controller reboot): shifted by "
                             f"{lg.offset_us * 1e-6:+.3f} s to follow the previous log")
        end_us = t_hi + lg.offset_us


def _join(good: list[Log], t0_us: int, rep: ImportReport) -> dict[str, Any]:
    out = {}
    names = list(dict.fromkeys(n for lg in good for n in lg.streams))
    for name in names:
        parts = [(lg, lg.streams[name]) for lg in good if name in lg.streams]
        t = np.concatenate([(s.t_us + lg.offset_us - t0_us) * 1e-6 for lg, s in parts])
        keys = list(dict.fromkeys(k for _, s in parts for k in s.fields))
        if any(set(s.fields) != set(keys) for _, s in parts):
            keys = [k for k in keys if all(k in s.fields for _, s in parts)]
            rep.notes.append(f"{name}: fields differ between logs; kept those all logs have: {keys}")
        widths = {s.fields[k].shape[1:] for _, s in parts for k in keys}
        if not keys or len(widths) > 1:
            rep.notes.append(f"{name}: logs disagree on the stream's shape; only log {parts[0][0].index}'s kept")
            parts = parts[:1]
            t = (parts[0][1].t_us + parts[0][0].offset_us - t0_us) * 1e-6
            keys = list(parts[0][1].fields)
        fields = {k: np.concatenate([s.fields[k] for _, s in parts]) for k in keys}
        attrs = dict(parts[0][1].attrs)
        rep.streams[name] = StreamReport(0, 0.0, 0.0, duplicates=sum(s.duplicates for _, s in parts),
                                         out_of_order=sum(s.out_of_order for _, s in parts),
                                         time_handling="main-frame time field; stamps sorted, first of "
                                                       "duplicated stamps kept")
        out[name] = STREAM_TYPES[kind_of(name)](t, attrs=attrs, **fields)
    return out


def _summary(lg: Log, t0_us: int) -> dict[str, Any]:
    d: dict[str, Any] = {"index": lg.index, "kept": lg.ok, "reason": lg.reason,
                         "byte_start": lg.header.start, "byte_end": lg.header.end,
                         "firmware": lg.header.firmware, "craft": lg.header.values.get("Craft name", "")}
    if lg.result is not None:
        st = lg.result["stats"]
        d.update(frames_i=int(st[dec.VALID_I]), frames_p=int(st[dec.VALID_P]), frames_s=int(st[dec.VALID_S]),
                 corrupt_frames=int(st[dec.CORRUPT]), end_marker=bool(st[dec.END_MARKER]))
    if lg.ok and lg.streams:
        lo = min(s.t_us[0] for s in lg.streams.values()) + lg.offset_us
        hi = max(s.t_us[-1] for s in lg.streams.values()) + lg.offset_us
        d.update(t_start_s=float((lo - t0_us) * 1e-6), t_end_s=float((hi - t0_us) * 1e-6),
                 duration_s=float((hi - lo) * 1e-6), offset_s=lg.offset_us * 1e-6, frames=len(lg.decoded["main"]))
    elif lg.ok:
        d.update(kept=False, reason="no importable fields")
    return d


def _nominal(h: bh.Header, streams: dict[str, Any]) -> dict[str, float]:
    """Log rate from the header: 1e6 / (looptime x pid_process_denom) x P-interval fraction, when the data agree."""
    num, den = bh.p_interval(h)
    loop = h.get_int("looptime", 0) * max(h.get_int("pid_process_denom", 1), 1)
    if loop <= 0:
        return {}
    hz = 1e6 / loop * num / den
    out = {}
    for name, s in streams.items():
        if s.rate_hz > 0 and abs(s.rate_hz - hz) < 0.05 * hz:
            out[name] = hz
    return out
