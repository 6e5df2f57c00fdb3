"""ROS message -> qlog stream converters, written once for every ROS container.

A :class:`Converter` names the message fields it needs (dotted paths, decoded in
bulk by :mod:`qlog.io.ros.cdr`) and turns those columns into stream arrays in
the canonical frames. Every frame and unit change below is listed in
``schemas/conventions.md`` ("ROS"): REP-103 frames are ENU / FLU already;
frames named ``*_ned`` / ``*_frd`` and PX4 messages are NED / FRD and are
converted through :mod:`qlog.rotations`; rotor speeds in rad/s become RPM
through :mod:`qlog.units`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype

from qlog import rotations as rot
from qlog.errors import QlogError
from qlog.io.ros.cdr import Column, Strings
from qlog.units import rad_s_to_rpm

REFERENCE_WORDS = ("setpoint", "target", "goal", "reference", "desired", "cmd", "initialpose")
"""A pose topic whose name holds one of these is a command, not a measurement: never odometry."""

ARRAY_TYPES = tuple(f"std_msgs/msg/{t}MultiArray" for t in
                    ("Float32", "Float64", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32",
                     "UInt64"))
"""std_msgs arrays: imported only through an explicit mapping.

``--map motors=/topic[:rpm|rad_s|pwm|command_norm]``
"""

PWM_US = (1000.0, 2000.0)
"""RC / ESC pulse width range mapped to [0, 1] by the ``pwm`` unit of an array mapping."""


@dataclass
class Extracted:
    """One topic's stream arrays before the time origin is fixed.

    fields : stream field name -> time-major array, canonical frames and units
    stamp_ns : (N,) int64 message stamps (0 = not set), or None when the message has none
    stamp_source : what ``stamp_ns`` is ("header.stamp", "px4 timestamp")
    derive : velocity (and, with an orientation, body rates) still to be differentiated from the poses
    aux : per-message helper columns for :attr:`Converter.finish` (not stream fields)
    issues : (kind, message) field oddities found by :attr:`Converter.finish`, for ``meta.issues``

    Extraction is row by row, so it runs on each batch as it is decoded; decisions that need the
    whole topic (how many channels are used) belong in :attr:`Converter.finish`.
    """

    kind: str
    fields: dict[str, np.ndarray]
    stamp_ns: np.ndarray | None
    stamp_source: str = "header.stamp"
    attrs: dict[str, Any] = field(default_factory=dict)
    conversions: list[str] = field(default_factory=list)
    derive: bool = False
    aux: dict[str, np.ndarray] = field(default_factory=dict)
    issues: list[tuple[str, str]] = field(default_factory=list)


Columns = Mapping[str, Column]


@dataclass(frozen=True)
class Converter:
    """How one message type becomes one stream kind.

    paths(available) -> the dotted field paths to decode, or None if the definition lacks them;
    extract(columns, topic, mode) -> :class:`Extracted` (row by row, per batch);
    finish(extracted) -> :class:`Extracted` once the whole topic is gathered.
    """

    kind: str
    paths: Callable[[frozenset[str]], tuple[str, ...] | None]
    extract: Callable[[Columns, str, str], Extracted]
    finish: Callable[[Extracted], Extracted] = lambda e: e


HEADER = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id")


def _vec(c: Columns, prefix: str, names: str = "xyz") -> np.ndarray:
    return np.stack([np.asarray(c[f"{prefix}.{k}"], dtype=float) for k in names], axis=1)


def _cols(c: Columns, *names: str) -> np.ndarray:
    """(N, len(names)) float64 of the named scalar columns."""
    return np.stack([np.asarray(c[k], dtype=float) for k in names], axis=1)


def _stamp(c: Columns, prefix: str = "header.stamp") -> np.ndarray:
    sec = np.asarray(c[prefix + ".sec"], np.int64)
    return sec * 1_000_000_000 + np.asarray(c[prefix + ".nanosec"], np.int64)


def _frame(c: Columns, path: str) -> str:
    s = c.get(path)
    return s.first if isinstance(s, Strings) else ""


def is_ned(frame: str) -> bool:
    """A world frame named NED by the REP-103 suffix convention (``odom_ned``, ``map_ned``)."""
    f = frame.lower().strip("/")
    return f == "ned" or f.endswith("_ned")


def is_frd(frame: str) -> bool:
    """A body frame named FRD (``base_link_frd``, ``*_ned`` used for bodies, ``aircraft``)."""
    f = frame.lower().strip("/")
    return f in ("frd", "aircraft") or f.endswith(("_frd", "_ned"))


def _needs(*paths: str) -> Callable[[frozenset[str]], tuple[str, ...] | None]:
    return lambda have: paths if set(paths) <= have else None


def _body_vectors(v: np.ndarray, frame: str, what: str, conv: list[str]) -> np.ndarray:
    if is_frd(frame):
        conv.append(f"{what}: body FRD ({frame}) -> FLU")
        return rot.frd_to_flu(v)
    return v


def _attitude(q_xyzw: np.ndarray, world: str, body: str, conv: list[str]) -> np.ndarray:
    """ROS (x, y, z, w) orientation of body in world -> q_wb (w, x, y, z) in ENU / FLU."""
    q = rot.from_xyzw(q_xyzw)
    if is_ned(world):
        q = rot.multiply(rot.Q_ENU_NED, q)
        conv.append(f"orientation: world NED ({world}) -> ENU")
    if is_frd(body):
        q = rot.multiply(q, rot.Q_FRD_FLU)
        conv.append(f"orientation: body FRD ({body}) -> FLU")
    return q


def _world_vectors(v: np.ndarray, frame: str, what: str, conv: list[str]) -> np.ndarray:
    if is_ned(frame):
        conv.append(f"{what}: world NED ({frame}) -> ENU")
        return rot.ned_to_enu(v)
    return v


# ----------------------------------------------------------------------------------------------
# sensor_msgs, nav_msgs, geometry_msgs, mav_msgs, mavros_msgs, std_msgs

def _imu(c: Columns, topic: str, mode: str) -> Extracted:
    frame = _frame(c, "header.frame_id")
    conv: list[str] = []
    gyro = _body_vectors(_vec(c, "angular_velocity"), frame, "gyro", conv)
    accel = _body_vectors(_vec(c, "linear_acceleration"), frame, "accel", conv)
    return Extracted("imu", {"gyro_b_rad_s": gyro, "accel_b_m_s2": accel}, _stamp(c),
                     attrs={"frame_id": frame}, conversions=conv)


def _odometry(c: Columns, topic: str, mode: str) -> Extracted:
    world, body = _frame(c, "header.frame_id"), _frame(c, "child_frame_id")
    conv: list[str] = []
    q = _attitude(_vec(c, "pose.pose.orientation", "xyzw"), world, body, conv)
    pos = _world_vectors(_vec(c, "pose.pose.position"), world, "position", conv)
    v_b = _body_vectors(_vec(c, "twist.twist.linear"), body, "twist.linear", conv)
    w_b = _body_vectors(_vec(c, "twist.twist.angular"), body, "twist.angular", conv)
    with np.errstate(all="ignore"):            # garbage rows are dropped later as non-finite
        n = np.linalg.norm(q, axis=1, keepdims=True)
        vel = rot.rotate(q / np.where(n > 0, n, 1.0), v_b)
    conv.append("twist.linear: child (body) frame -> world, v_w = R(q_wb) v_b")
    fields = {"pos_w_m": pos, "vel_w_m_s": vel, "q_wb": q, "rate_b_rad_s": w_b}
    return Extracted("odometry", fields, _stamp(c),
                     attrs={"frame_id": world, "child_frame_id": body, "vel_derived": False,
                            "rate_derived": False}, conversions=conv)


def _odometry_finish(e: Extracted) -> Extracted:
    """An orientation never set (all zero, as in robot_localization's test bags): leave it out, keep the rest.

    The twist is in the child frame, so without an orientation it cannot be rotated to world; the world
    velocity is then differentiated from the positions (when they move), as for motion-capture poses.
    """
    q = e.fields.get("q_wb")
    if q is None or not q.shape[0]:
        return e
    with np.errstate(all="ignore"):
        usable = np.isfinite(q).all(axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 1e-9)
    if usable.any():
        return e
    del e.fields["q_wb"], e.fields["vel_w_m_s"]
    e.conversions = [c for c in e.conversions if not c.startswith(("orientation", "twist.linear"))]
    pos = e.fields["pos_w_m"]
    rows = np.isfinite(pos).all(axis=1)
    moves = bool(rows.any() and np.ptp(pos[rows], axis=0).max() > 0)
    if moves:
        e.derive = True
        e.attrs["vel_derived"] = True
        e.conversions.append("velocity: local quadratic fit over ±20 ms (noncausal) of the positions "
                             "(orientation unavailable, the child-frame twist cannot be rotated to world)")
        vel = "velocity differentiated from the positions"
    else:
        vel = "velocity unavailable (the twist is in the child frame and the position never changes)"
    why = (f"pose.pose.orientation is zero in all {q.shape[0]} messages (never set): orientation left out, "
           f"position and body rates kept, {vel}")
    e.issues.append(("orientation_unavailable", why))
    return e


def _pose(prefix: str, child: str | None) -> Callable[[Columns, str, str], Extracted]:
    def extract(c: Columns, topic: str, mode: str) -> Extracted:
        world = _frame(c, "header.frame_id")
        body = _frame(c, child) if child else ""
        conv: list[str] = []
        rotation, translation = ("rotation", "translation") if child else ("orientation", "position")
        q = _attitude(_vec(c, f"{prefix}.{rotation}", "xyzw"), world, body, conv)
        pos = _world_vectors(_vec(c, f"{prefix}.{translation}"), world, "position", conv)
        conv.append("velocity and body rates: local quadratic fit over ±20 ms (noncausal) of the poses")
        return Extracted("odometry", {"pos_w_m": pos, "q_wb": q}, _stamp(c),
                         attrs={"frame_id": world, "child_frame_id": body, "vel_derived": True,
                                "rate_derived": True}, conversions=conv, derive=True)
    return extract


def _tf_columns(c: Columns, topic: str, mode: str) -> Extracted:
    raise TypeError("tf messages are gathered by qlog.io.ros.tf.TfTree, not extracted column by column")


def _rpm_source(topic: str) -> str:
    return "commanded" if "command" in topic.lower() else "measured"


def _actuators(c: Columns, topic: str, mode: str) -> Extracted:
    w = np.asarray(c["angular_velocities"], dtype=float)
    u = np.asarray(c["normalized"], dtype=float)
    fields: dict[str, np.ndarray] = {}
    if w.ndim == 2 and w.shape[1]:
        fields["rpm"] = rad_s_to_rpm(w)
    if u.ndim == 2 and u.shape[1] and (not fields or u.shape[1] == w.shape[1]):
        fields["command_norm"] = u
    conv = ["angular_velocities: rad/s -> RPM"] if "rpm" in fields else []
    return Extracted("motors", fields, _stamp(c), attrs={"rpm_source": _rpm_source(topic)}, conversions=conv)


def _esc_items(field_name: str) -> Callable[[Columns, str, str], Extracted]:
    def extract(c: Columns, topic: str, mode: str) -> Extracted:
        rpm = np.asarray(c[f"{field_name}.rpm"], dtype=float)
        return Extracted("motors", {"rpm": rpm.reshape(rpm.shape[0], -1)}, _stamp(c),
                         attrs={"rpm_source": "measured"})
    return extract


def _std_array(c: Columns, topic: str, mode: str) -> Extracted:
    a = np.asarray(c["data"], dtype=float)
    a = a.reshape(a.shape[0], -1)
    unit = mode or "rpm"
    if unit == "command_norm":
        return Extracted("motors", {"command_norm": a}, None, attrs={"rpm_source": "commanded"})
    if unit == "pwm":
        u = np.clip((a - PWM_US[0]) / (PWM_US[1] - PWM_US[0]), 0.0, 1.0)
        return Extracted("motors", {"command_norm": u},
                         None, attrs={"rpm_source": "commanded"},
                         conversions=[f"data: PWM {PWM_US[0]:g}-{PWM_US[1]:g} us -> [0, 1]"])
    if unit == "rad_s":
        return Extracted("motors", {"rpm": rad_s_to_rpm(a)}, None, attrs={"rpm_source": _rpm_source(topic)},
                         conversions=["data: rad/s -> RPM"])
    if unit != "rpm":
        raise QlogError(f"--map motors={topic}:{unit}: unknown unit {unit!r}; expected rpm, rad_s, pwm or "
                        f"command_norm")
    return Extracted("motors", {"rpm": a}, None, attrs={"rpm_source": _rpm_source(topic)})


# ----------------------------------------------------------------------------------------------
# px4_msgs (uXRCE-DDS bridge): NED / FRD, microsecond timestamps

def _px4_time(c: Columns, name: str = "timestamp") -> np.ndarray:
    return np.asarray(c[name], np.int64) * 1000


def _sensor_combined(c: Columns, topic: str, mode: str) -> Extracted:
    conv = ["gyro, accel: body FRD -> FLU"]
    gyro = rot.frd_to_flu(np.asarray(c["gyro_rad"], dtype=float))
    accel = rot.frd_to_flu(np.asarray(c["accelerometer_m_s2"], dtype=float))
    return Extracted("imu", {"gyro_b_rad_s": gyro, "accel_b_m_s2": accel}, _px4_time(c), "px4 timestamp",
                     attrs={"frame_id": "px4 body FRD"}, conversions=conv)


def _vehicle_odometry_paths(have: frozenset[str]) -> tuple[str, ...] | None:
    new = ("timestamp", "pose_frame", "position", "q", "velocity_frame", "velocity", "angular_velocity")
    old = ("timestamp", "local_frame", "x", "y", "z", "q", "velocity_frame", "vx", "vy", "vz",
           "rollspeed", "pitchspeed", "yawspeed")
    extra = ("timestamp_sample",) if "timestamp_sample" in have else ()
    for paths in (new, old):
        if set(paths) <= have:
            return paths + extra
    return None


def _vehicle_odometry(c: Columns, topic: str, mode: str) -> Extracted:
    old = "position" not in c
    pos = _cols(c, "x", "y", "z") if old else np.asarray(c["position"], float)
    vel = _cols(c, "vx", "vy", "vz") if old else np.asarray(c["velocity"], float)
    rate = _cols(c, "rollspeed", "pitchspeed", "yawspeed") if old else np.asarray(c["angular_velocity"], float)
    q_ned_frd = np.asarray(c["q"], float)
    vframe = np.asarray(c["velocity_frame"], np.int64)
    body_vel = vframe == 3                              # BODY_FRD in both layouts
    conv = ["position: NED (or FRD-world) -> ENU", "q: q_(NED<-FRD) -> q_(ENU<-FLU)",
            "angular_velocity: FRD -> FLU"]
    with np.errstate(all="ignore"):            # NaN = invalid in PX4; such rows are dropped later
        usable = np.isfinite(q_ned_frd).all(axis=1, keepdims=True) & (
            np.linalg.norm(np.nan_to_num(q_ned_frd), axis=1, keepdims=True) > 0)
        q = rot.q_ned_frd_to_enu_flu(np.where(usable, q_ned_frd, [1.0, 0.0, 0.0, 0.0]))
        q = np.where(usable, q, np.nan)
        vel_b = rot.rotate(np.nan_to_num(q), rot.frd_to_flu(vel))
    vel_w = np.where(body_vel[:, None], vel_b, rot.ned_to_enu(vel))
    if body_vel.any():
        conv.append("velocity (BODY_FRD frame): FRD -> FLU, rotated to world")
    conv.append("velocity (NED / FRD-world frame): NED -> ENU")
    stamp = _px4_time(c, "timestamp_sample" if "timestamp_sample" in c else "timestamp")
    return Extracted("odometry", {"pos_w_m": rot.ned_to_enu(pos), "vel_w_m_s": vel_w, "q_wb": q,
                                  "rate_b_rad_s": rot.frd_to_flu(rate)}, stamp, "px4 timestamp",
                     attrs={"frame_id": "px4 NED", "child_frame_id": "px4 body FRD", "vel_derived": False,
                            "rate_derived": False}, conversions=conv)


def _esc_status(c: Columns, topic: str, mode: str) -> Extracted:
    rpm = np.asarray(c["esc.esc_rpm"], dtype=float)
    return Extracted("motors", {"rpm": rpm}, _px4_time(c), "px4 timestamp", attrs={"rpm_source": "measured"},
                     aux={"esc_count": np.asarray(c["esc_count"], np.int64)})


def _esc_status_finish(e: Extracted) -> Extracted:
    count = int(np.max(e.aux["esc_count"])) if e.aux["esc_count"].size else 0
    rpm = e.fields["rpm"]
    if 0 < count <= rpm.shape[1]:
        e.fields["rpm"] = rpm[:, :count]
        e.conversions.append(f"esc_rpm: the first esc_count = {count} channels")
    return e


def _actuator_motors(c: Columns, topic: str, mode: str) -> Extracted:
    return Extracted("motors", {"command_norm": np.asarray(c["control"], dtype=float)}, _px4_time(c),
                     "px4 timestamp", attrs={"rpm_source": "commanded"})


def _actuator_motors_finish(e: Extracted) -> Extracted:
    u = e.fields["command_norm"]
    used = np.isfinite(u).any(axis=0)
    n = int(np.flatnonzero(used)[-1]) + 1 if used.any() else 0
    e.fields["command_norm"] = np.nan_to_num(u[:, :n], nan=0.0)
    e.conversions.append(f"control: NaN (disarmed) -> 0; channels 1..{n} (the last ever finite)")
    return e


_IMU = _needs(*HEADER, *(f"{v}.{k}" for v in ("angular_velocity", "linear_acceleration") for k in "xyz"))
_ODOM = _needs(*HEADER, "child_frame_id", *(f"pose.pose.position.{k}" for k in "xyz"),
               *(f"pose.pose.orientation.{k}" for k in "xyzw"),
               *(f"twist.twist.{v}.{k}" for v in ("linear", "angular") for k in "xyz"))
_POSE = _needs(*HEADER, *(f"pose.position.{k}" for k in "xyz"), *(f"pose.orientation.{k}" for k in "xyzw"))
_POSE_COV = _needs(*HEADER, *(f"pose.pose.position.{k}" for k in "xyz"),
                   *(f"pose.pose.orientation.{k}" for k in "xyzw"))
_TF = _needs(*HEADER, "child_frame_id", *(f"transform.translation.{k}" for k in "xyz"),
             *(f"transform.rotation.{k}" for k in "xyzw"))

CONVERTERS: dict[str, Converter] = {
    "sensor_msgs/msg/Imu": Converter("imu", _IMU, _imu),
    "nav_msgs/msg/Odometry": Converter("odometry", _ODOM, _odometry, _odometry_finish),
    "geometry_msgs/msg/PoseStamped": Converter("odometry", _POSE, _pose("pose", None)),
    "geometry_msgs/msg/PoseWithCovarianceStamped": Converter("odometry", _POSE_COV, _pose("pose.pose", None)),
    "geometry_msgs/msg/TransformStamped": Converter("odometry", _TF, _pose("transform", "child_frame_id")),
    "tf2_msgs/msg/TFMessage": Converter("odometry", _needs("transforms"), _tf_columns),
    "tf/msg/tfMessage": Converter("odometry", _needs("transforms"), _tf_columns),
    "mav_msgs/msg/Actuators": Converter("motors", _needs(*HEADER[:2], "angular_velocities", "normalized"),
                                        _actuators),
    "mavros_msgs/msg/ESCTelemetry": Converter("motors", _needs(*HEADER[:2], "esc_telemetry.rpm"),
                                              _esc_items("esc_telemetry")),
    "mavros_msgs/msg/ESCStatus": Converter("motors", _needs(*HEADER[:2], "esc_status.rpm"),
                                           _esc_items("esc_status")),
    "px4_msgs/msg/SensorCombined": Converter("imu", _needs("timestamp", "gyro_rad", "accelerometer_m_s2"),
                                             _sensor_combined),
    "px4_msgs/msg/VehicleOdometry": Converter("odometry", _vehicle_odometry_paths, _vehicle_odometry),
    "px4_msgs/msg/EscStatus": Converter("motors", _needs("timestamp", "esc_count", "esc.esc_rpm"),
                                        _esc_status, _esc_status_finish),
    "px4_msgs/msg/ActuatorMotors": Converter("motors", _needs("timestamp", "control"), _actuator_motors,
                                             _actuator_motors_finish),
}
"""Message type -> converter, for automatic mapping."""

ARRAY_CONVERTER = Converter("motors", _needs("data"), _std_array)
"""std_msgs/*MultiArray -> motors, for explicit mappings only."""


def converter_for(msgtype: str, mapped: bool = False) -> Converter | None:
    """The converter of a message type (arrays only when the topic is mapped explicitly)."""
    if msgtype in CONVERTERS:
        return CONVERTERS[msgtype]
    return ARRAY_CONVERTER if mapped and msgtype in ARRAY_TYPES else None


def is_reference_topic(topic: str) -> bool:
    """Topic names that carry commands (setpoints, goals): never taken as measured odometry."""
    t = topic.lower()
    return any(w in t for w in REFERENCE_WORDS)


def field_paths(typestore: Any, msgtype: str) -> frozenset[str]:
    """Every dotted field path of a message type (through nested types, arrays and sequences of structs)."""
    out: set[str] = set()

    def walk(t: str, prefix: str, depth: int) -> None:
        if depth > 8 or t not in typestore.fielddefs:
            return
        for name, (node, arg) in typestore.fielddefs[t][1]:
            path = prefix + name
            out.add(path)
            if node == Nodetype.NAME:
                walk(arg, path + ".", depth + 1)
            elif node in (Nodetype.ARRAY, Nodetype.SEQUENCE) and arg[0][0] == Nodetype.NAME:
                walk(arg[0][1], path + ".", depth + 1)

    walk(msgtype, "", 0)
    return frozenset(out)
