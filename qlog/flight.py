"""The normalized flight: frozen, time-major stream dataclasses, FlightMeta, Flight.

Every stream has ``t_s`` (float64 seconds since the integer ``meta.t0_ns``)
and arrays whose first axis is time. Invariants are checked once, when a
stream is built: shapes, finite values, strictly increasing time. Field and
column names come from ``schemas/flight.schema.json``.

A pipeline asks a flight for the streams it needs: ``flight.imu`` (an :class:`Imu`),
``flight.motors`` ... or ``flight.require(name, *fields)`` raise a
:class:`~qlog.errors.MissingDataError` that says what the flight has; ``flight.has(name)`` and
``flight.get(name)`` (None when absent) are for streams a pipeline can do without.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Self, overload

import numpy as np

from qlog.errors import Issue, MissingDataError
from qlog.schema import field_columns, flight_schema

_WIDTH = {"gyro_b_rad_s": 3, "accel_b_m_s2": 3, "pos_w_m": 3, "vel_w_m_s": 3, "q_wb": 4,
          "rate_b_rad_s": 3, "accel_w_m_s2": 3, "thrust_n": None, "thrust_norm": None,
          "voltage_v": None, "current_a": None, "yaw_rad": None}
"""Component count per field name; None = scalar per sample (N,); absent = any width (N, n)."""


@dataclass(frozen=True)
class Stream:
    """Base of all streams: a time axis plus optional time-major arrays."""

    kind: ClassVar[str] = ""
    t_s: np.ndarray
    attrs: Mapping[str, Any] = field(default_factory=dict, kw_only=True)

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.t_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"{self.kind}.t_s must be 1-D, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{self.kind}.t_s has non-finite values")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError(f"{self.kind}.t_s must be strictly increasing")
        object.__setattr__(self, "t_s", t)
        t.setflags(write=False)
        widths = set()
        present = 0
        for name in self.field_names():
            a = getattr(self, name)
            if a is None:
                continue
            present += 1
            a = np.ascontiguousarray(a, dtype=np.float64)
            w = _WIDTH.get(name, "any")
            if w is None:
                ok = a.shape == (t.size,)
            elif w == "any":
                ok = a.ndim == 2 and a.shape[0] == t.size and a.shape[1] >= 1
                widths.add(a.shape[1] if a.ndim == 2 else -1)
            else:
                ok = a.shape == (t.size, w)
            if not ok:
                raise ValueError(f"{self.kind}.{name} has shape {a.shape}; expected ({t.size}, {w or ''})")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{self.kind}.{name} has non-finite values")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if present == 0:
            raise ValueError(f"{self.kind} stream needs at least one of {self.field_names()}")
        if len(widths) > 1:
            raise ValueError(f"{self.kind} fields have different widths {sorted(widths)}")
        object.__setattr__(self, "attrs", dict(self.attrs))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Array fields other than ``t_s``, in schema order."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name not in ("t_s", "attrs"))

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self) else 0.0

    @property
    def rate_hz(self) -> float:
        """Median sample rate (1 / median period); 0 for fewer than two samples."""
        if len(self) < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(self.t_s)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The present array fields by name (``t_s`` excluded)."""
        return {n: getattr(self, n) for n in self.field_names() if getattr(self, n) is not None}

    def take(self, index: np.ndarray | slice) -> Self:
        """A new stream of the selected samples (index must keep time increasing)."""
        kw = {n: (None if a is None else a[index]) for n, a in
              ((n, getattr(self, n)) for n in self.field_names())}
        return type(self)(self.t_s[index], attrs=self.attrs, **kw)

    def window(self, t0_s: float, t1_s: float) -> Self:
        """Samples with t0_s <= t < t1_s."""
        i0, i1 = np.searchsorted(self.t_s, [t0_s, t1_s], side="left")
        return self.take(slice(int(i0), int(i1)))

    def shifted(self, dt_s: float) -> Self:
        """The same samples with ``dt_s`` added to every stamp."""
        return dataclasses.replace(self, t_s=self.t_s + dt_s)

    def columns(self) -> dict[str, np.ndarray]:
        """Flat on-disk columns, ``t`` first (names from the flight schema)."""
        out = {flight_schema()["time"]["column"]: self.t_s}
        for name, a in self.arrays().items():
            width = 1 if a.ndim == 1 else a.shape[1]
            for col, j in zip(field_columns(self.kind, name, width), range(width)):
                out[col] = a if a.ndim == 1 else a[:, j]
        return out

    def to_frame(self) -> Any:
        """pandas DataFrame of :meth:`columns`, indexed by row."""
        # pandas ships its types separately (pandas-stubs), which qlog does not depend on
        import pandas as pd  # type: ignore[import-untyped]

        return pd.DataFrame(self.columns())


