"""A minimal PX4 ULog writer for fixtures with known truth.

Writes the file header, flag bits ('B'), formats ('F'), info ('I'), parameters ('P'), subscriptions ('A'),
data ('D') in time order with a sync ('S') message every ``sync_every`` data messages, and dropouts ('O');
little-endian, as https://docs.px4.io/main/en/dev_log/ulog_file_format.html specifies. Frames are
converted back to PX4's (ENU -> NED, FLU -> FRD) with the same :mod:`qlog.rotations` functions the importer
uses: each of those frame changes is its own inverse.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from qlog import rotations as rot
from qlog.flight import Flight, Imu, Odometry, Stream
from qlog.io.typed import stream_as

MAGIC = b"ULog\x01\x12\x35"
SYNC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"

_NP = {"uint64_t": "<u8", "int64_t": "<i8", "uint32_t": "<u4", "int32_t": "<i4", "uint16_t": "<u2",
       "int16_t": "<i2", "uint8_t": "u1", "int8_t": "i1", "bool": "u1", "float": "<f4", "double": "<f8"}

FORMATS = {
    "sensor_combined": "uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;"
                       "int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;"
                       "uint32_t accelerometer_integral_dt;",
    "sensor_gyro_fifo": "uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;float dt;float scale;"
                        "uint8_t samples;int16_t[32] x;int16_t[32] y;int16_t[32] z;",
    "vehicle_local_position": "uint64_t timestamp;uint64_t timestamp_sample;float x;float y;float z;"
                              "float vx;float vy;float vz;bool xy_valid;bool z_valid;bool v_xy_valid;"
                              "bool v_z_valid;",
    "vehicle_attitude": "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;",
    "vehicle_angular_velocity": "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;",
    "esc_report": "uint64_t timestamp;int32_t esc_rpm;float esc_voltage;uint8_t actuator_function;",
    "esc_status": "uint64_t timestamp;uint16_t counter;uint8_t esc_count;uint8_t esc_connectiontype;"
                  "esc_report[8] esc;",
    "actuator_motors": "uint64_t timestamp;uint64_t timestamp_sample;float[12] control;",
    "vehicle_thrust_setpoint": "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;",
    "battery_status": "uint64_t timestamp;float voltage_v;float current_a;",
    "vehicle_land_detected": "uint64_t timestamp;bool landed;bool maybe_landed;",
}
"""Message formats written: a subset of each PX4 message's fields, with PX4's names and types."""

Column = np.ndarray | float
"""One column of a topic's rows: (N,) values, or one value for every row."""


def _flat(name: str, prefix: str = "") -> list[tuple[str, str]]:
    """Flattened (field name, numpy type) of a format, nested types expanded as pyulog does."""
    out = []
    for item in filter(None, FORMATS[name].split(";")):
        ctype, fname = item.split(" ")
        base, _, count = ctype.partition("[")
        n = int(count[:-1]) if count else 0
        names = [f"{prefix}{fname}[{i}]" for i in range(n)] if n else [prefix + fname]
        for nm in names:
            out.extend(_flat(base, nm + ".") if base in FORMATS else [(nm, _NP[base])])
    return out


def _rows(topic: str, columns: Mapping[str, Column], n: int) -> np.ndarray:
    dt = np.dtype(_flat(topic))
    arr = np.zeros(n, dtype=dt)
    for k, v in columns.items():
        arr[k] = v
    return arr


def _msg(typ: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(typ)) + payload


def _key_value(ctype: str, key: str, value: bytes) -> bytes:
    k = f"{ctype} {key}".encode()
    return bytes([len(k)]) + k + value


