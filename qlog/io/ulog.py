"""PX4 ULog importer (pyulog reads the container; :mod:`qlog.io.px4` converts the topics).

Streams: ``imu`` (the highest-rate of sensor_combined, vehicle_imu, sensor_gyro + sensor_accel),
``imu_raw`` (sensor_gyro_fifo / sensor_accel_fifo where logged), ``imu_filtered`` (vehicle_angular_velocity,
gyro only), ``odometry`` (vehicle_local_position stamps, attitude slerped to them), ``odometry_att``
(vehicle_attitude rate), ``motors`` (esc_status RPM, else commands), ``motors_command`` (actuator_motors /
actuator_outputs when RPM is the ``motors`` stream), ``thrust``, ``battery``. The flight's segments
(take-off to landing) come from vehicle_land_detected.landed.
"""

from __future__ import annotations

import contextlib
import io
import math
import mmap
import struct
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import FormatError, Issue, MissingDataError, MissingDependencyError
from ..flight import STREAM_TYPES, Flight, FlightMeta, Source, Stream, kind_of
from ..report import ImportReport, StreamReport, finish_report
from ..segments import with_segments
from . import ImportOptions, px4, px4_state, sha256_of

NAME = "ulog"
MAGIC = b"ULog\x01\x12\x35"
SYNC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"
IMPORTER_VERSION = f"{__version__}+ulog1"
CLOCK = "PX4 time since boot"
_TYPES = frozenset(b"FDIMPQARSOLCB")
_MAX_DROPOUT_ISSUES = 20


def detect(path: Path) -> bool:
    """A file starting with the ULog magic bytes."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as fh:
        return fh.read(len(MAGIC)) == MAGIC


def read(path: Path, options: ImportOptions) -> Flight:
    """Import a ULog file.

    Raises
    ------
    FormatError
        Not a ULog, or nothing readable in it.
    MissingDataError
        No topic the importer knows is logged (the message lists the topics present).
    """
    p = Path(path)
    ulog, printed = _parse(p)
    rep = ImportReport(format=NAME, time_source="PX4 microseconds since boot: timestamp_sample where logged, "
                                                 "else timestamp")
    rep.notes.extend(dict.fromkeys(line.strip() for line in printed.splitlines() if line.strip()))
    _scan_framing(p, ulog, rep)
    for key, msgs in ulog.msg_info_multiple_dict.items():
        chars = sum(len(str(part)) for m in msgs for part in m)
        rep.notes.append(f"info '{key}': {len(msgs)} message(s), {chars} characters (not kept)")
    tp = px4.Topics(ulog.data_list, rep, options.mapping)
    if not tp.by_name:
        raise FormatError(p, "no data messages could be read from this ULog"
                             + (f" (the last {rep.truncated_tail_bytes} bytes are an incomplete message)"
                                if rep.truncated_tail_bytes else ""))
    series = _series(tp, ulog.initial_parameters, rep)
    if not series:
        raise MissingDataError(f"{p}: no IMU, odometry, motor, thrust or battery topic found; "
                               f"logged topics: {tp.summary()}")
    t0_us = math.floor(min(s.t_us[0] for s in series.values()))
    streams = {name: _stream(name, s, t0_us, rep) for name, s in series.items()}
    rep.records_read = int(sum(len(next(iter(d.data.values()), ())) for d in ulog.data_list))
    rep.records_kept = int(sum(len(s) for s in series.values()))
    rep.notes[:] = list(dict.fromkeys(rep.notes))
    if t0_us > 10**15:
        rep.notes.append("stamps look like Unix time in microseconds (SITL lockstep), not time since boot")
    meta = FlightMeta(t0_ns=t0_us * 1000, clock=CLOCK, name=p.stem,
                      sources=(Source(str(p), sha256_of(p), NAME, __name__, IMPORTER_VERSION),),
                      params=_params(ulog, t0_us))
    flight = Flight(meta, streams).add_issues(*_dropout_issues(ulog, t0_us, rep))
    unlocated = bool(ulog.file_corruption) and not rep.lost_bytes
    if unlocated:
        rep.notes.append("pyulog detected corrupt data (message sizes or ids); the damaged messages were skipped")
    flight = finish_report(flight, rep)
    if unlocated:
        flight = flight.with_meta(report={**flight.meta.report, "status": "malformed"})
    land = px4_state.landed(tp)
    landed_s = None if land is None else ((land[0] - t0_us) * 1e-6, land[1])
    return with_segments(flight, landed=landed_s)


def _parse(p: Path) -> tuple[Any, str]:
    """pyulog's parse of the whole file, with what it printed (warnings about corruption)."""
    try:
        import pyulog
    except ImportError as e:
        raise MissingDependencyError("reading ULog needs pyulog: pip install pyulog") from e
    out = io.StringIO()
    try:
        with open(p, "rb") as fh, contextlib.redirect_stdout(out):
            ulog = pyulog.ULog(fh, disable_str_exceptions=True)
    except pyulog.ULogException as e:
        raise FormatError(p, f"not a readable ULog: {e}") from e
    except (OSError, MemoryError) as e:
        raise FormatError(p, f"cannot read the file: {e}") from e
    except Exception as e:  # pyulog raises many kinds on corrupt definitions; the adapter boundary is here
        raise FormatError(p, f"ULog definitions are corrupt; pyulog failed with {type(e).__name__}: {e}") from e
    return ulog, out.getvalue()


