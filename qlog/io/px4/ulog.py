"""PX4 ULog importer (pyulog reads the container; :mod:`qlog.io.px4.topics` converts the topics).

Streams: ``imu`` (the highest-rate of sensor_combined, vehicle_imu, sensor_gyro + sensor_accel),
``imu_raw`` (sensor_gyro_fifo / sensor_accel_fifo where logged), ``imu_filtered`` (vehicle_angular_velocity,
gyro only), ``odometry`` (vehicle_local_position stamps, attitude slerped to them), ``odometry_att``
(vehicle_attitude rate), ``motors`` (esc_status RPM, else commands), ``motors_command`` (actuator_motors /
actuator_outputs when RPM is the ``motors`` stream), ``thrust``, ``battery``, and from PX4 SITL
``odometry_groundtruth`` / ``odometry_groundtruth_att`` (the vehicle_*_groundtruth topics). The flight's
segments (take-off to landing) come from vehicle_land_detected.landed.

:mod:`qlog.io.px4.frame` frames the file and repairs damage; pyulog decodes the repaired copy.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.errors import FormatError, Issue, MissingDataError, MissingDependencyError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, Stream, kind_of
from qlog.io import ImportOptions, sha256_of
from qlog.io.px4 import frame as ulog_frame
from qlog.io.px4 import state as px4_state
from qlog.io.px4 import topics as px4
from qlog.io.report import ImportReport, StreamReport, finish_report
from qlog.io.segments import with_segments
from qlog.io.sniff import head_bytes

NAME = "ulog"
MAGIC = ulog_frame.MAGIC
IMPORTER_VERSION = f"{__version__}+ulog1"
CLOCK = "PX4 time since boot"
_MAX_DROPOUT_ISSUES = 20
_MAX_LISTED = 20


def detect(path: Path) -> bool:
    """A file starting with the ULog magic bytes."""
    return head_bytes(path, len(MAGIC)) == MAGIC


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
    ulog, fr, printed = _parse(p)
    rep = ImportReport(format=NAME, time_source="PX4 microseconds since boot: timestamp_sample where logged, "
                                                 "else timestamp")
    rep.notes.extend(dict.fromkeys(line.strip() for line in printed.splitlines() if line.strip()))
    framing_issues = _report_framing(fr, rep)
    for key, msgs in ulog.msg_info_multiple_dict.items():
        chars = sum(len(str(part)) for m in msgs for part in m)
        rep.notes.append(f"info '{key}': {len(msgs)} message(s), {chars} characters (not kept)")
    tp = px4.Topics(ulog.data_list, rep, options.mapping)
    if not tp.by_name:
        damage = [f"bytes {x['start']}..{x['end']} {x['reason']}" for x in rep.lost_bytes[:2]]
        if rep.truncated_tail_bytes:
            damage.append(f"the last {rep.truncated_tail_bytes} bytes are an incomplete message")
        undecodable = sorted({s.name for s in fr.subscriptions.values() if s.undecodable})
        if undecodable:
            damage.append(f"topics without a usable format: {', '.join(undecodable[:5])}")
        raise FormatError(p, "no data messages could be read from this ULog"
                             + (f" ({'; '.join(damage)})" if damage else ""))
    series = _series(tp, ulog.initial_parameters, rep)
    lost_topics = {s.name: s.undecodable for s in fr.subscriptions.values() if s.undecodable}
    for what, why in rep.unavailable.items():
        named = [f"{n} ({w})" for n, w in lost_topics.items() if n in why]
        if named:
            rep.unavailable[what] = f"{why}; logged but not decodable: {', '.join(named)}"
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
    flight = Flight(meta, streams).add_issues(*framing_issues, *_dropout_issues(ulog, t0_us, rep))
    unlocated = bool(ulog.file_corruption) and not rep.lost_bytes
    if unlocated:
        rep.notes.append("pyulog detected corrupt data (message sizes or ids); the damaged messages were skipped")
    flight = finish_report(flight, rep)
    if unlocated:
        flight = flight.with_meta(report={**flight.meta.report, "status": "malformed"})
    land = px4_state.landed(tp)
    landed_s = None if land is None else ((land[0] - t0_us) * 1e-6, land[1])
    return with_segments(flight, landed=landed_s)


def _parse(p: Path) -> tuple[Any, ulog_frame.Framing, str]:
    """pyulog's parse of the repaired copy of the file, the framing, and what pyulog printed."""
    try:
        import pyulog
    except ImportError as e:
        raise MissingDependencyError("reading ULog needs pyulog: pip install pyulog") from e
    try:
        buf = p.read_bytes()
    except (OSError, MemoryError) as e:
        raise FormatError(p, f"cannot read the file: {e}") from e
    if len(buf) < 16 or buf[:7] != MAGIC:
        raise FormatError(p, f"not a ULog: expected the 16-byte header starting {MAGIC!r}, found "
                             f"{len(buf)} byte(s) starting {bytes(buf[:7])!r}", offset=0)
    fr = ulog_frame.frame(buf)
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            ulog = pyulog.ULog(io.BytesIO(fr.data), disable_str_exceptions=True)
    except pyulog.ULogException as e:
        raise FormatError(p, f"not a readable ULog: {e}") from e
    except Exception as e:  # the adapter boundary: whatever pyulog raises on what framing let through
        raise FormatError(p, f"ULog definitions are corrupt; pyulog failed with {type(e).__name__}: {e}") from e
    return ulog, fr, out.getvalue()


