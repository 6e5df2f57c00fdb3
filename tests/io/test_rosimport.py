"""Behaviour shared by every ROS container: topic choice, mapping, time base, stamp damage, gaps."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_fixtures import FORMAT, WRITERS, assert_matches, small_flight, stamps_ns

from qlog.errors import MissingDataError, QlogError
from qlog.flight import Flight
from qlog.io import load
from qlog.require import require_stream

ALL = list(WRITERS)


@pytest.mark.parametrize("fmt", ALL)
def test_round_trip_every_container(tmp_path: Path, fmt: str) -> None:
    truth = small_flight()
    f = load(WRITERS[fmt](truth, tmp_path), format=FORMAT[fmt])
    assert_matches(f, truth)
    assert f.meta.report["records_kept"] == sum(len(s) for s in truth.streams.values())


def _two_imus(seed: int = 0) -> Flight:
    fast = small_flight(imu_hz=400.0, seed=seed)
    slow = small_flight(imu_hz=100.0, seed=seed + 1)
    return fast.with_streams(imu_2=slow.imu)


@pytest.mark.parametrize("fmt", ["rosbag1", "mcap"])
def test_highest_rate_topic_is_chosen_and_mapping_overrides(tmp_path: Path, fmt: str) -> None:
    truth = _two_imus()
    topics = {"imu": "/fast/imu", "imu_2": "/slow/imu"}
    p = WRITERS[fmt](truth, tmp_path, topics=topics)
    f = load(p, format=FORMAT[fmt])
    assert f.imu.attrs["topic"] == "/fast/imu" and len(f.imu) == len(truth.imu)
    note = next(n for n in f.meta.report["notes"] if n.startswith("imu: 2 candidate"))
    assert "/slow/imu 100.0 Hz" in note and "took /fast/imu (highest rate)" in note
    g = load(p, format=FORMAT[fmt], mapping={"imu": "/slow/imu"})
    assert g.imu.attrs["topic"] == "/slow/imu"
    assert np.array_equal(g.imu.gyro_b_rad_s, truth.streams["imu_2"].gyro_b_rad_s)
    with pytest.raises(MissingDataError, match="/fast/imu"):
        load(p, format=FORMAT[fmt], mapping={"imu": "/nope"})
    with pytest.raises(QlogError, match="not motors"):
        load(p, format=FORMAT[fmt], mapping={"motors": "/slow/imu"})
    with pytest.raises(QlogError, match="not a stream name"):
        load(p, format=FORMAT[fmt], mapping={"gyro": "/slow/imu"})


@pytest.mark.parametrize("fmt", ["rosbag2", "mcap"])
def test_header_stamp_preferred_log_time_when_unset(tmp_path: Path, fmt: str) -> None:
    truth = small_flight()
    lat = 3_000_000  # 3 ms transport latency in log time
    log = {k: stamps_ns(truth, k) + lat for k in ("imu", "odometry", "motors")}
    hdr = {"motors": np.zeros(len(truth.motors), np.int64)}  # a publisher that never sets stamps
    f = load(WRITERS[fmt](truth, tmp_path, header_ns=hdr, log_ns=log), format=FORMAT[fmt])
    rep = f.meta.report
    assert rep["streams"]["imu"]["time_handling"] == "header.stamp"
    assert rep["streams"]["motors"]["time_handling"] == "log time (header stamps not set)"
    assert "motors: log time" in rep["time_source"]
    assert f.meta.t0_ns == truth.meta.t0_ns
    assert np.allclose(f.imu.t_s, truth.imu.t_s, atol=1e-9)
    assert np.allclose(f.motors.t_s, truth.motors.t_s + lat * 1e-9, atol=1e-9)


@pytest.mark.parametrize("fmt", ALL)
def test_duplicated_and_out_of_order_stamps_are_counted(tmp_path: Path, fmt: str) -> None:
    truth = small_flight()
    h = stamps_ns(truth, "imu").copy()
    h[10] = h[9]  # duplicate
    h[20], h[21] = h[21], h[20]  # swapped pair
    f = load(
        WRITERS[fmt](truth, tmp_path, header_ns={"imu": h}, log_ns={"imu": stamps_ns(truth, "imu")}),
        format=FORMAT[fmt],
    )
    s = f.meta.report["streams"]["imu"]
    assert s["duplicates"] == 1 and s["out_of_order"] == 1
    assert len(f.imu) == len(truth.imu) - 1
    kinds = {i.kind for i in f.meta.issues if i.where == "imu"}
    assert {"duplicate_stamps", "out_of_order"} <= kinds
    assert np.array_equal(f.imu.gyro_b_rad_s[19], truth.imu.gyro_b_rad_s[21])  # sorted into place
    assert np.array_equal(f.imu.gyro_b_rad_s[20], truth.imu.gyro_b_rad_s[20])
    assert np.all(np.diff(f.imu.t_s) > 0)


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2"])
def test_clock_jump_falls_back_to_log_time(tmp_path: Path, fmt: str) -> None:
    truth = small_flight()
    h = stamps_ns(truth, "odometry").copy()
    h[100:] -= 30_000_000_000  # the header clock jumps back 30 s
    f = load(
        WRITERS[fmt](
            truth, tmp_path, header_ns={"odometry": h}, log_ns={"odometry": stamps_ns(truth, "odometry")}
        ),
        format=FORMAT[fmt],
    )
    rep = f.meta.report
    assert rep["streams"]["odometry"]["time_handling"].startswith("log time (1 clock jump")
    assert any(i.kind == "clock_jump" and i.where == "odometry" for i in f.meta.issues)
    assert np.allclose(f.odometry.t_s, truth.odometry.t_s, atol=1e-9)
    (tmp_path / "b").mkdir()
    both = load(
        WRITERS[fmt](truth, tmp_path / "b", header_ns={"odometry": h}, log_ns={"odometry": h}),
        format=FORMAT[fmt],
    )
    assert "log time jumps too" in both.meta.report["streams"]["odometry"]["time_handling"]
    assert both.meta.report["streams"]["odometry"]["out_of_order"] == 1
    assert len(both.odometry) == len(truth.odometry)  # kept and sorted, never dropped


@pytest.mark.parametrize("fmt", ["rosbag1", "mcap"])
def test_missing_stream_error_lists_topics(tmp_path: Path, fmt: str) -> None:
    truth = small_flight()
    only_imu = Flight(truth.meta, {"imu": truth.imu})
    f = load(WRITERS[fmt](only_imu, tmp_path), format=FORMAT[fmt])
    assert set(f.streams) == {"imu"}
    assert "motors" in f.meta.report["unavailable"]
    with pytest.raises(MissingDataError) as e:
        require_stream(f, "motors")
    assert "/imu (sensor_msgs/msg/Imu)" in str(e.value) and "mapping motors=TOPIC" in str(e.value)


def test_file_without_mappable_topics_is_an_error_listing_them(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    F = ts.types["std_msgs/msg/Float64"]
    p = tmp_path / "floats"
    with Writer(p, version=9) as w:
        c = w.add_connection("/throttle", "std_msgs/msg/Float64", typestore=ts)
        for i in range(10):
            w.write(c, 1_000_000 * (i + 1), ts.serialize_cdr(F(0.1 * i), "std_msgs/msg/Float64"))
    with pytest.raises(MissingDataError) as e:
        load(p, format="rosbag2")
    msg = str(e.value)
    assert msg.startswith(f"{p}: nothing to import: no topic has a message type qlog imports") and "\n" not in msg
    assert "1 topic(s) present: /throttle (std_msgs/msg/Float64)" in msg and "--map STREAM=TOPIC" in msg


def test_std_array_only_through_an_explicit_mapping(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    A = ts.types["std_msgs/msg/Float32MultiArray"]
    L = ts.types["std_msgs/msg/MultiArrayLayout"]
    p = tmp_path / "esc"
    w_rad_s = np.array([[500.0, 510.0, 520.0, 530.0]], np.float32) + np.arange(50, dtype=np.float32)[:, None]
    with Writer(p, version=9) as w:
        c = w.add_connection("/esc/speed", "std_msgs/msg/Float32MultiArray", typestore=ts)
        for i in range(50):
            w.write(
                c,
                10_000_000 * (i + 1),
                ts.serialize_cdr(A(L([], 0), w_rad_s[i]), "std_msgs/msg/Float32MultiArray"),
            )
    with pytest.raises(MissingDataError, match="/esc/speed"):  # arrays are never taken unmapped
        load(p, format="rosbag2")
    f = load(p, format="rosbag2", mapping={"motors": "/esc/speed:rad_s"})
    assert np.allclose(f.motors.rpm, w_rad_s * 60 / (2 * np.pi))
    assert f.meta.report["streams"]["motors"]["time_handling"] == "log time (message has no stamp)"
    g = load(p, format="rosbag2", mapping={"motors": "/esc/speed"})
    assert np.allclose(g.motors.rpm, w_rad_s) and g.motors.attrs["rpm_source"] == "measured"


def test_generic_path_gives_the_same_flight(tmp_path: Path) -> None:
    truth = small_flight()
    p = WRITERS["mcap"](truth, tmp_path)
    fast = load(p, format="mcap")
    slow = load(p, format="mcap", fast_decode=False)
    assert any("decoded one by one" in n for n in slow.meta.report["notes"])
    for name in fast.streams:
        for k, v in fast.streams[name].arrays().items():
            assert np.array_equal(v, getattr(slow.streams[name], k)), (name, k)


def test_px4_topics(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from qlog import rotations as rot
    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    T = ts.types
    p = tmp_path / "px4.mcap"
    n = 50
    t_us = 1_000_000 + 4000 * np.arange(n)
    q = rot.from_euler_zyx(np.full(n, 0.3), np.zeros(n), np.zeros(n)).astype(np.float32)
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        chans = {}
        for topic, mt in (
            ("/fmu/out/sensor_combined", "px4_msgs/msg/SensorCombined"),
            ("/fmu/out/vehicle_odometry", "px4_msgs/msg/VehicleOdometry"),
            ("/fmu/out/esc_status", "px4_msgs/msg/EscStatus"),
        ):
            sid = w.register_schema(mt, "ros2msg", ts.generate_msgdef(mt, ros_version=2)[0].encode())
            chans[mt] = w.register_channel(topic, "cdr", sid)
        rep = T["px4_msgs/msg/EscReport"]
        for i in range(n):
            log_ns = 5_000_000_000 + int(t_us[i]) * 1000 + 2_000_000  # PX4 boot + 5 s + 2 ms transport
            msgs = {
                "px4_msgs/msg/SensorCombined": T["px4_msgs/msg/SensorCombined"](
                    int(t_us[i]),
                    np.array([0.1, 0.2, 0.3], np.float32),
                    4000,
                    0,
                    np.array([0.0, 0.0, -9.81], np.float32),
                    4000,
                    0,
                    0,
                    1,
                    1,
                ),
                "px4_msgs/msg/VehicleOdometry": T["px4_msgs/msg/VehicleOdometry"](
                    int(t_us[i]),
                    int(t_us[i]),
                    1,
                    np.array([1.0, 2.0, -3.0], np.float32),
                    q[i],
                    1,
                    np.array([1.0, 0.0, 0.0], np.float32),
                    np.zeros(3, np.float32),
                    *(np.zeros(3, np.float32),) * 3,
                    0,
                    0,
                ),
                "px4_msgs/msg/EscStatus": T["px4_msgs/msg/EscStatus"](
                    int(t_us[i]),
                    i,
                    4,
                    0,
                    15,
                    15,
                    [rep(0, 0, 3000 + k, 0.0, 0.0, 0.0, k, 0, 0, 101 + k, 0, 0) for k in range(8)],
                ),
            }
            for mt, m in msgs.items():
                w.add_message(chans[mt], log_ns, bytes(ts.serialize_cdr(m, mt)), log_ns)
        w.finish()
    f = load(p, format="mcap")
    assert np.allclose(f.imu.gyro_b_rad_s, [0.1, -0.2, -0.3], atol=1e-6)
    assert np.allclose(f.imu.accel_b_m_s2, [0.0, 0.0, 9.81], atol=1e-5)
    assert np.allclose(f.odometry.pos_w_m, [2.0, 1.0, 3.0], atol=1e-6)
    assert np.allclose(f.odometry.vel_w_m_s, [0.0, 1.0, 0.0], atol=1e-6)
    assert f.motors.rpm.shape == (n, 4) and np.array_equal(f.motors.rpm[0], [3000, 3001, 3002, 3003])
    rep_ = f.meta.report
    assert rep_["streams"]["imu"]["time_handling"].startswith(
        "px4 timestamp + median offset to log time (5.002"
    )
    assert np.allclose(np.diff(f.imu.t_s), 0.004)
    assert any("FRD -> FLU" in c for c in rep_["conversions"])