@dataclass(frozen=True)
class Imu(Stream):
    """IMU samples. gyro (N, 3) rad/s body FLU; accel (N, 3) m/s^2 specific force body FLU."""

    kind: ClassVar[str] = "imu"
    gyro_b_rad_s: np.ndarray | None = None
    accel_b_m_s2: np.ndarray | None = None


@dataclass(frozen=True)
class Motors(Stream):
    """Rotor speeds (N, n) in RPM and/or normalised commands (N, n) in [0, 1].

    ``attrs["rpm_source"]`` is "commanded", "measured" or "estimated".
    """

    kind: ClassVar[str] = "motors"
    rpm: np.ndarray | None = None
    command_norm: np.ndarray | None = None

    @property
    def n_rotors(self) -> int:
        a = self.rpm if self.rpm is not None else self.command_norm
        return 0 if a is None else int(a.shape[1])  # a stream holds at least one of them


@dataclass(frozen=True)
class Odometry(Stream):
    """Pose and twist: pos (N, 3) m and vel (N, 3) m/s world ENU; q_wb (N, 4); rates (N, 3) rad/s body."""

    kind: ClassVar[str] = "odometry"
    pos_w_m: np.ndarray | None = None
    vel_w_m_s: np.ndarray | None = None
    q_wb: np.ndarray | None = None
    rate_b_rad_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.q_wb is not None:
            # Renormalise only rows that need it, so saved flights load back bit-identical.
            n = np.linalg.norm(self.q_wb, axis=1, keepdims=True)
            q = np.where(np.abs(n - 1.0) > 1e-12, self.q_wb / n, self.q_wb)
            q = np.where(q[:, :1] < 0, -q, q)
            q.setflags(write=False)
            object.__setattr__(self, "q_wb", q)


@dataclass(frozen=True)
class Thrust(Stream):
    """Collective thrust: thrust_n (N,) N and/or thrust_norm (N,) in [0, 1]."""

    kind: ClassVar[str] = "thrust"
    thrust_n: np.ndarray | None = None
    thrust_norm: np.ndarray | None = None


@dataclass(frozen=True)
class Battery(Stream):
    """Battery: voltage_v (N,) V, current_a (N,) A."""

    kind: ClassVar[str] = "battery"
    voltage_v: np.ndarray | None = None
    current_a: np.ndarray | None = None


@dataclass(frozen=True)
class Reference(Stream):
    """Reference trajectory: pos, vel, accel (N, 3) world ENU; yaw (N,) rad."""

    kind: ClassVar[str] = "reference"
    pos_w_m: np.ndarray | None = None
    vel_w_m_s: np.ndarray | None = None
    accel_w_m_s2: np.ndarray | None = None
    yaw_rad: np.ndarray | None = None


STREAM_TYPES: dict[str, type[Stream]] = {c.kind: c for c in (Imu, Motors, Odometry, Thrust, Battery, Reference)}
"""Stream kind -> class. A stream named ``imu_2`` or ``imu_filtered`` is of kind ``imu``."""


