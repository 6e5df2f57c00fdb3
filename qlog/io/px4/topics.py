"""PX4 uORB topics -> normalized stream data: topic access, instance choice, and the IMU sources.

Body vectors go FRD -> FLU through :mod:`qlog.rotations` (listed in ``schemas/conventions.md``,
"PX4 ULog"); :mod:`qlog.io.px4.state` converts the vehicle state. Stamps stay in PX4 microseconds
(float64) until the importer fixes the time origin.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeGuard

import numpy as np

from qlog import rotations as rot
from qlog.errors import MissingDataError
from qlog.io.report import ImportReport, sanitize_time


class Dataset(Protocol):
    """The parts of a pyulog ``ULog.Data`` (one instance of one topic) the importer reads."""

    name: str
    multi_id: int
    data: dict[str, np.ndarray]


@dataclass
class Series:
    """One stream's data before the time origin is fixed.

    t_us : (N,) float64, PX4 microseconds, strictly increasing
    fields : stream field name -> time-major array
    """

    t_us: np.ndarray
    fields: dict[str, np.ndarray]
    attrs: dict[str, Any] = field(default_factory=dict)
    duplicates: int = 0
    out_of_order: int = 0

    def __len__(self) -> int:
        return int(self.t_us.size)

    @property
    def rate_hz(self) -> float:
        return float(1e6 / np.median(np.diff(self.t_us))) if len(self) > 1 else 0.0


def make_series(what: str, t_us: np.ndarray, fields: Mapping[str, np.ndarray], attrs: Mapping[str, Any],
                rep: ImportReport, keep: np.ndarray | None = None) -> Series | None:
    """Drop zero stamps and non-finite rows (counted in ``rep``), sort and de-duplicate the stamps."""
    t_us = np.asarray(t_us, dtype=np.float64)
    ok = (t_us > 0) & np.isfinite(t_us)
    rep.skip(f"{what}: zero timestamp", int(np.count_nonzero(~ok)))
    if keep is not None:
        ok &= keep
    for a in fields.values():
        finite = np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
        rep.skip(f"{what}: non-finite value", int(np.count_nonzero(ok & ~finite)))
        ok &= finite
    if not np.any(ok):
        return None
    t_us = t_us[ok]
    idx, dup, ooo = sanitize_time(t_us)
    return Series(t_us[idx], {k: np.asarray(a, dtype=np.float64)[ok][idx] for k, a in fields.items()},
                  dict(attrs), duplicates=dup, out_of_order=ooo)


class Topics:
    """The logged topics of one ULog (pyulog ``Data`` objects) with the instance choice.

    mapping : stream -> ``topic`` or ``topic[multi_id]`` overrides (``--map imu=vehicle_imu[1]``)
    """

    _SPEC = re.compile(r"^\s*([A-Za-z0-9_]+)\s*(?:\[(\d+)\])?\s*$")

    def __init__(self, data_list: Sequence[Any], rep: ImportReport, mapping: Mapping[str, str] | None = None):
        self.rep = rep
        self.by_name: dict[str, list[Dataset]] = {}
        for d in data_list:
            if "timestamp" in d.data and len(d.data["timestamp"]):
                self.by_name.setdefault(d.name, []).append(d)
        self.forced: dict[str, tuple[str, int | None]] = {}
        for stream, spec in (mapping or {}).items():
            m = self._SPEC.match(spec)
            if not m or m.group(1) not in self.by_name:
                raise MissingDataError(f"--map {stream}={spec}: no such logged topic; present: {self.summary()}")
            self.forced[stream] = (m.group(1), None if m.group(2) is None else int(m.group(2)))

    def summary(self) -> str:
        return ", ".join(f"{n}[{','.join(str(d.multi_id) for d in ds)}]" for n, ds in sorted(self.by_name.items()))

    def pick(self, name: str, score: Callable[[Dataset], float] | None = None,
             rep: ImportReport | None = None) -> Dataset | None:
        """The instance of ``name`` with most data (or the best ``score``); notes the choice in ``rep``."""
        rep = rep or self.rep
        cands = self.by_name.get(name, [])
        for topic, mid in self.forced.values():
            if topic == name and mid is not None:
                chosen = [d for d in cands if d.multi_id == mid]
                if not chosen:
                    raise MissingDataError(f"{name}[{mid}] is not logged; instances: "
                                           f"{[d.multi_id for d in cands]}")
                rep.notes.append(f"{name}: instance {mid} chosen by --map")
                return chosen[0]
        if not cands:
            return None
        best = max(cands, key=lambda d: ((score or _rows)(d), -d.multi_id))
        if len(cands) > 1:
            rep.notes.append(f"{name}: {len(cands)} instances (multi_id "
                                  f"{', '.join(str(d.multi_id) for d in cands)}); using {best.multi_id}, "
                                  f"the one with most data")
        return best


def _rows(d: Dataset) -> float:
    return float(np.count_nonzero(d.data["timestamp"]))


def stamps(d: Dataset) -> tuple[np.ndarray, str]:
    """The sample time of each row: ``timestamp_sample`` where logged (all non-zero), else ``timestamp``."""
    ts = d.data.get("timestamp_sample")
    if ts is not None and np.all(ts > 0):
        return f64(ts), "timestamp_sample"
    return f64(d.data["timestamp"]), "timestamp"


def has(d: Dataset | None, *names: str) -> TypeGuard[Dataset]:
    """``d`` is logged and has every field of ``names``."""
    return d is not None and all(n in d.data for n in names)


def f64(a: np.ndarray) -> np.ndarray:
    """float64 copy; signalling NaNs from damaged bytes convert quietly (make_series drops them)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return np.asarray(a).astype(np.float64)


