"""Fixture writers: a qlog Flight as a ROS 1 bag, a ROS 2 bag (sqlite3 or mcap storage) or a plain MCAP file.

Streams are written back in ROS conventions (the inverse of :mod:`qlog.io.ros.convert`):
``imu`` as sensor_msgs/Imu (frame ``imu_link``, FLU), ``odometry`` as
nav_msgs/Odometry (``odom`` ENU -> ``base_link`` FLU, twist in the child frame,
quaternion x, y, z, w), optionally the same poses as geometry_msgs/PoseStamped
(motion capture), ``motors`` as mav_msgs/Actuators (RPM -> rad/s; its
definition is embedded, it is not in any standard store). Stamps are
``meta.t0_ns + round(t_s * 1e9)``; ``header_ns`` / ``log_ns`` override them per
stream so tests can inject duplicated, out-of-order, unset or jumping stamps.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.flight import Flight, Imu, Motors, Odometry, kind_of
from qlog.io.typed import require_as
from qlog.units import rpm_to_rad_s

DEFAULT_TOPICS = {"imu": "/imu", "odometry": "/odom", "motors": None}
"""Stream -> topic. motors (None): ``/command/motor_speed`` if commanded, else ``/motor_speed``."""


def _typestore(ros1: bool) -> Any:
    from qlog.io.ros.msgs import base_typestore
    return base_typestore("noetic" if ros1 else "humble")


def _topics(flight: Flight, topics: Mapping[str, str | None] | None) -> dict[str, str]:
    """Stream name -> topic for the streams to write (kinds imu, odometry, motors, plus "pose")."""
    out = dict(DEFAULT_TOPICS)
    out.update(topics or {})
    m = flight.get("motors")
    if out.get("motors") is None and m is not None:
        out["motors"] = "/command/motor_speed" if m.attrs.get("rpm_source") == "commanded" else "/motor_speed"
    def writable(name: str) -> bool:
        if name == "pose":
            return flight.has("odometry")
        return name in flight.streams and kind_of(name) in ("imu", "odometry", "motors")

    return {name: topic for name, topic in out.items() if topic and writable(name)}


def _stamps(flight: Flight, name: str, over: Mapping[str, np.ndarray] | None) -> np.ndarray:
    if over and name in over:
        return np.asarray(over[name], np.int64)
    s = flight.streams["odometry" if name == "pose" else name]
    return flight.meta.t0_ns + np.round(s.t_s * 1e9).astype(np.int64)


MSGTYPES = {"imu": "sensor_msgs/msg/Imu", "odometry": "nav_msgs/msg/Odometry",
            "pose": "geometry_msgs/msg/PoseStamped", "motors": "mav_msgs/msg/Actuators"}


def messages(flight: Flight, ros1: bool, topics: Mapping[str, str | None] | None = None,
             header_ns: Mapping[str, np.ndarray] | None = None,
             log_ns: Mapping[str, np.ndarray] | None = None) -> Iterator[tuple[str, str, int, Any]]:
    """(topic, msgtype, log_time_ns, message object) of every sample, streams merged by log time.

    ``topics`` maps stream names (``imu``, ``imu_2``, ``odometry``, ``motors``, ...; ``pose`` = the
    odometry poses as PoseStamped) to topics; ``header_ns`` / ``log_ns`` override stamps per stream name.
    """
    ts = _typestore(ros1)
    T = ts.types
    hdr_kw = {"seq": 0} if ros1 else {}

    def header(ns: int, frame: str) -> Any:
        return T["std_msgs/msg/Header"](**hdr_kw, stamp=T["builtin_interfaces/msg/Time"](
            sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=frame)

    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    point = T["geometry_msgs/msg/Point"]
    pose = T["geometry_msgs/msg/Pose"]
    cov_none = np.zeros(9)
    cov_none[0] = -1.0
    makers: list[tuple[str, str, str, np.ndarray, Callable[[int], Any]]] = []
    for name, topic in _topics(flight, topics).items():
        kind = "pose" if name == "pose" else kind_of(name)
        hs = _stamps(flight, name, header_ns)
        make: Callable[[int], Any]
        if kind == "imu":
            s_imu = require_as(flight, name, Imu)
            n = len(s_imu)
            g = s_imu.gyro_b_rad_s if s_imu.gyro_b_rad_s is not None else np.zeros((n, 3))
            a = s_imu.accel_b_m_s2 if s_imu.accel_b_m_s2 is not None else np.zeros((n, 3))

            def make_imu(i: int, hs=hs, g=g, a=a) -> Any:
                return T["sensor_msgs/msg/Imu"](header(hs[i], "imu_link"), quat(0.0, 0.0, 0.0, 1.0), cov_none,
                                                vec(*g[i]), np.zeros(9), vec(*a[i]), np.zeros(9))
            make = make_imu
        elif kind in ("odometry", "pose"):
            s = require_as(flight, "odometry" if name == "pose" else name, Odometry)
            n = len(s)
            pos = s.pos_w_m if s.pos_w_m is not None else np.zeros((n, 3))
            q = s.q_wb if s.q_wb is not None else np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
            qx = rot.to_xyzw(q)
            v_b = rot.rotate_inverse(q, s.vel_w_m_s) if s.vel_w_m_s is not None else np.zeros((n, 3))
            w_b = s.rate_b_rad_s if s.rate_b_rad_s is not None else np.zeros((n, 3))
            if kind == "pose":
                def make_pose(i: int, hs=hs, pos=pos, qx=qx) -> Any:
                    return T["geometry_msgs/msg/PoseStamped"](header(hs[i], "world"),
                                                              pose(point(*pos[i]), quat(*qx[i])))
                make = make_pose
            else:
                def make_odometry(i: int, hs=hs, pos=pos, qx=qx, v_b=v_b, w_b=w_b) -> Any:
                    return T["nav_msgs/msg/Odometry"](
                        header(hs[i], "odom"), "base_link",
                        T["geometry_msgs/msg/PoseWithCovariance"](pose(point(*pos[i]), quat(*qx[i])),
                                                                  np.zeros(36)),
                        T["geometry_msgs/msg/TwistWithCovariance"](
                            T["geometry_msgs/msg/Twist"](vec(*v_b[i]), vec(*w_b[i])), np.zeros(36)))
                make = make_odometry
        else:
            s_m = require_as(flight, name, Motors)
            n = len(s_m)
            w = rpm_to_rad_s(s_m.rpm) if s_m.rpm is not None else np.zeros((n, 0))
            u = s_m.command_norm if s_m.command_norm is not None else np.zeros((n, 0))

            def make_motors(i: int, hs=hs, w=w, u=u) -> Any:
                return T["mav_msgs/msg/Actuators"](header(hs[i], "base_link"), np.zeros(0), w[i].copy(),
                                                   u[i].copy())
            make = make_motors
        makers.append((name, topic, MSGTYPES[kind], hs, make))
    order = []
    for k, (name, _, _, hs, _) in enumerate(makers):
        lt = np.asarray(log_ns[name], np.int64) if log_ns and name in log_ns else hs
        # merge streams by log time but never reorder inside a stream (a recorder writes in arrival order)
        key = np.maximum.accumulate(lt) if lt.size else lt
        order.append(np.stack([key, lt, np.full(lt.size, k), np.arange(lt.size)], axis=1))
    allm = np.concatenate(order) if order else np.zeros((0, 4), np.int64)
    allm = allm[np.argsort(allm[:, 0], kind="stable")]
    for _, lt, k, i in allm.tolist():
        _, topic, msgtype, _, make = makers[k]
        yield topic, msgtype, int(lt), make(i)


def write_rosbag1(flight: Flight, path: str | Path, topics: Mapping[str, str | None] | None = None, *,
                  compression: str | None = None, chunk_size: int = 1 << 20,
                  header_ns: Mapping[str, np.ndarray] | None = None,
                  log_ns: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write a ROS 1 bag (v2.0, indexed); compression None, "bz2" or "lz4"; chunks of ~chunk_size bytes."""
    from rosbags.rosbag1 import Writer

    p = Path(path)
    ts = _typestore(True)
    w = Writer(p)
    w.chunk_threshold = int(chunk_size)
    if compression:
        w.set_compression(Writer.CompressionFormat[compression.upper()])
    conns: dict[str, Any] = {}
    with w:
        for topic, msgtype, lt, msg in messages(flight, True, topics, header_ns, log_ns):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], lt, ts.serialize_ros1(msg, msgtype))
    return p


