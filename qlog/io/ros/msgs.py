"""Definitions of the non-core message types qlog maps, and typestores built from embedded definitions.

Files normally embed their definitions (MCAP schemas, ROS 1 connection headers,
rosbag2 metadata v4+); the texts below are the fallback for bags without them
and what qlog's fixture writers embed. px4_msgs follow PX4 v1.14+ (uXRCE-DDS); tf2_msgs/TFMessage is
absent from the ROS 1 store, tf/tfMessage (ROS 1 tf) from every store.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

DEFINITIONS: dict[str, str] = {
    "mav_msgs/msg/Actuators": """\
std_msgs/Header header
float64[] angles
float64[] angular_velocities
float64[] normalized
""",
    "mavros_msgs/msg/ESCTelemetryItem": """\
std_msgs/Header header
float32 temperature
float32 voltage
float32 current
float32 totalcurrent
int32 rpm
uint16 count
""",
    "mavros_msgs/msg/ESCTelemetry": """\
std_msgs/Header header
mavros_msgs/ESCTelemetryItem[] esc_telemetry
""",
    "mavros_msgs/msg/ESCStatusItem": """\
std_msgs/Header header
int32 rpm
float32 voltage
float32 current
""",
    "mavros_msgs/msg/ESCStatus": """\
std_msgs/Header header
mavros_msgs/ESCStatusItem[] esc_status
""",
    "px4_msgs/msg/SensorCombined": """\
uint64 timestamp
float32[3] gyro_rad
uint32 gyro_integral_dt
int32 accelerometer_timestamp_relative
float32[3] accelerometer_m_s2
uint32 accelerometer_integral_dt
uint8 accelerometer_clipping
uint8 gyro_clipping
uint8 accel_calibration_count
uint8 gyro_calibration_count
""",
    "px4_msgs/msg/VehicleOdometry": """\
uint64 timestamp
uint64 timestamp_sample
uint8 pose_frame
float32[3] position
float32[4] q
uint8 velocity_frame
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
""",
    "px4_msgs/msg/EscReport": """\
uint64 timestamp
uint32 esc_errorcount
int32 esc_rpm
float32 esc_voltage
float32 esc_current
float32 esc_temperature
uint8 esc_address
uint8 esc_cmdcount
uint8 esc_state
uint8 actuator_function
uint16 failures
int8 esc_power
""",
    "px4_msgs/msg/EscStatus": """\
uint64 timestamp
uint16 counter
uint8 esc_count
uint8 esc_connectiontype
uint8 esc_online_flags
uint8 esc_armed_flags
px4_msgs/EscReport[8] esc
""",
    "px4_msgs/msg/ActuatorMotors": """\
uint64 timestamp
uint64 timestamp_sample
uint16 reversible_flags
float32[12] control
""",
    "tf2_msgs/msg/TFMessage": """\
geometry_msgs/TransformStamped[] transforms
""",
    "tf/msg/tfMessage": """\
geometry_msgs/TransformStamped[] transforms
""",
}
"""Message type -> ``.msg`` text (dependencies listed before their users)."""

STORES = {"noetic": Stores.ROS1_NOETIC, "foxy": Stores.ROS2_FOXY, "galactic": Stores.ROS2_GALACTIC,
          "humble": Stores.ROS2_HUMBLE, "iron": Stores.ROS2_IRON, "jazzy": Stores.ROS2_JAZZY,
          "kilted": Stores.ROS2_KILTED}


def extra_types() -> dict[str, Any]:
    """Parsed :data:`DEFINITIONS`, ready for ``Typestore.register``."""
    typs: dict[str, Any] = {}
    for name, text in DEFINITIONS.items():
        typs.update(get_types_from_msg(text, name))
    return typs


@lru_cache(maxsize=8)
def base_typestore(distro: str = "humble") -> Any:
    """A rosbags store for ``distro`` plus :data:`DEFINITIONS` (shared, read-only use)."""
    ts = get_typestore(STORES.get(distro, Stores.ROS2_HUMBLE))
    ts.register({k: v for k, v in extra_types().items() if k not in ts.fielddefs})
    return ts


def _referenced(fielddefs: dict[str, Any], name: str) -> set[str]:
    out: set[str] = set()
    stack = [name]
    while stack:
        t = stack.pop()
        if t in out or t not in fielddefs:
            continue
        out.add(t)
        stack.extend(r for _, desc in fielddefs[t][1] if (r := _ref(desc)) is not None)
    return out


_CACHE: dict[tuple[str, str, str, str], Any] = {}


def typestore_for(msgtype: str, text: str, encoding: str, distro: str = "humble") -> Any:
    """A typestore holding ``msgtype`` as the file defines it, the gaps filled from the base store.

    ``encoding`` is "msg" (ROS 1 / ros2msg concatenated definitions) or "idl".

    An empty or unparsable definition gives the base store (the type is then known only if the
    base store or :data:`DEFINITIONS` has it).
    """
    key = (msgtype, text, encoding, distro)
    if key in _CACHE:
        return _CACHE[key]
    if len(_CACHE) > 256:
        _CACHE.clear()
    base = base_typestore(distro)
    ts = base
    if text.strip():
        try:
            typs = get_types_from_idl(text) if encoding == "idl" else _parse_msg(text, msgtype)
            ts = get_typestore(Stores.EMPTY)
            ts.register(typs)
            missing: set[str] = set()
            for t in list(ts.fielddefs):
                for _, desc in ts.fielddefs[t][1]:
                    ref = _ref(desc)
                    if ref and ref not in ts.fielddefs:
                        missing |= _referenced(base.fielddefs, ref)
            if missing:
                ts.register({k: base.fielddefs[k] for k in missing})
            if not _complete(ts.fielddefs, msgtype):
                ts = base
        except (TypesysError, ValueError, KeyError, IndexError, AssertionError, RecursionError):
            ts = base
    _CACHE[key] = ts
    return ts


def _complete(fielddefs: dict[str, Any], name: str) -> bool:
    """Every type ``name`` refers to (recursively) is defined."""
    if name not in fielddefs:
        return True                       # not defined here at all: the caller reports it unknown
    return all(r is None or r in fielddefs for t in _referenced(fielddefs, name)
               for _, desc in fielddefs[t][1] for r in (_ref(desc),))


def _ref(desc: Any) -> str | None:
    """The message type a field refers to (itself, or as array / sequence element), if any."""
    node, arg = desc
    if node == Nodetype.NAME:
        return arg
    if node in (Nodetype.ARRAY, Nodetype.SEQUENCE) and arg[0][0] == Nodetype.NAME:
        return arg[0][1]
    return None


def _parse_msg(text: str, msgtype: str) -> dict[str, Any]:
    """Types of a concatenated ``.msg`` definition (ROS 1 connection header, ros2msg schema)."""
    sep = "=" * 80 + "\n"
    if text.startswith(sep + "IDL: "):
        typs: dict[str, Any] = {}
        for part in text.split(sep)[1:]:
            typs.update(get_types_from_idl(part.split("\n", 1)[1]))
        return typs
    return get_types_from_msg(text, msgtype)
