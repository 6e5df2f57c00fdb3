"""Writer of SD logs (the simulator's and the tests' source of firmware-like files)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from qlog.atomic import write_bytes_atomic
from qlog.flight import Imu, Motors
from qlog.io.sdlog.layout import load_record_schema
from qlog.schema import field_columns

_PACKING = {"packed": "packed", "aligned": "natural", "natural": "natural"}


def write_sdlog(path: str | Path, imu: Imu, motors: Motors | None, gyro_scale: float, accel_scale: float,
                t0_us: int, layout: str = "packed", byteorder: str = "little") -> dict[str, Any]:
    """Write ``imu`` and ``motors`` as an SD log, atomically.

    Every IMU sample becomes a type-1 record stamped ``t0_us + round(t_s * 1e6)``;
    every motors sample becomes a type-2 record placed after the type-1 record
    with the latest stamp <= its own (motors at the IMU rate or lower).

    Parameters
    ----------
    path : destination file (written to a temporary file in the same folder, then renamed)
    imu : gyro (N, 3) rad/s and accel (N, 3) m/s^2, body FLU; quantised to int16 LSB
        (round to nearest, saturating)
    motors : rpm (M, 4), quantised to uint16 (round, clipped to 0..65535), or None
    gyro_scale, accel_scale : rad/s and m/s^2 per LSB
    t0_us : firmware time (microseconds since boot) of ``t_s = 0``
    layout : ``"packed"`` or ``"aligned"`` (natural C alignment)
    byteorder : ``"little"`` or ``"big"``

    Returns
    -------
    dict
        ``imu_records``, ``rpm_records``, ``bytes``, ``layout``, ``saturated``
        (samples at the int16 limits per axis, e.g. ``{"gyro_x": 3, ...}``),
        ``rpm_clipped`` and ``motors_before_first_imu`` (samples not written).
    """
    if layout not in _PACKING or byteorder not in ("little", "big"):
        raise ValueError(f"layout must be 'packed' or 'aligned' and byteorder 'little' or 'big', "
                         f"got {layout!r}, {byteorder!r}")
    if not (np.isfinite(gyro_scale) and gyro_scale > 0 and np.isfinite(accel_scale) and accel_scale > 0):
        raise ValueError(f"scales must be finite and > 0, got {gyro_scale}, {accel_scale}")
    if imu.gyro_b_rad_s is None or imu.accel_b_m_s2 is None or len(imu) == 0:
        raise ValueError("imu needs gyro_b_rad_s and accel_b_m_s2 and at least one sample")
    lay = load_record_schema().find_layout(_PACKING[layout], byteorder)
    dt1, dt2 = lay.dtypes[1], lay.dtypes[2]
    t_us = int(t0_us) + np.rint(imu.t_s * 1e6).astype(np.int64)
    if t_us[0] < 0 or np.any(np.diff(t_us) <= 0):
        raise ValueError("IMU stamps must be >= 0 us and distinct after rounding to microseconds")
    rec1 = np.zeros(len(imu), dtype=dt1)
    rec1["msg_type"] = 1
    rec1["timestamp"] = t_us
    saturated: dict[str, int] = {}
    for name, values, scale, rec_field in (("gyro_b_rad_s", imu.gyro_b_rad_s, gyro_scale, "gyro"),
                                           ("accel_b_m_s2", imu.accel_b_m_s2, accel_scale, "accel")):
        q = np.clip(np.rint(values / scale), -32768, 32767).astype(np.int16)
        at_limit = np.count_nonzero((q == -32768) | (q == 32767), axis=0)
        saturated.update(zip(field_columns("imu", name, 3), (int(c) for c in at_limit)))
        rec1[rec_field] = q
    n1 = len(imu)
    counts = np.zeros(n1, dtype=np.int64)
    rec2 = np.zeros(0, dtype=dt2)
    dropped = clipped = 0
    owner = np.zeros(0, dtype=np.int64)
    if motors is not None and len(motors):
        if motors.rpm is None or motors.rpm.shape[1] != 4:
            raise ValueError("motors needs rpm of shape (M, 4)")
        m_us = int(t0_us) + np.rint(motors.t_s * 1e6).astype(np.int64)
        owner = np.searchsorted(t_us, m_us, side="right") - 1
        keep = owner >= 0
        dropped = int(np.count_nonzero(~keep))
        owner = owner[keep]
        r = np.rint(motors.rpm[keep])
        clipped = int(np.count_nonzero((r < 0) | (r > 65535)))
        rec2 = np.zeros(owner.size, dtype=dt2)
        rec2["msg_type"] = 2
        rec2["rpms"] = np.clip(r, 0, 65535).astype(np.uint16)
        counts = np.bincount(owner, minlength=n1)
    s1, s2 = dt1.itemsize, dt2.itemsize
    before = np.cumsum(counts) - counts
    off1 = np.arange(n1, dtype=np.int64) * s1 + before * s2
    rank = np.arange(owner.size) - before[owner]
    off2 = off1[owner] + s1 + rank * s2
    total = n1 * s1 + owner.size * s2
    out = np.zeros(total + s1, dtype=np.uint8)
    np.ndarray((total + 1,), dtype=dt1, buffer=out, strides=(1,))[off1] = rec1
    if owner.size:
        np.ndarray((total + 1,), dtype=dt2, buffer=out, strides=(1,))[off2] = rec2
    _write_atomic(Path(path), out.data[:total])
    return {"imu_records": n1, "rpm_records": int(owner.size), "bytes": int(total), "layout": lay.name,
            "saturated": saturated, "rpm_clipped": clipped, "motors_before_first_imu": dropped}


def _write_atomic(path: Path, data: memoryview) -> None:
    write_bytes_atomic(path, data)