def write_rosbag2(flight: Flight, path: str | Path, storage: str = "sqlite3",
                  topics: Mapping[str, str | None] | None = None, *,
                  header_ns: Mapping[str, np.ndarray] | None = None,
                  log_ns: Mapping[str, np.ndarray] | None = None, compression: str | None = None) -> Path:
    """Write a ROS 2 bag folder (rosbag2 v9) with ``storage`` "sqlite3" or "mcap"; definitions embedded.

    ``compression`` "file" or "message" compresses with zstd (rosbag2's compression modes).
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    p = Path(path)
    ts = _typestore(False)
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    conns: dict[str, Any] = {}
    w = Writer(p, version=9, storage_plugin=plugin)
    if compression:
        w.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with w:
        for topic, msgtype, lt, msg in messages(flight, False, topics, header_ns, log_ns):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], lt, ts.serialize_cdr(msg, msgtype))
    return p


def write_mcap(flight: Flight, path: str | Path, topics: Mapping[str, str | None] | None = None, *,
               compression: str = "zstd", chunk_size: int = 1 << 20,
               header_ns: Mapping[str, np.ndarray] | None = None,
               log_ns: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write a plain MCAP file: profile ros2, CDR messages, ros2msg schemas embedded."""
    from mcap.writer import CompressionType, Writer

    p = Path(path)
    ts = _typestore(False)
    channels: dict[str, int] = {}
    with open(p, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType[compression.upper()])
        w.start(profile="ros2", library="qlog.io.ros.writers")
        for topic, msgtype, lt, msg in messages(flight, False, topics, header_ns, log_ns):
            if topic not in channels:
                text = ts.generate_msgdef(msgtype, ros_version=2)[0]
                sid = w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            data = bytes(ts.serialize_cdr(msg, msgtype))
            w.add_message(channels[topic], log_time=lt, data=data, publish_time=lt)
        w.finish()
    return p