def kind_of(name: str) -> str:
    """Stream kind of a stream name: ``imu_2`` -> ``imu``."""
    for kind in STREAM_TYPES:
        if name == kind or name.startswith(kind + "_"):
            return kind
    raise ValueError(f"stream name {name!r} does not start with a known kind {sorted(STREAM_TYPES)}")


@dataclass(frozen=True)
class Source:
    """One input file of a flight: its path, SHA-256, format and importer."""

    path: str
    sha256: str
    format: str
    importer: str
    importer_version: str
    offset_s: float = 0.0
    alignment: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["alignment"] = dict(self.alignment)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Source:
        return cls(**{k: d[k] for k in ("path", "sha256", "format", "importer", "importer_version")},
                   offset_s=float(d.get("offset_s", 0.0)), alignment=dict(d.get("alignment", {})))


@dataclass(frozen=True)
class FlightMeta:
    """Everything about a flight that is not a time series.

    Attributes
    ----------
    t0_ns : int
        Time origin: the source clock's integer nanoseconds at t_s = 0.
    clock : str
        What the source clock is ("time since boot", "unix", ...).
    sources : tuple of Source
    vehicle : str or None
        Path of the vehicle file used at import, if any.
    report : dict
        The import report (:mod:`qlog.io.report`), JSON-able.
    issues : tuple of Issue
    params : dict
        Firmware parameters and header fields kept from the source.
    """

    t0_ns: int = 0
    clock: str = "unknown"
    name: str = ""
    sources: tuple[Source, ...] = ()
    vehicle: str | None = None
    report: Mapping[str, Any] = field(default_factory=dict)
    issues: tuple[Issue, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)
    segments: tuple[tuple[float, float], ...] = ()


Primary = Literal["imu", "motors", "odometry", "thrust", "battery", "reference"]
"""The plain stream names, one per kind: what ``flight.imu``, ``flight.motors`` ... return."""