def _vec_cols(name: str, a: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{name}[{i}]": a[:, i] for i in range(a.shape[1])}


def _topics(flight: Flight, t0_us: int, fifo_samples: int,
            accel_relative_us: np.ndarray | int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """topic -> (timestamps us (N,), structured rows (N,))."""
    def us(s: Stream) -> np.ndarray:
        return t0_us + np.round(s.t_s * 1e6).astype(np.int64)

    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    imu = flight.get("imu")
    if imu is not None:
        t = us(imu)
        cols: dict[str, Column] = {"timestamp": t, "accelerometer_timestamp_relative": accel_relative_us}
        if imu.gyro_b_rad_s is not None:
            cols.update(_vec_cols("gyro_rad", rot.frd_to_flu(imu.gyro_b_rad_s)))
        if imu.accel_b_m_s2 is not None:
            cols.update(_vec_cols("accelerometer_m_s2", rot.frd_to_flu(imu.accel_b_m_s2)))
        out["sensor_combined"] = (t, _rows("sensor_combined", cols, len(t)))
    raw = stream_as(flight, "imu_raw", Imu)
    if raw is not None and fifo_samples and raw.gyro_b_rad_s is not None:
        n = len(raw) // fifo_samples
        t = us(raw)[: n * fifo_samples].reshape(n, fifo_samples)
        g = rot.frd_to_flu(raw.gyro_b_rad_s[: n * fifo_samples]).reshape(n, fifo_samples, 3)
        scale = float(np.max(np.abs(g))) / 32000.0 or 1e-3
        cols = {"timestamp": t[:, -1], "timestamp_sample": t[:, -1], "dt": np.median(np.diff(raw.t_s)) * 1e6,
                "scale": scale, "samples": fifo_samples}
        for j, ax in enumerate("xyz"):
            q = np.zeros((n, 32), dtype=np.int16)
            q[:, :fifo_samples] = np.round(g[:, :, j] / scale).astype(np.int16)
            cols.update(_vec_cols(ax, q))
        out["sensor_gyro_fifo"] = (t[:, -1], _rows("sensor_gyro_fifo", cols, n))
    for stream, suffix in (("odometry", ""), ("odometry_groundtruth", "_groundtruth")):
        o = stream_as(flight, stream, Odometry)
        if o is None:
            continue
        t = us(o)
        if o.pos_w_m is not None and o.vel_w_m_s is not None:
            p, v = rot.ned_to_enu(o.pos_w_m), rot.ned_to_enu(o.vel_w_m_s)
            cols = {"timestamp": t, "timestamp_sample": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                    "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2], "xy_valid": 1, "z_valid": 1, "v_xy_valid": 1,
                    "v_z_valid": 1}
            out["vehicle_local_position" + suffix] = (t, _rows("vehicle_local_position", cols, len(t)))
        if o.q_wb is not None:
            cols = {"timestamp": t, "timestamp_sample": t, **_vec_cols("q", rot.q_ned_frd_to_enu_flu(o.q_wb))}
            out["vehicle_attitude" + suffix] = (t, _rows("vehicle_attitude", cols, len(t)))
        if o.rate_b_rad_s is not None:
            cols = {"timestamp": t, "timestamp_sample": t, **_vec_cols("xyz", rot.frd_to_flu(o.rate_b_rad_s))}
            out["vehicle_angular_velocity" + suffix] = (t, _rows("vehicle_angular_velocity", cols, len(t)))
    m = flight.get("motors")
    if m is not None:
        t = us(m)
        if m.rpm is not None:
            n = m.rpm.shape[1]
            cols = {"timestamp": t, "counter": np.arange(len(t)) % 65536, "esc_count": n}
            for i in range(n):
                cols[f"esc[{i}].timestamp"] = t
                cols[f"esc[{i}].esc_rpm"] = np.round(m.rpm[:, i])
                cols[f"esc[{i}].actuator_function"] = 101 + i
            out["esc_status"] = (t, _rows("esc_status", cols, len(t)))
        if m.command_norm is not None:
            c = np.full((len(t), 12), np.nan)
            c[:, : m.command_norm.shape[1]] = m.command_norm
            out["actuator_motors"] = (t, _rows("actuator_motors", {"timestamp": t, "timestamp_sample": t,
                                                                   **_vec_cols("control", c)}, len(t)))
    th = flight.get("thrust")
    if th is not None and th.thrust_norm is not None:
        t = us(th)
        cols = {"timestamp": t, "timestamp_sample": t, "xyz[2]": -th.thrust_norm}
        out["vehicle_thrust_setpoint"] = (t, _rows("vehicle_thrust_setpoint", cols, len(t)))
    b = flight.get("battery")
    if b is not None:
        t = us(b)
        cols = {"timestamp": t, "voltage_v": b.voltage_v if b.voltage_v is not None else 0.0,
                "current_a": b.current_a if b.current_a is not None else -1.0}
        out["battery_status"] = (t, _rows("battery_status", cols, len(t)))
    return out


def write_ulog(path: str | Path, flight: Flight, *, landed: tuple[np.ndarray, np.ndarray] | None = None,
               params: Mapping[str, int | float] | None = None, info: Mapping[str, str] | None = None,
               dropouts: Iterable[tuple[float, int]] = (), sync_every: int = 200, fifo_samples: int = 0,
               appended_at: float | None = None, accel_relative_us: np.ndarray | int = 0) -> Path:
    """Write ``flight`` as a PX4 ULog.

    Parameters
    ----------
    flight : streams imu -> sensor_combined, imu_raw -> sensor_gyro_fifo (when ``fifo_samples`` > 0),
        odometry -> vehicle_local_position / vehicle_attitude / vehicle_angular_velocity, motors rpm ->
        esc_status and command_norm -> actuator_motors, thrust -> vehicle_thrust_setpoint, battery ->
        battery_status. Stamps are ``meta.t0_ns // 1000 + round(t_s * 1e6)`` microseconds.
        odometry_groundtruth -> the vehicle_*_groundtruth topics of PX4 SITL.
    landed : (t_s (M,), bool (M,)) -> vehicle_land_detected.landed
    params : int values are written as int32_t, others as float
    info : string info messages (``sys_name``, ``ver_hw``, ...)
    dropouts : (t_s, duration_ms) logger dropouts placed among the data at t_s
    accel_relative_us : sensor_combined accelerometer_timestamp_relative, (N,) or one value: imu row i's
        accel is the sample at t_i + accel_relative_us[i] (2147483647: no accel sample in that row)
    appended_at : end the data at this t_s with half a message (a crash), then append a hardfault log
        ('M' hardfault_plain) at an offset given in the flag bits (incompat DATA_APPENDED), as PX4 does
    """
    t0_us = int(flight.meta.t0_ns) // 1000
    topics = _topics(flight, t0_us, fifo_samples, accel_relative_us)
    if landed is not None:
        t = t0_us + np.round(np.asarray(landed[0]) * 1e6).astype(np.int64)
        topics["vehicle_land_detected"] = (t, _rows("vehicle_land_detected", {"timestamp": t, "landed": landed[1]},
                                                    len(t)))
    start_us = min((int(t[0]) for t, _ in topics.values() if len(t)), default=t0_us)
    defs = bytearray(MAGIC + bytes([1]) + struct.pack("<Q", start_us))
    flags_at = len(defs)
    defs += _msg("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    nested = {n for n in FORMATS if any(f"{n}[" in FORMATS[m] for m in FORMATS)}
    for name in sorted(nested | set(topics)):
        defs += _msg("F", f"{name}:{FORMATS[name.removesuffix('_groundtruth')]}".encode())
    for key, value in {"sys_name": "PX4", "ver_hw": "QLOG_SIM", **(info or {})}.items():
        b = str(value).encode()
        defs += _msg("I", _key_value(f"char[{len(b)}]", key, b))
    for k, v in (params or {}).items():
        is_int = isinstance(v, (int, np.integer)) and not isinstance(v, bool)
        defs += _msg("P", _key_value("int32_t" if is_int else "float", k,
                                     struct.pack("<i", int(v)) if is_int else struct.pack("<f", float(v))))
    events: list[tuple[int, int, bytes]] = []
    for msg_id, (name, (t, rows)) in enumerate(sorted(topics.items())):
        defs += _msg("A", struct.pack("<BH", 0, msg_id) + name.encode())
        head = struct.pack("<HBH", rows.dtype.itemsize + 2, ord("D"), msg_id)
        raw = rows.tobytes()
        size = rows.dtype.itemsize
        events.extend((int(t[i]), 1, head + raw[i * size:(i + 1) * size]) for i in range(len(rows)))
    for t_s, ms in dropouts:
        events.append((t0_us + round(t_s * 1e6), 2, _msg("O", struct.pack("<H", int(ms)))))
    events.sort(key=lambda e: (e[0], e[1]))
    body = bytearray()
    split_at = None if appended_at is None else t0_us + round(appended_at * 1e6)
    offset = 0
    for j, (t_us, _, data) in enumerate(events):
        if split_at is not None and t_us >= split_at:
            body += data[: len(data) // 2]  # the crash: half a message, then the appended hardfault log
            offset = len(defs) + len(body)
            text = b"hardfault_log: qlog test crash dump"
            body += _msg("M", bytes([0]) + _key_value(f"char[{len(text)}]", "hardfault_plain", text))
            break
        body += data
        if sync_every and j % sync_every == sync_every - 1:
            body += _msg("S", SYNC)
    if offset:
        defs[flags_at + 3 + 8] = 1  # incompat_flags[0] bit 0: DATA_APPENDED
        defs[flags_at + 3 + 16: flags_at + 3 + 24] = struct.pack("<Q", offset)
    out = Path(path)
    out.write_bytes(bytes(defs) + bytes(body))
    return out