# ----------------------------------------------------------------------------------------------
# arbitrary messages (tf trees, PoseWithCovarianceStamped, hand-made odometry) for importer tests

def write_messages(path: str | Path, container: str, msgs: Iterator[tuple[str, str, int, Any]] | list,
                   ros1: bool | None = None, mcap_chunks: bool = True) -> Path:
    """Write ``(topic, msgtype, log_time_ns, message)`` tuples in log-time order to one container.

    ``container`` is "rosbag1", "rosbag2" (sqlite3), "rosbag2-mcap" or "mcap"; the messages must be
    built from :func:`typestore` of the matching ROS version (ROS 1 for "rosbag1"). ``mcap_chunks``
    False writes a plain MCAP's messages outside chunks (no CRC covers them, as some recorders do).
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    p = Path(path)
    is_ros1 = container == "rosbag1" if ros1 is None else ros1
    ts = _typestore(is_ros1)
    if container == "mcap":
        from mcap.writer import Writer

        channels: dict[str, int] = {}
        with open(p, "wb") as f:
            w = Writer(f, use_chunking=mcap_chunks)
            w.start(profile="ros2", library="qlog.io.ros.writers")
            for topic, msgtype, lt, msg in msgs:
                if topic not in channels:
                    text = ts.generate_msgdef(msgtype, ros_version=2)[0]
                    sid = w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
                    channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
                w.add_message(channels[topic], log_time=lt, data=bytes(ts.serialize_cdr(msg, msgtype)),
                              publish_time=lt)
            w.finish()
        return p
    conns: dict[str, Any] = {}
    if container == "rosbag1":
        with Writer1(p) as w1:
            for topic, msgtype, lt, msg in msgs:
                if topic not in conns:
                    conns[topic] = w1.add_connection(topic, msgtype, typestore=ts)
                w1.write(conns[topic], lt, ts.serialize_ros1(msg, msgtype))
        return p
    plugin = {"rosbag2": StoragePlugin.SQLITE3, "rosbag2-mcap": StoragePlugin.MCAP}[container]
    with Writer2(p, version=9, storage_plugin=plugin) as w2:
        for topic, msgtype, lt, msg in msgs:
            if topic not in conns:
                conns[topic] = w2.add_connection(topic, msgtype, typestore=ts)
            w2.write(conns[topic], lt, ts.serialize_cdr(msg, msgtype))
    return p


def typestore(ros1: bool) -> Any:
    """The typestore the fixture writers serialize with (ROS 1 noetic or ROS 2 humble, plus qlog's types)."""
    return _typestore(ros1)


def transform_stamped(ros1: bool, stamp_ns: int, parent: str, child: str, xyz: Any, q_wxyz: Any) -> Any:
    """A geometry_msgs/TransformStamped (``q_wxyz`` = rotation of child in parent, scalar first)."""
    T = _typestore(ros1).types
    hdr_kw = {"seq": 0} if ros1 else {}
    qx = rot.to_xyzw(np.asarray(q_wxyz, float))
    return T["geometry_msgs/msg/TransformStamped"](
        T["std_msgs/msg/Header"](**hdr_kw, stamp=T["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=parent),
        child, T["geometry_msgs/msg/Transform"](T["geometry_msgs/msg/Vector3"](*map(float, xyz)),
                                                T["geometry_msgs/msg/Quaternion"](*map(float, qx))))


def tf_message(ros1: bool, transforms: list[Any], legacy: bool = False) -> tuple[str, Any]:
    """(msgtype, message) of a tf2_msgs/TFMessage, or ROS 1 tf/tfMessage when ``legacy``."""
    name = "tf/msg/tfMessage" if legacy else "tf2_msgs/msg/TFMessage"
    return name, _typestore(ros1).types[name](transforms)


def pose_with_covariance_stamped(ros1: bool, stamp_ns: int, frame: str, xyz: Any, q_wxyz: Any) -> Any:
    """A geometry_msgs/PoseWithCovarianceStamped with a zero covariance."""
    T = _typestore(ros1).types
    hdr_kw = {"seq": 0} if ros1 else {}
    qx = rot.to_xyzw(np.asarray(q_wxyz, float))
    return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        T["std_msgs/msg/Header"](**hdr_kw, stamp=T["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame),
        T["geometry_msgs/msg/PoseWithCovariance"](
            T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](*map(float, xyz)),
                                        T["geometry_msgs/msg/Quaternion"](*map(float, qx))), np.zeros(36)))


def odometry_message(ros1: bool, stamp_ns: int, frame: str, child: str, xyz: Any, q_xyzw: Any,
                     twist_linear: Any, twist_angular: Any) -> Any:
    """A nav_msgs/Odometry with the orientation given raw (x, y, z, w), so it may be left unset (zero)."""
    T = _typestore(ros1).types
    hdr_kw = {"seq": 0} if ros1 else {}
    vec = T["geometry_msgs/msg/Vector3"]
    return T["nav_msgs/msg/Odometry"](
        T["std_msgs/msg/Header"](**hdr_kw, stamp=T["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame),
        child,
        T["geometry_msgs/msg/PoseWithCovariance"](
            T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](*map(float, xyz)),
                                        T["geometry_msgs/msg/Quaternion"](*map(float, q_xyzw))),
            np.zeros(36)),
        T["geometry_msgs/msg/TwistWithCovariance"](
            T["geometry_msgs/msg/Twist"](vec(*map(float, twist_linear)), vec(*map(float, twist_angular))),
            np.zeros(36)))