def _scan_framing(p: Path, ulog: Any, rep: ImportReport) -> None:
    """Walk the message headers to find what pyulog skips with at most a printed warning: an incomplete
    last message (truncation), bytes between a framing error and the next sync marker, data messages of an
    unknown id or the wrong size, and data messages inside appended sections (pyulog does not read them)."""
    sizes = _data_sizes(ulog)
    with open(p, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        n = len(buf)
        appended = sorted(o for o in getattr(ulog, "_appended_offsets", []) if 16 < o < n)
        rep.layout = f"ULog v{buf[7]}" + (f", data appended at byte(s) {appended}" if appended else "")
        in_appended = False
        pos, subs = 16, {}
        while pos + 3 <= n:
            if appended and pos >= appended[0]:
                appended.pop(0)
                in_appended = True
                continue
            size, typ = struct.unpack_from("<HB", buf, pos)
            end = pos + 3 + size
            if appended and end > appended[0]:
                _lose(rep, pos, appended[0], "incomplete message before appended data")
                pos = appended.pop(0)
                in_appended = True
                continue
            if typ not in _TYPES and (typ == 0 or size == 0 or size > 10000):
                nxt = buf.find(SYNC, pos + 1)
                resume = ([nxt + len(SYNC)] if nxt >= 0 else []) + appended[:1]
                stop = min(resume) if resume else n
                _lose(rep, pos, stop, "message framing lost" + ("" if resume else " to the end of the file; "
                                                                 "pyulog recovered what it could by scanning"))
                pos = stop
                continue
            if end > n:
                rep.truncated_tail_bytes = n - pos
                break
            if typ == ord("A") and size >= 3:
                name = bytes(buf[pos + 6:end]).decode("utf-8", "replace")
                subs[struct.unpack_from("<H", buf, pos + 4)[0]] = sizes.get(name, -1)
            elif typ == ord("D") and size >= 2:
                want = subs.get(struct.unpack_from("<H", buf, pos + 3)[0])
                if want is None:
                    _lose(rep, pos, end, "data message for an unknown message id")
                elif want >= 0 and size - 2 != want:
                    _lose(rep, pos, end, "data message of the wrong size for its message id")
                elif in_appended:
                    _lose(rep, pos, end, "data message in an appended section (not read)")
            elif typ not in _TYPES:
                rep.skip("message of an unknown type")
            pos = end
        if len(rep.lost_bytes) > 100:
            total = sum(x["end"] - x["start"] for x in rep.lost_bytes)
            first = rep.lost_bytes[0]
            rep.lost_bytes[:] = [first, {"start": first["start"], "end": rep.lost_bytes[-1]["end"],
                                         "reason": f"{len(rep.lost_bytes)} damaged regions, {total} bytes in all"}]


def _lose(rep: ImportReport, start: int, end: int, reason: str) -> None:
    """rep.lose, merging a range that continues the previous one for the same reason."""
    last = rep.lost_bytes[-1] if rep.lost_bytes else None
    if last is not None and last["reason"] == reason and last["end"] == start:
        last["end"] = int(end)
    else:
        rep.lose(start, end, reason)
    if reason.startswith("data message"):
        rep.skip(reason)


def _data_sizes(ulog: Any) -> dict[str, int]:
    """Payload size (after the 2-byte id) pyulog accepts for each format: trailing padding stripped."""
    import pyulog

    formats = ulog.message_formats

    def size(name: str, depth: int = 0) -> int:
        if depth > 16:
            raise RecursionError(name)
        total = 0
        for typ, count, _ in formats[name].fields:
            one = (pyulog.ULog.get_field_size(typ) if typ in pyulog.ULog._UNPACK_TYPES
                   else size(typ, depth + 1))
            total += one * max(count, 1)
        return total

    out = {}
    for name, fmt in formats.items():
        fields = list(fmt.fields)
        while fields and fields[-1][2].startswith("_padding"):
            fields.pop()
        try:
            out[name] = sum((pyulog.ULog.get_field_size(t) if t in pyulog.ULog._UNPACK_TYPES else size(t))
                            * max(c, 1) for t, c, _ in fields)
        except (KeyError, RecursionError):
            continue
    return out


def _series(tp: px4.Topics, params: dict[str, Any], rep: ImportReport) -> dict[str, px4.Series]:
    out: dict[str, px4.Series] = {}
    forced_imu = tp.forced.get("imu", (None, None))[0]
    imu = px4.select_imu(px4.imu_candidates(tp), rep, forced=forced_imu)
    if imu is not None:
        imu.attrs.setdefault("role", "raw")
        out["imu"] = imu
        rep.conversions.append(f"{imu.attrs['source']} gyro and accel FRD -> FLU: (x, y, z) -> (x, -y, -z)")
    else:
        rep.unavailable["imu"] = "no sensor_combined, vehicle_imu or sensor_gyro topic is logged"
    for name, s in (("imu_raw", px4.imu_fifo(tp, rep)), ("imu_filtered", px4.imu_filtered(tp, rep))):
        if s is not None:
            out[name] = s
            rep.conversions.append(f"{s.attrs['source']} FRD -> FLU -> {name}")
    odo = px4_state.odometry(tp, rep)
    if odo:
        rep.conversions.append("vehicle_local_position x, y, z, vx, vy, vz NED -> ENU: (n, e, d) -> (e, n, -d)")
    out.update(odo)
    n_rotors = px4_state.rotor_count(params, rep)
    rpm = px4_state.esc_rpm(tp, rep)
    cmd = px4_state.motor_commands(tp, params, n_rotors or (rpm.fields["rpm"].shape[1] if rpm else None), rep)
    if rpm is not None:
        out["motors"] = rpm
        if cmd is not None:
            out["motors_command"] = cmd
    elif cmd is not None:
        out["motors"] = cmd
    for name, s in (("thrust", px4_state.thrust(tp, rep)), ("battery", px4_state.battery(tp, rep))):
        if s is not None:
            out[name] = s
    return out


def _stream(name: str, s: px4.Series, t0_us: int, rep: ImportReport) -> Stream:
    cls = STREAM_TYPES[kind_of(name)]
    rep.streams[name] = StreamReport(0, 0.0, 0.0, duplicates=s.duplicates, out_of_order=s.out_of_order,
                                     time_handling=f"{s.attrs.get('source', '')} {s.attrs.get('time_field', '')}"
                                                   f", sorted, first of duplicated stamps kept".strip())
    return cls((s.t_us - t0_us) * 1e-6, attrs=s.attrs, **s.fields)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    return v


def _params(ulog: Any, t0_us: int) -> dict[str, Any]:
    """All initial parameters, the changes logged in flight, and the info header (sys_name, ver_*)."""
    params: dict[str, Any] = {k: _jsonable(v) for k, v in sorted(ulog.initial_parameters.items())}
    params["info"] = {k: _jsonable(v) for k, v in ulog.msg_info_dict.items()}
    params["changed_parameters"] = [[round((int(t) - t0_us) * 1e-6, 6), k, _jsonable(v)]
                                    for t, k, v in ulog.changed_parameters]
    return params


def _dropout_issues(ulog: Any, t0_us: int, rep: ImportReport) -> list[Issue]:
    drops = [(int(d.timestamp), int(d.duration)) for d in ulog.dropouts]
    if not drops:
        return []
    total = sum(ms for _, ms in drops)
    rep.notes.append(f"logger dropouts: {len(drops)}, {total} ms in all (data the logger could not write)")
    drops = [(t, ms) for t, ms in drops if ms > 0]
    issues = [Issue("dropout", f"logger dropped {ms} ms of data", f"t = {(t - t0_us) * 1e-6:.3f} s")
              for t, ms in drops[:_MAX_DROPOUT_ISSUES]]
    if len(drops) > _MAX_DROPOUT_ISSUES:
        issues.append(Issue("dropout", f"{len(drops) - _MAX_DROPOUT_ISSUES} more dropouts not listed", "file"))
    return issues
