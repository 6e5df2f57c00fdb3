"""qlog's ROS import vs a plain loop over rosbags' deserialize_cdr, on 1,000,000 sensor_msgs/Imu messages.

Writes the messages once into a temporary directory as a plain MCAP file (zstd chunks, written with the
mcap package's writer) and as a ROS 2 bag (sqlite3 storage, written with rosbags' writer), then for each:

* anchor: the container library's own message loop (mcap ``iter_messages`` / rosbags ``Reader.messages``)
  with ``typestore.deserialize_cdr`` per message, collecting stamps, gyro and accel into arrays;
* qlog: ``qlog.io.load(path)``, the whole import (container read, bulk decode, time sanitizing, report,
  SHA-256 of the source).

Asserts the values are identical, prints both times and the ratio, and qlog's peak traced memory
(tracemalloc, a separate run) against the output arrays and the file size.

    python benchmarks/bench_ros_decode.py [--n 1000000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import gc
import struct
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

IMU = "sensor_msgs/msg/Imu"
TOPIC = "/imu/data"
RATE_HZ = 1000.0
T0_NS = 1_700_000_000_000_000_000


def imu_messages(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(raw (n, size) uint8 CDR messages, stamps_ns, gyro (n, 3), accel (n, 3)) from a rosbags template."""
    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    sentinel = [1.0 + k / 64 for k in range(6)]
    msg = T[IMU](
        T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](7, 11), "imu_link"),
        T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
        np.zeros(9),
        vec(*sentinel[:3]),
        np.zeros(9),
        vec(*sentinel[3:]),
        np.zeros(9),
    )
    template = bytes(ts.serialize_cdr(msg, IMU))
    offs = [template.find(struct.pack("<d", v)) for v in sentinel]
    sec_at = template.find(struct.pack("<iI", 7, 11))
    rng = np.random.default_rng(seed)
    stamps = T0_NS + np.round(np.arange(n) * 1e9 / RATE_HZ + rng.normal(0, 2e4, n)).astype(np.int64)
    stamps = np.maximum.accumulate(stamps)
    gyro = rng.normal(0, 1.0, (n, 3))
    accel = rng.normal(0, 3.0, (n, 3)) + [0, 0, 9.81]
    raw = np.tile(np.frombuffer(template, np.uint8), (n, 1))
    raw[:, sec_at : sec_at + 4] = (stamps // 1_000_000_000).astype("<i4").view(np.uint8).reshape(n, 4)
    raw[:, sec_at + 4 : sec_at + 8] = (stamps % 1_000_000_000).astype("<u4").view(np.uint8).reshape(n, 4)
    for k, o in enumerate(offs):
        col = gyro[:, k] if k < 3 else accel[:, k - 3]
        raw[:, o : o + 8] = col.astype("<f8").view(np.uint8).reshape(n, 8)
    return raw, stamps, gyro, accel


def write_files(root: Path, n: int) -> tuple[Path, Path]:
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Bag2Writer

    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    raw, stamps, _, _ = imu_messages(n)
    mcap_path = root / "imu_1m.mcap"
    with open(mcap_path, "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="qlog benchmark")
        sid = w.register_schema(
            name=IMU, encoding="ros2msg", data=ts.generate_msgdef(IMU, ros_version=2)[0].encode()
        )
        cid = w.register_channel(topic=TOPIC, message_encoding="cdr", schema_id=sid)
        for i in range(n):
            t = int(stamps[i])
            w.add_message(cid, log_time=t, data=raw[i].tobytes(), publish_time=t)
        w.finish()
    bag_path = root / "imu_1m_bag"
    with Bag2Writer(bag_path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(TOPIC, IMU, typestore=ts)
        for i in range(n):
            w.write(conn, int(stamps[i]), raw[i].tobytes())
    return mcap_path, bag_path


def anchor_mcap(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from mcap.reader import make_reader

    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    stamps, gyro, accel = [], [], []
    with open(path, "rb") as f:
        for _, _, m in make_reader(f).iter_messages():
            msg = ts.deserialize_cdr(m.data, IMU)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            g, a = msg.angular_velocity, msg.linear_acceleration
            gyro.append((g.x, g.y, g.z))
            accel.append((a.x, a.y, a.z))
    return np.array(stamps, np.int64), np.array(gyro), np.array(accel)


def anchor_rosbag2(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from rosbags.rosbag2 import Reader

    from qlog.io.ros.msgs import base_typestore
    ts = base_typestore("humble")
    stamps, gyro, accel = [], [], []
    with Reader(path) as r:
        for _, _, raw in r.messages():
            msg = ts.deserialize_cdr(raw, IMU)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            g, a = msg.angular_velocity, msg.linear_acceleration
            gyro.append((g.x, g.y, g.z))
            accel.append((a.x, a.y, a.z))
    return np.array(stamps, np.int64), np.array(gyro), np.array(accel)


def run_qlog(path: Path):
    import qlog.io

    return qlog.io.load(path, format="mcap" if path.suffix == ".mcap" else "rosbag2")


def peak_memory(path: Path) -> int:
    gc.collect()
    tracemalloc.start()
    flight = run_qlog(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    del flight
    return peak


def size_of(path: Path) -> int:
    return (
        sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        if path.is_dir()
        else path.stat().st_size
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--keep", type=Path, default=None, help="write the files here (and reuse them)")
    args = ap.parse_args()
    tmp = None
    root = args.keep
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="qlog_bench_")
        root = Path(tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    mcap_path, bag_path = root / "imu_1m.mcap", root / "imu_1m_bag"
    if not (mcap_path.exists() and bag_path.exists()):
        t = time.perf_counter()
        mcap_path, bag_path = write_files(root, args.n)
        print(
            f"wrote {args.n:,} sensor_msgs/Imu messages twice in {time.perf_counter() - t:.1f} s "
            f"(mcap {size_of(mcap_path) / 1e6:.0f} MB, rosbag2 sqlite3 {size_of(bag_path) / 1e6:.0f} MB)"
        )
    cols = (("anchor s", 10), ("qlog s", 10), ("ratio", 8), ("qlog peak MB", 14), ("output MB", 11),
            ("file MB", 9))
    print(f"{'container':<18}" + "".join(f"{name:>{w}}" for name, w in cols))
    for label, path, anchor in (
        ("mcap (zstd)", mcap_path, anchor_mcap),
        ("rosbag2 sqlite3", bag_path, anchor_rosbag2),
    ):
        gc.collect()
        t = time.perf_counter()
        a_st, a_g, a_a = anchor(path)
        t_anchor = time.perf_counter() - t
        gc.collect()
        t = time.perf_counter()
        flight = run_qlog(path)
        t_qlog = time.perf_counter() - t
        imu = flight.imu
        t0 = flight.meta.t0_ns
        assert len(imu) == a_st.size, (len(imu), a_st.size)
        assert np.array_equal(imu.t_s, (a_st - t0).astype(np.float64) * 1e-9)
        assert np.array_equal(imu.gyro_b_rad_s, a_g) and np.array_equal(imu.accel_b_m_s2, a_a)
        out_mb = (imu.t_s.nbytes + imu.gyro_b_rad_s.nbytes + imu.accel_b_m_s2.nbytes) / 1e6
        del flight, a_st, a_g, a_a
        peak = peak_memory(path) / 1e6
        ratio = t_anchor / t_qlog
        print(
            f"{label:<18}{t_anchor:>10.2f}{t_qlog:>10.2f}{ratio:>7.1f}x{peak:>14.0f}{out_mb:>11.0f}"
            f"{size_of(path) / 1e6:>9.0f}"
        )
    print("values identical: stamps, gyro and accel of every message (np.array_equal)")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