def vec(d: Dataset, fmt: str, n: int = 3) -> np.ndarray:
    """(N, n) float64 of the fields ``fmt % i`` (``"gyro_rad[%d]"``) or of the names in ``fmt`` split by ','."""
    names = fmt.split(",") if "," in fmt else [fmt % i for i in range(n)]
    return np.stack([f64(d.data[k]) for k in names], axis=1)


def source_attrs(d: Dataset, time_field: str) -> dict[str, Any]:
    return {"source": f"{d.name}[{d.multi_id}]", "time_field": time_field}


# --- IMU ---------------------------------------------------------------------------------------------------

RELATIVE_TIMESTAMP_INVALID = 2147483647
"""PX4 msg/SensorCombined.msg: a relative timestamp with this value means the sensor values are invalid."""
ACCEL_MAX_GAP_PERIODS = 2.5
"""sensor_combined accel is interpolated to a gyro stamp only across a gap of at most this many periods."""

IMU_PRIORITY = ("sensor_combined", "vehicle_imu", "sensor_gyro")
"""Preference among IMU topics of (nearly) the same rate."""


def imu_candidates(tp: Topics) -> dict[str, tuple[Series, ImportReport]]:
    """Every usable IMU source: sensor_combined, vehicle_imu (deltas / dt), sensor_gyro + sensor_accel.

    Each comes with its own scratch report; :func:`select_imu` merges only the chosen one's.
    """
    out: dict[str, tuple[Series, ImportReport]] = {}
    rep = ImportReport()
    d = tp.pick("sensor_combined", rep=rep)
    if has(d, "gyro_rad[0]", "accelerometer_m_s2[0]"):
        s = _sensor_combined(d, rep)
        if s is not None:
            out["sensor_combined"] = (s, rep)
    rep = ImportReport()
    d = tp.pick("vehicle_imu", rep=rep)
    if has(d, "delta_angle[0]", "delta_velocity[0]", "delta_angle_dt", "delta_velocity_dt"):
        t, tf = stamps(d)
        dta = f64(d.data["delta_angle_dt"]) * 1e-6
        dtv = f64(d.data["delta_velocity_dt"]) * 1e-6
        ok = (dta > 0) & (dtv > 0)
        rep.skip("vehicle_imu: zero integration interval", int(np.count_nonzero(~ok)))
        with np.errstate(divide="ignore", invalid="ignore"):
            g = vec(d, "delta_angle[%d]") / dta[:, None]
            a = vec(d, "delta_velocity[%d]") / dtv[:, None]
        s = make_series("vehicle_imu", t, {"gyro_b_rad_s": rot.frd_to_flu(g), "accel_b_m_s2": rot.frd_to_flu(a)},
                        {**source_attrs(d, tf), "derived": "delta_angle / delta_angle_dt, delta_velocity / delta_velocity_dt"},
                        rep, keep=ok)
        if s is not None:
            out["vehicle_imu"] = (s, rep)
    rep = ImportReport()
    d = tp.pick("sensor_gyro", rep=rep)
    if has(d, "x", "y", "z"):
        t, tf = stamps(d)
        s = make_series("sensor_gyro", t, {"gyro_b_rad_s": rot.frd_to_flu(vec(d, "x,y,z"))}, source_attrs(d, tf), rep)
        acc = _sensor_accel(tp.pick("sensor_accel", rep=rep), rep)
        if s is not None and acc is not None:
            s = _with_accel(s, acc, "sensor_gyro + sensor_accel", rep)
        if s is not None:
            out["sensor_gyro"] = (s, rep)
    return out