def _report_framing(fr: ulog_frame.Framing, rep: ImportReport) -> list[Issue]:
    """Lost ranges and the truncated tail into ``rep``; damaged definitions, topics that cannot be decoded
    and data of unknown ids as notes and as the returned issues."""
    issues = []
    rep.layout = f"ULog v{fr.data[7]}" + (
        f", data appended at byte(s) {fr.appended}" if fr.appended else "")
    for start, end, reason in fr.lost:
        _lose(rep, start, end, reason)
    rep.truncated_tail_bytes = fr.truncated_tail
    for reason, count in fr.skipped.items():
        rep.skip(reason, count)
    for what in fr.lost_definitions:
        issues.append(Issue("lost_definitions", f"definitions damaged, {what} (names found in the damaged "
                                                f"bytes)", "file"))
    for mid, sub in sorted(fr.subscriptions.items()):
        if sub.undecodable:
            issues.append(Issue("undecodable", f"topic {sub.name}[{sub.multi_id}] (msg id {mid}) not decoded: "
                                               f"{sub.undecodable}; {sub.messages} data message(s), {sub.bytes} "
                                               f"bytes skipped", sub.name))
    unknown: dict[int, list[int]] = {}
    for mid, size in fr.unknown_ids:
        unknown.setdefault(mid, []).append(size)
    subscribed = {s.name for s in fr.subscriptions.values()}
    for mid, sizes in sorted(unknown.items())[:_MAX_LISTED]:
        like = ulog_frame.size_matches(fr.formats, subscribed, max(set(sizes), key=sizes.count) - 5)
        issues.append(Issue("unknown_id", f"msg id {mid}: {len(sizes)} data message(s), {sum(sizes)} bytes with "
                                          f"no subscription (its subscription message was lost or never written)"
                                          + (f"; their size fits the unsubscribed format(s) {', '.join(like)}"
                                             if like else ""), "file"))
    by_reason: dict[str, list[dict[str, Any]]] = {}
    for x in rep.lost_bytes:
        by_reason.setdefault(x["reason"], []).append(x)
    if any(len(v) > _MAX_LISTED for v in by_reason.values()):
        rep.lost_bytes[:] = sorted((x for v in by_reason.values() for x in (v if len(v) <= _MAX_LISTED else [
            v[0], {"start": v[0]["start"], "end": v[-1]["end"],
                   "reason": f"{len(v)} ranges, {sum(y['end'] - y['start'] for y in v)} bytes in all, "
                             f"between these offsets: {v[0]['reason']}"}])), key=lambda x: x["start"])
    rep.notes.extend(f"{i.kind}: {i.message}" for i in issues)
    return issues


def _lose(rep: ImportReport, start: int, end: int, reason: str) -> None:
    """rep.lose, merging a range that continues the previous one for the same reason."""
    last = rep.lost_bytes[-1] if rep.lost_bytes else None
    if last is not None and last["reason"] == reason and last["end"] == start:
        last["end"] = int(end)
    else:
        rep.lose(start, end, reason)
    if reason.startswith("data message"):
        rep.skip(reason)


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
    out.update(px4_state.odometry(tp, rep))
    truth = px4_state.odometry(tp, rep, suffix="_groundtruth")
    out.update(truth)
    if "vehicle_global_position_groundtruth" in tp.by_name:
        rep.notes.append("vehicle_global_position_groundtruth (lat, lon, alt) not converted: "
                         + ("the local groundtruth position is in 'odometry_groundtruth'" if "odometry_groundtruth"
                            in truth and "pos_w_m" in truth["odometry_groundtruth"].fields
                            else "no local groundtruth position to pair it with"))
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
    issues = [Issue("dropout", f"logger dropped {ms} ms of data",
                    f"t = {(t - t0_us) * 1e-6:.3f}..{(t - t0_us) * 1e-6 + ms * 1e-3:.3f} s")
              for t, ms in drops[:_MAX_DROPOUT_ISSUES]]
    if len(drops) > _MAX_DROPOUT_ISSUES:
        issues.append(Issue("dropout", f"{len(drops) - _MAX_DROPOUT_ISSUES} more dropouts not listed", "file"))
    return issues