@dataclass(frozen=True)
class Flight:
    """One flight: metadata plus named streams (``imu``, ``motors``, ``odometry``, ...).

    ``streams[name]`` is always of the class of its kind (:func:`kind_of`): ``imu_raw`` holds an
    :class:`Imu`. The accessors ``imu``, ``motors``, ``odometry``, ``thrust``, ``battery`` and
    ``reference`` return the plain-named stream or raise :class:`~qlog.errors.MissingDataError`.
    """

    meta: FlightMeta
    streams: Mapping[str, Stream]

    def __post_init__(self) -> None:
        for name, s in self.streams.items():
            if not isinstance(s, Stream):
                raise TypeError(f"stream {name!r} is {type(s).__name__}, not a Stream")
            if kind_of(name) != s.kind or not isinstance(s, STREAM_TYPES[s.kind]):
                raise ValueError(f"stream {name!r} holds a {s.kind} stream")
        object.__setattr__(self, "streams", dict(self.streams))

    def has(self, name: str, *fields: str) -> bool:
        """Whether the flight has stream ``name`` with every field in ``fields`` present."""
        s = self.streams.get(name)
        return s is not None and all(getattr(s, f, None) is not None for f in fields)

    @overload
    def get(self, name: Literal["imu"]) -> Imu | None: ...
    @overload
    def get(self, name: Literal["motors"]) -> Motors | None: ...
    @overload
    def get(self, name: Literal["odometry"]) -> Odometry | None: ...
    @overload
    def get(self, name: Literal["thrust"]) -> Thrust | None: ...
    @overload
    def get(self, name: Literal["battery"]) -> Battery | None: ...
    @overload
    def get(self, name: Literal["reference"]) -> Reference | None: ...
    @overload
    def get(self, name: str) -> Stream | None: ...

    def get(self, name: str) -> Stream | None:
        """The stream ``name``, or None when the flight has none (typed by kind for the plain names)."""
        return self.streams.get(name)

    @overload
    def require(self, name: Literal["imu"], *fields: str) -> Imu: ...
    @overload
    def require(self, name: Literal["motors"], *fields: str) -> Motors: ...
    @overload
    def require(self, name: Literal["odometry"], *fields: str) -> Odometry: ...
    @overload
    def require(self, name: Literal["thrust"], *fields: str) -> Thrust: ...
    @overload
    def require(self, name: Literal["battery"], *fields: str) -> Battery: ...
    @overload
    def require(self, name: Literal["reference"], *fields: str) -> Reference: ...
    @overload
    def require(self, name: str, *fields: str) -> Stream: ...

    def require(self, name: str, *fields: str) -> Stream:
        """The stream ``name`` with every field in ``fields`` present.

        Raises
        ------
        MissingDataError
            The stream or a field is missing. The message lists the flight's streams and, for logs
            with topics (ROS bags, MCAP), every topic with its message type, and how to map one.
        """
        s = self.streams.get(name)
        missing = [f for f in fields if s is not None and getattr(s, f, None) is None]
        if s is not None and not missing:
            return s
        raise MissingDataError(self._missing(name, s, missing))

    def _missing(self, name: str, s: Stream | None, fields: list[str]) -> str:
        what = f"stream {name!r}" if s is None else f"{name}.{', '.join(fields)}"
        have = ", ".join(f"{k} ({len(v)} samples)" for k, v in self.streams.items()) or "no streams"
        msg = f"{self.meta.name or 'flight'}: needs {what}; it has {have}"
        topics = dict(self.meta.params.get("topics") or {})
        if topics:
            listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items()))
            msg += f"; the log's topics: {listed}; map a topic to the stream (mapping {name}=TOPIC)"
        why = (self.meta.report.get("unavailable") or {}).get(name)
        if why:
            msg += f" ({why})"
        return msg

    @property
    def imu(self) -> Imu:
        """The primary IMU stream; MissingDataError without one (``get("imu")`` may be None)."""
        return self.require("imu")

    @property
    def motors(self) -> Motors:
        """The motors stream; MissingDataError without one (``get("motors")`` may be None)."""
        return self.require("motors")

    @property
    def odometry(self) -> Odometry:
        """The odometry stream; MissingDataError without one (``get("odometry")`` may be None)."""
        return self.require("odometry")

    @property
    def thrust(self) -> Thrust:
        """The thrust stream; MissingDataError without one (``get("thrust")`` may be None)."""
        return self.require("thrust")

    @property
    def battery(self) -> Battery:
        """The battery stream; MissingDataError without one (``get("battery")`` may be None)."""
        return self.require("battery")

    @property
    def reference(self) -> Reference:
        """The reference stream; MissingDataError without one (``get("reference")`` may be None)."""
        return self.require("reference")

    @property
    def t_range_s(self) -> tuple[float, float]:
        """Earliest and latest stamp over all streams."""
        s = [x for x in self.streams.values() if len(x)]
        if not s:
            return (0.0, 0.0)
        return (min(float(x.t_s[0]) for x in s), max(float(x.t_s[-1]) for x in s))

    @property
    def duration_s(self) -> float:
        t0, t1 = self.t_range_s
        return t1 - t0

    def with_streams(self, **streams: Stream | None) -> Flight:
        """A new flight with streams added, replaced or (value None) removed."""
        new = dict(self.streams)
        for k, v in streams.items():
            if v is None:
                new.pop(k, None)
            else:
                new[k] = v
        return Flight(self.meta, new)

    def with_meta(self, **changes: Any) -> Flight:
        return Flight(dataclasses.replace(self.meta, **changes), self.streams)

    def add_issues(self, *issues: Issue) -> Flight:
        return self.with_meta(issues=self.meta.issues + tuple(issues))

    def window(self, t0_s: float, t1_s: float) -> Flight:
        """All streams restricted to t0_s <= t < t1_s (empty streams dropped)."""
        new = {k: s.window(t0_s, t1_s) for k, s in self.streams.items()}
        return Flight(self.meta, {k: s for k, s in new.items() if len(s)})

    def to_frame(self, name: str) -> Any:
        """pandas DataFrame of one stream."""
        return self.streams[name].to_frame()