def _sensor_combined(d: Any, rep: ImportReport) -> Series | None:
    """Gyro at ``timestamp``; accel at ``timestamp + accelerometer_timestamp_relative``, interpolated to the
    gyro stamps when the two differ (PX4 msg/SensorCombined.msg)."""
    t, tf = stamps(d)
    gyro = rot.frd_to_flu(vec(d, "gyro_rad[%d]"))
    accel = rot.frd_to_flu(vec(d, "accelerometer_m_s2[%d]"))
    rel = d.data.get("accelerometer_timestamp_relative")
    attrs = source_attrs(d, tf)
    if rel is None or not np.any(rel):
        if rel is not None:
            rep.conversions.append("sensor_combined: accelerometer_timestamp_relative is 0 throughout; accel and "
                                   "gyro share the stamps")
        return make_series("sensor_combined", t, {"gyro_b_rad_s": gyro, "accel_b_m_s2": accel}, attrs, rep)
    rel = np.asarray(rel, dtype=np.int64)
    valid = rel != RELATIVE_TIMESTAMP_INVALID
    rep.skip("sensor_combined: no accelerometer sample (accelerometer_timestamp_relative invalid)",
             int(np.count_nonzero(~valid)))
    g = make_series("sensor_combined", t, {"gyro_b_rad_s": gyro}, attrs, rep)
    acc = make_series("sensor_combined accel", t + rel, {"accel_b_m_s2": accel},
                      {**attrs, "time_field": f"{tf} + accelerometer_timestamp_relative"}, rep, keep=valid)
    if g is None or acc is None:
        return None
    med = float(np.median(rel[valid])) if np.any(valid) else 0.0
    s = _with_accel(g, acc, "sensor_combined", rep, max_gap_factor=ACCEL_MAX_GAP_PERIODS)
    if s is not None and "accel_b_m_s2" in s.fields:
        s.attrs["accel_time_field"] = "timestamp + accelerometer_timestamp_relative"
        s.attrs["accel_offset_us_median"] = med
        rep.conversions[-1] = (f"sensor_combined: accelerometer stamped timestamp + accelerometer_timestamp_relative "
                               f"(median {med:g} us, {int(np.count_nonzero(~valid))} row(s) without an accel "
                               f"sample), linearly interpolated to the gyro stamps")
        return s
    return None


def _sensor_accel(d: Any, rep: ImportReport) -> Series | None:
    if not has(d, "x", "y", "z"):
        return None
    t, tf = stamps(d)
    return make_series("sensor_accel", t, {"accel_b_m_s2": rot.frd_to_flu(vec(d, "x,y,z"))}, source_attrs(d, tf), rep)


def _with_accel(gyro: Series, acc: Series, what: str, rep: ImportReport,
                max_gap_factor: float | None = None) -> Series | None:
    """Gyro series plus accel linearly interpolated to the gyro stamps (only where accel brackets them and,
    with ``max_gap_factor``, the bracketing accel samples are at most that many median periods apart)."""
    if len(acc) < 2:
        return gyro
    ok = (gyro.t_us >= acc.t_us[0]) & (gyro.t_us <= acc.t_us[-1])
    rep.skip(f"{what}: gyro sample outside the accelerometer's time range", int(np.count_nonzero(~ok)))
    if max_gap_factor is not None:
        i = np.clip(np.searchsorted(acc.t_us, gyro.t_us, side="right"), 1, len(acc) - 1)
        span = acc.t_us[i] - acc.t_us[i - 1]
        exact = acc.t_us[i - 1] == gyro.t_us
        wide = ok & ~exact & (span > max_gap_factor * float(np.median(np.diff(acc.t_us))))
        rep.skip(f"{what}: gyro sample in a gap of the accelerometer", int(np.count_nonzero(wide)))
        ok &= ~wide
    if not np.any(ok):
        return gyro
    t = gyro.t_us[ok]
    a = np.stack([np.interp(t, acc.t_us, acc.fields["accel_b_m_s2"][:, j]) for j in range(3)], 1)
    attrs = {**gyro.attrs, "accel_source": acc.attrs["source"], "accel_resampled": "linear to gyro stamps"}
    rep.conversions.append(f"{what}: accelerometer linearly interpolated to the gyro stamps")
    return Series(t, {"gyro_b_rad_s": gyro.fields["gyro_b_rad_s"][ok], "accel_b_m_s2": a}, attrs,
                  gyro.duplicates, gyro.out_of_order)


