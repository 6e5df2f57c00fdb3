"""qlog.io.ros.cdr (vectorised decode == rosbags' deserializer), qlog.io.ros.convert converters and derivation."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from qlog import rotations as rot
from qlog.errors import MissingDataError
from qlog.flight import Flight, FlightMeta, Imu
from qlog.io.ros.cdr import RawBatch, Strings, decode
from qlog.io.ros.convert import CONVERTERS, field_paths, is_frd, is_ned
from qlog.io.ros.derive import derive_motion, local_derivative
from qlog.io.ros.msgs import base_typestore
from qlog.require import require_stream

RNG = np.random.default_rng(7)


def _store(ros1: bool):
    return base_typestore("noetic" if ros1 else "humble")


def _header(T, i: int, frame: str, ros1: bool):
    kw = {"seq": i} if ros1 else {}
    return T["std_msgs/msg/Header"](
        **kw, stamp=T["builtin_interfaces/msg/Time"](1_700_000_000 + i, 1000 * i), frame_id=frame
    )


def _samples(msgtype: str, T, n: int, ros1: bool) -> list:
    vec, quat, point = (
        T["geometry_msgs/msg/Vector3"],
        T["geometry_msgs/msg/Quaternion"],
        T["geometry_msgs/msg/Point"],
    )
    r = lambda *s: RNG.normal(size=s)
    frame = lambda i: "imu" + "_x" * (i % 4)
    out = []
    for i in range(n):
        if msgtype == "sensor_msgs/msg/Imu":
            m = T[msgtype](
                _header(T, i, frame(i), ros1), quat(*r(4)), r(9), vec(*r(3)), r(9), vec(*r(3)), r(9)
            )
        elif msgtype == "nav_msgs/msg/Odometry":
            m = T[msgtype](
                _header(T, i, "odom", ros1),
                "base" + "_link" * (i % 3),
                T["geometry_msgs/msg/PoseWithCovariance"](
                    T["geometry_msgs/msg/Pose"](point(*r(3)), quat(*r(4))), r(36)
                ),
                T["geometry_msgs/msg/TwistWithCovariance"](
                    T["geometry_msgs/msg/Twist"](vec(*r(3)), vec(*r(3))), r(36)
                ),
            )
        elif msgtype == "geometry_msgs/msg/PoseStamped":
            m = T[msgtype](
                _header(T, i, frame(i), ros1), T["geometry_msgs/msg/Pose"](point(*r(3)), quat(*r(4)))
            )
        elif msgtype == "geometry_msgs/msg/TransformStamped":
            m = T[msgtype](
                _header(T, i, "world", ros1),
                frame(i),
                T["geometry_msgs/msg/Transform"](vec(*r(3)), quat(*r(4))),
            )
        elif msgtype == "mav_msgs/msg/Actuators":
            m = T[msgtype](_header(T, i, "base_link", ros1), r(0), r(4), r(4))
        elif msgtype == "px4_msgs/msg/SensorCombined":
            m = T[msgtype](
                i * 4000, r(3).astype(np.float32), 4000, 0, r(3).astype(np.float32), 4000, 0, 0, 1, 1
            )
        elif msgtype == "px4_msgs/msg/VehicleOdometry":
            f = lambda k: r(k).astype(np.float32)
            m = T[msgtype](i, i, 1, f(3), f(4), 1, f(3), f(3), f(3), f(3), f(3), 0, 0)
        elif msgtype == "px4_msgs/msg/EscStatus":
            rep = T["px4_msgs/msg/EscReport"]
            escs = [
                rep(i, 0, int(1000 + 10 * k + i), 16.0, 2.0, 30.0, k, 0, 0, 101 + k, 0, 50) for k in range(8)
            ]
            m = T[msgtype](i, i, 4, 0, 15, 15, escs)
        elif msgtype == "px4_msgs/msg/ActuatorMotors":
            u = np.full(12, np.nan, np.float32)
            u[:4] = RNG.uniform(0, 1, 4)
            m = T[msgtype](i, i, 0, u)
        elif msgtype == "mavros_msgs/msg/ESCTelemetry":
            item = T["mavros_msgs/msg/ESCTelemetryItem"]
            m = T[msgtype](
                _header(T, i, "", ros1),
                [item(_header(T, i, "esc", ros1), 30.0, 16.0, 2.0, 0.1, int(2000 + k), 1) for k in range(4)],
            )
        else:
            raise AssertionError(msgtype)
        out.append(m)
    return out


def _batch(ts, msgtype: str, msgs: list, ros1: bool, prefix: bytes = b"") -> RawBatch:
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    raws = [prefix + bytes(ser(m, msgtype)) for m in msgs]
    b = RawBatch.from_messages(raws, range(len(raws)))
    if prefix:  # messages not at the start of the buffer: irregular spacing
        b = RawBatch(b.data, b.start + len(prefix), b.size - len(prefix), b.log_time_ns)
    return b


def _assert_same(a, b) -> None:
    assert a.keys() == b.keys()
    for p in a:
        x, y = a[p], b[p]
        if isinstance(x, Strings):
            assert [x.values[i] for i in x.index] == [y.values[i] for i in y.index], p
        else:
            assert x.shape == y.shape, p
            assert np.array_equal(x, y, equal_nan=True), p


FIXED = [
    "sensor_msgs/msg/Imu",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TransformStamped",
    "mav_msgs/msg/Actuators",
    "px4_msgs/msg/SensorCombined",
    "px4_msgs/msg/VehicleOdometry",
    "px4_msgs/msg/EscStatus",
    "px4_msgs/msg/ActuatorMotors",
]


CASES = [(m, False) for m in FIXED] + [(m, True) for m in FIXED if not m.startswith("px4_msgs")]
"""(message type, ROS 1 serialization?): px4_msgs exist only in ROS 2."""


@pytest.mark.parametrize(("msgtype", "ros1"), CASES)
def test_fast_path_identical_to_rosbags_deserializer(msgtype: str, ros1: bool) -> None:
    ts = _store(ros1)
    paths = CONVERTERS[msgtype].paths(field_paths(ts, msgtype))
    assert paths
    msgs = _samples(msgtype, ts.types, 37, ros1)
    for prefix in (b"", b"\x01\x02\x03"):
        batch = _batch(ts, msgtype, msgs, ros1, prefix)
        fast = decode(batch, ts, msgtype, paths, cdr=not ros1)
        slow = decode(batch, ts, msgtype, paths, cdr=not ros1, fast=False)
        assert fast.fast == len(msgs) and slow.fast == 0
        assert fast.valid.all() and slow.valid.all()
        _assert_same(fast.columns, slow.columns)


def test_sequences_of_structs_vectorise_when_their_length_is_constant() -> None:
    ts = _store(False)
    msgtype = "mavros_msgs/msg/ESCTelemetry"
    paths = CONVERTERS[msgtype].paths(field_paths(ts, msgtype))
    msgs = _samples(msgtype, ts.types, 5, False)
    d = decode(_batch(ts, msgtype, msgs, False), ts, msgtype, paths)
    assert d.fast == 5 and d.valid.all()
    _assert_same(d.columns, decode(_batch(ts, msgtype, msgs, False), ts, msgtype, paths, fast=False).columns)
    assert np.array_equal(d.columns["esc_telemetry.rpm"], np.tile([2000, 2001, 2002, 2003], (5, 1)))
    msgs[2].esc_telemetry.pop()  # a varying length: rosbags decodes every message
    d = decode(_batch(ts, msgtype, msgs, False), ts, msgtype, paths)
    assert d.fast == 0 and d.valid.all()
    rpm = d.columns["esc_telemetry.rpm"]
    assert rpm.shape == (5, 4) and np.isnan(rpm[2, 3]) and rpm[1, 3] == 2003


def test_big_endian_and_broken_messages_take_the_generic_path() -> None:
    ts = _store(False)
    msgtype = "geometry_msgs/msg/PoseStamped"
    paths = CONVERTERS[msgtype].paths(field_paths(ts, msgtype))
    msgs = _samples(msgtype, ts.types, 6, False)
    raws = [bytes(ts.serialize_cdr(m, msgtype)) for m in msgs]
    raws[1] = bytes(ts.serialize_cdr(msgs[1], msgtype, little_endian=False))
    raws[2] = raws[2][:30]  # cut inside the frame_id / pose
    raws[3] = raws[3] + b"\x00" * 16  # trailing garbage: rosbags rejects the size
    d = decode(RawBatch.from_messages(raws, range(6)), ts, msgtype, paths)
    assert d.valid.tolist() == [True, True, False, False, True, True]
    assert d.fast == 3
    assert d.columns["pose.position.x"][1] == msgs[1].pose.position.x


def test_seq_length_change_is_exact() -> None:
    ts = _store(False)
    T = ts.types
    msgtype = "mav_msgs/msg/Actuators"
    msgs = [
        T[msgtype](_header(T, i, "b", False), np.zeros(0), np.arange(4 + (i == 2), dtype=float), np.zeros(0))
        for i in range(4)
    ]
    d = decode(_batch(ts, msgtype, msgs, False), ts, msgtype, ("angular_velocities",))
    assert d.valid.all()
    w = d.columns["angular_velocities"]
    assert w.shape == (4, 5) and np.isnan(w[0, 4]) and w[2, 4] == 4.0


def test_frame_names() -> None:
    assert is_ned("odom_ned") and is_ned("NED") and not is_ned("odom")
    assert is_frd("base_link_frd") and not is_frd("base_link") and not is_frd("imu_link")


def _cols(**kw):
    return {
        k: (
            Strings((v,), np.zeros(1, np.int64))
            if isinstance(v, str)
            else np.atleast_1d(np.asarray(v, float))
        )
        for k, v in kw.items()
    }


def test_odometry_twist_is_rotated_from_child_to_world() -> None:
    yaw = np.pi / 2
    q = rot.from_euler_zyx(yaw, 0.0, 0.0)
    qx = rot.to_xyzw(q)
    c = _cols(
        **{
            "header.stamp.sec": 1,
            "header.stamp.nanosec": 5,
            "header.frame_id": "odom",
            "child_frame_id": "base_link",
            "pose.pose.position.x": 1,
            "pose.pose.position.y": 2,
            "pose.pose.position.z": 3,
            "pose.pose.orientation.x": qx[0],
            "pose.pose.orientation.y": qx[1],
            "pose.pose.orientation.z": qx[2],
            "pose.pose.orientation.w": qx[3],
            "twist.twist.linear.x": 1.0,
            "twist.twist.linear.y": 0.0,
            "twist.twist.linear.z": 0.0,
            "twist.twist.angular.x": 0.1,
            "twist.twist.angular.y": 0.2,
            "twist.twist.angular.z": 0.3,
        }
    )
    e = CONVERTERS["nav_msgs/msg/Odometry"].extract(c, "/odom", "")
    assert np.allclose(e.fields["vel_w_m_s"], [[0.0, 1.0, 0.0]])  # forward, facing north
    assert np.allclose(e.fields["rate_b_rad_s"], [[0.1, 0.2, 0.3]])
    assert e.stamp_ns[0] == 1_000_000_005
    ned = dict(c, **_cols(**{"header.frame_id": "odom_ned", "child_frame_id": "base_link_frd"}))
    e2 = CONVERTERS["nav_msgs/msg/Odometry"].extract(ned, "/odom", "")
    assert np.allclose(e2.fields["pos_w_m"], [[2.0, 1.0, -3.0]])
    assert np.allclose(e2.fields["rate_b_rad_s"], [[0.1, -0.2, -0.3]])
    assert any("NED" in s for s in e2.conversions)


def test_px4_vehicle_odometry_ned_frd_to_enu_flu() -> None:
    q_ned_frd = rot.from_euler_zyx(0.0, 0.0, 0.0)  # level, facing north
    c = {
        "timestamp": np.array([10]),
        "timestamp_sample": np.array([9]),
        "pose_frame": np.array([1]),
        "position": np.array([[1.0, 2.0, -3.0]]),
        "q": q_ned_frd[None],
        "velocity_frame": np.array([1]),
        "velocity": np.array([[1.0, 0.0, 0.0]]),
        "angular_velocity": np.array([[0.1, 0.2, 0.3]]),
    }
    e = CONVERTERS["px4_msgs/msg/VehicleOdometry"].extract(c, "/fmu/out/vehicle_odometry", "")
    assert np.allclose(e.fields["pos_w_m"], [[2.0, 1.0, 3.0]])
    assert np.allclose(e.fields["vel_w_m_s"], [[0.0, 1.0, 0.0]])
    assert np.allclose(rot.rotate(e.fields["q_wb"], [1.0, 0, 0]), [[0.0, 1.0, 0.0]])  # nose north
    assert np.allclose(e.fields["rate_b_rad_s"], [[0.1, -0.2, -0.3]])
    assert e.stamp_ns[0] == 9000 and e.stamp_source == "px4 timestamp"


def test_actuators_rad_s_to_rpm_and_rpm_source() -> None:
    c = {
        "header.stamp.sec": np.array([1]),
        "header.stamp.nanosec": np.array([0]),
        "angular_velocities": np.array([[100.0, 200.0]]),
        "normalized": np.zeros((1, 0)),
    }
    e = CONVERTERS["mav_msgs/msg/Actuators"].extract(c, "/hummingbird/command/motor_speed", "")
    assert np.allclose(e.fields["rpm"], [[100 * 60 / (2 * np.pi), 200 * 60 / (2 * np.pi)]])
    assert e.attrs["rpm_source"] == "commanded" and "command_norm" not in e.fields
    assert (
        CONVERTERS["mav_msgs/msg/Actuators"].extract(c, "/hummingbird/motor_speed", "").attrs["rpm_source"]
        == "measured"
    )


def test_local_derivative_is_exact_for_quadratics_on_uneven_stamps() -> None:
    t = np.cumsum(RNG.uniform(0.005, 0.015, 300))
    x = np.stack([3 * t**2 - t + 1, -2 * t, np.full_like(t, 4.0)], 1)
    d = local_derivative(t, x)
    assert np.allclose(d, np.stack([6 * t - 1, np.full_like(t, -2.0), np.zeros_like(t)], 1), atol=1e-8)


def test_derive_motion_recovers_velocity_and_body_rates() -> None:
    t = np.arange(0, 2, 0.01) + RNG.uniform(-0.002, 0.002, 200)
    t.sort()
    w = np.array([0.3, -0.2, 0.5])
    q = rot.exp(t[:, None] * w)  # constant body rate
    q[::7] *= -1  # sign flips must not matter
    pos = np.stack([np.sin(t), np.cos(t), 0.1 * t], 1)
    vel, rate = derive_motion(t, pos, q)
    assert np.allclose(vel[3:-3], np.stack([np.cos(t), -np.sin(t), np.full_like(t, 0.1)], 1)[3:-3], atol=1e-4)
    assert np.allclose(rate, w, atol=1e-5)


def test_require_stream_lists_topics_and_types() -> None:
    meta = FlightMeta(
        name="bag",
        params={"topics": {"/imu": "sensor_msgs/msg/Imu", "/esc": "std_msgs/msg/Float32MultiArray"}},
    )
    f = Flight(meta, {"imu": Imu(np.arange(3.0), gyro_b_rad_s=np.zeros((3, 3)))})
    assert require_stream(f, "imu") is f.imu
    with pytest.raises(MissingDataError) as e:
        require_stream(f, "motors")
    msg = str(e.value)
    assert "/esc (std_msgs/msg/Float32MultiArray)" in msg and "/imu (sensor_msgs/msg/Imu)" in msg
    assert "mapping motors=TOPIC" in msg
    with pytest.raises(MissingDataError, match="imu.accel_b_m_s2"):
        require_stream(f, "imu", fields=("accel_b_m_s2",))


def test_typestore_stores_are_distinct() -> None:
    assert "seq" in dict(base_typestore("noetic").fielddefs["std_msgs/msg/Header"][1])
    assert "seq" not in dict(base_typestore("humble").fielddefs["std_msgs/msg/Header"][1])
    assert "mav_msgs/msg/Actuators" in base_typestore("foxy").fielddefs
    assert get_typestore(Stores.ROS2_HUMBLE).fielddefs.keys() <= base_typestore("humble").fielddefs.keys()