def select_imu(cands: Mapping[str, tuple[Series, ImportReport]], rep: ImportReport,
               forced: str | None = None) -> Series | None:
    """The highest-rate candidate (>= 20 samples); within 5 % of the best rate, IMU_PRIORITY decides."""
    if forced is not None:
        if forced not in cands:
            raise MissingDataError(f"--map imu={forced}: not a usable IMU topic; usable: {sorted(cands) or 'none'}")
        name = forced
    else:
        usable = {k: c for k, c in cands.items() if len(c[0]) >= 20} or dict(cands)
        if not usable:
            return None
        best_rate = max(s.rate_hz for s, _ in usable.values())
        name = next(k for k in IMU_PRIORITY if k in usable and usable[k][0].rate_hz >= 0.95 * best_rate)
    s, scratch = cands[name]
    for reason, count in scratch.skipped_reasons.items():
        rep.skip(reason, count)
    rep.notes.extend(scratch.notes)
    rep.conversions.extend(scratch.conversions)
    if len(cands) > 1:
        rep.notes.append("IMU: " + ", ".join(f"{k} {c[0].rate_hz:.1f} Hz ({len(c[0])} samples)"
                                             for k, c in cands.items()) + f"; using {name}")
    return s


def imu_fifo(tp: Topics, rep: ImportReport) -> Series | None:
    """sensor_gyro_fifo (+ sensor_accel_fifo) unpacked to one row per raw sample.

    Sample k of a message with n samples spaced dt is stamped timestamp_sample - (n - 1 - k) dt
    (PX4 drivers stamp a FIFO message with the time of its newest sample).
    """
    g = _fifo(tp.pick("sensor_gyro_fifo"), "gyro_b_rad_s", rep)
    if g is None:
        return None
    a = _fifo(tp.pick("sensor_accel_fifo"), "accel_b_m_s2", rep)
    g.attrs["role"] = "raw"
    return _with_accel(g, a, "sensor_gyro_fifo + sensor_accel_fifo", rep) if a is not None else g


def _fifo(d: Any, name: str, rep: ImportReport) -> Series | None:
    if not has(d, "x[0]", "y[0]", "z[0]", "dt", "scale", "samples"):
        return None
    width = sum(1 for k in d.data if k.startswith("x["))
    t, tf = stamps(d)
    n = np.minimum(d.data["samples"].astype(np.int64), width)
    dt = f64(d.data["dt"])
    scale = f64(d.data["scale"])
    k = np.arange(width)
    valid = k[None, :] < n[:, None]
    tk = t[:, None] - (n[:, None] - 1 - k[None, :]) * dt[:, None]
    xyz = np.stack([np.stack([d.data[f"{ax}[{i}]"] for i in range(width)], 1) for ax in "xyz"], -1)
    xyz = f64(xyz) * scale[:, None, None]
    rep.conversions.append(f"{d.name}: int16 samples x scale, {width}-sample FIFO messages unpacked")
    return make_series(d.name, tk[valid], {name: rot.frd_to_flu(xyz[valid])}, source_attrs(d, tf), rep)


def imu_filtered(tp: Topics, rep: ImportReport) -> Series | None:
    """vehicle_angular_velocity: the rate controller's filtered body rates (gyro only)."""
    d = tp.pick("vehicle_angular_velocity")
    if not has(d, "xyz[0]"):
        return None
    t, tf = stamps(d)
    return make_series("vehicle_angular_velocity", t, {"gyro_b_rad_s": rot.frd_to_flu(vec(d, "xyz[%d]"))},
                       {**source_attrs(d, tf), "role": "filtered"}, rep)
