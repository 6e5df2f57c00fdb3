"""tf trees (/tf, /tf_static) as odometry: the chain composed from the root to the vehicle's frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from qlog import rotations as rot
from qlog.cli import main
from qlog.errors import MissingDataError
from qlog.io import load
from qlog.io.ros.writers import odometry_message, tf_message, transform_stamped, write_messages

T0 = 1_700_000_000_000_000_000
NAME = {"rosbag1": "f.bag", "rosbag2": "b2", "rosbag2-mcap": "b2m", "mcap": "f.mcap"}


def _yaw(a) -> np.ndarray:
    a = np.atleast_1d(np.asarray(a, float))
    return rot.from_euler_zyx(a, np.zeros_like(a), np.zeros_like(a))


def _pitch(a) -> np.ndarray:
    a = np.atleast_1d(np.asarray(a, float))
    return rot.from_euler_zyx(np.zeros_like(a), a, np.zeros_like(a))


def base_in_odom(t):
    return np.stack([np.cos(t), np.sin(t), 1.0 + 0.1 * t], -1), _yaw(0.5 * t)


def odom_in_map(t):
    return np.stack([0.5 + 0.05 * t, -0.2 + 0 * t, 0 * t], -1), _yaw(0.3 + 0.01 * t)


IMU_IN_BASE = (np.array([0.1, 0.0, 0.05]), _pitch(0.2)[0])


def robot_tf(ros1: bool, legacy: bool = False, duration_s: float = 4.0, base_hz: float = 50.0,
             wheel_hz: float = 100.0) -> list:
    """map -> odom (10 Hz), odom -> base_link (50 Hz, a yawing circle), base_link -> wheel (rotation only,
    100 Hz, so the fastest), /tf_static base_link -> imu_link, log time 1-2 ms after the stamps."""
    out = []
    for t in np.arange(0.0, duration_s, 1.0 / base_hz):
        ns = T0 + round(t * 1e9)
        p, q = base_in_odom(t)
        mt, m = tf_message(ros1, [transform_stamped(ros1, ns, "odom", "base_link", p, q[0])], legacy)
        out.append(("/tf", mt, ns + 1_000_000, m))
    for t in np.arange(0.0, duration_s, 1.0 / wheel_hz):
        ns = T0 + round(t * 1e9)
        wheel = transform_stamped(ros1, ns, "base_link", "wheel_left", [0, 0.2, 0], _pitch(3 * t)[0])
        mt, m = tf_message(ros1, [wheel], legacy)
        out.append(("/tf", mt, ns + 1_500_000, m))
    for t in np.arange(0.0, duration_s, 0.1):
        ns = T0 + round(t * 1e9)
        p, q = odom_in_map(t)
        mt, m = tf_message(ros1, [transform_stamped(ros1, ns, "map", "odom", p, q[0])], legacy)
        out.append(("/tf", mt, ns + 2_000_000, m))
    mt, m = tf_message(ros1, [transform_stamped(ros1, T0, "base_link", "imu_link", *IMU_IN_BASE)])
    out.append(("/tf_static", mt, T0 - 1000, m))
    return sorted(out, key=lambda x: x[2])


def _write(tmp_path: Path, container: str, msgs: list) -> Path:
    return write_messages(tmp_path / NAME[container], container, msgs)


def _truth(t: np.ndarray, child: str = "base_link") -> tuple[np.ndarray, np.ndarray]:
    """Pose of ``child`` in map at t: map->odom interpolated exactly (it is linear in t, yaw linear too)."""
    p_mo, q_mo = odom_in_map(np.clip(t, 0.0, 3.9))          # held after its last stamp (3.9 s)
    p_ob, q_ob = base_in_odom(t)
    p, q = p_mo + rot.rotate(q_mo, p_ob), rot.multiply(q_mo, q_ob)
    if child == "imu_link":
        p, q = p + rot.rotate(q, IMU_IN_BASE[0]), rot.multiply(q, IMU_IN_BASE[1])
    return p, rot.normalize(q)


@pytest.mark.parametrize("container", ["rosbag1", "rosbag2", "rosbag2-mcap", "mcap"])
def test_tf_chain_is_composed_to_the_moving_most_published_frame(tmp_path: Path, container: str) -> None:
    ros1 = container == "rosbag1"
    f = load(_write(tmp_path, container, robot_tf(ros1, legacy=ros1)))
    o = f.odometry
    assert o.attrs["msgtype"] == ("tf/msg/tfMessage" if ros1 else "tf2_msgs/msg/TFMessage")
    assert o.attrs["topic"] == "/tf" and o.attrs["tf_chain"] == "map -> odom -> base_link"
    assert o.attrs["frame_id"] == "map" and o.attrs["child_frame_id"] == "base_link"
    assert len(o) == 200 and abs(o.rate_hz - 50.0) < 1e-6          # the stamps of odom -> base_link
    t = (f.meta.t0_ns - T0) * 1e-9 + o.t_s
    p, q = _truth(t)
    assert np.allclose(o.pos_w_m, p, atol=1e-9) and np.allclose(o.q_wb, q, atol=1e-9)
    assert np.all(o.q_wb[:, 0] >= 0)
    # velocity differentiated from the composed positions: d/dt of R(q_mo) p_ob plus the map drift
    h = 1e-6
    v = (_truth(t + h)[0] - _truth(t - h)[0]) / (2 * h)
    assert np.allclose(o.vel_w_m_s[5:-5], v[5:-5], atol=2e-3)
    assert np.allclose(o.rate_b_rad_s[5:-5], [0.0, 0.0, 0.51], atol=1e-3)  # yaw rates 0.5 + 0.01
    why = next(i.message for i in f.meta.issues if i.kind == "tf_child_frame")
    assert "base_link" in why and "moves" in why and "50.0 Hz" in why
    assert "wheel_left 100.0 Hz (fixed offset)" in why
    rep = f.meta.report
    assert any("map -> odom held at its first/last value for 4 of 200 poses" in n for n in rep["notes"])
    assert not any("/tf_static" in n for n in rep["notes"] if n.startswith("topics not imported"))
    assert any("odom (interpolated) -> base_link (sampled)" in c for c in rep["conversions"])


@pytest.mark.parametrize("container", ["rosbag1", "mcap"])
def test_tf_child_frame_from_the_mapping_uses_static_transforms(tmp_path: Path, container: str) -> None:
    ros1 = container == "rosbag1"
    p = _write(tmp_path, container, robot_tf(ros1))                  # tf2_msgs in ROS 1 too
    f = load(p, mapping={"odometry": "/tf:imu_link"})
    o = f.odometry
    assert o.attrs["tf_chain"] == "map -> odom -> base_link -> imu_link" and len(o) == 200
    pos, q = _truth((f.meta.t0_ns - T0) * 1e-9 + o.t_s, "imu_link")
    assert np.allclose(o.pos_w_m, pos, atol=1e-9) and np.allclose(o.q_wb, q, atol=1e-9)
    assert any("chosen with --map odometry=/tf:imu_link" in i.message for i in f.meta.issues)
    g = load(p, mapping={"odometry": "/tf:wheel_left"})
    assert g.odometry.attrs["child_frame_id"] == "wheel_left" and len(g.odometry) == 400
    with pytest.raises(MissingDataError, match="no transform to frame 'nope' on /tf; its child frames: "
                                               "base_link, imu_link, odom, wheel_left"):
        load(p, mapping={"odometry": "/tf:nope"})


def test_cli_map_chooses_the_tf_child_frame(tmp_path: Path) -> None:
    p = _write(tmp_path, "mcap", robot_tf(False))
    r = CliRunner().invoke(main, ["info", str(p), "--map", "odometry=/tf:imu_link", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    d = d[0] if isinstance(d, list) else d
    assert "imu_link" in json.dumps(d)
    assert "tf_child_frame" in json.dumps(d)


def test_ned_root_and_frd_child_are_converted(tmp_path: Path) -> None:
    out = []
    for i, t in enumerate(np.arange(0.0, 1.0, 0.01)):
        ns = T0 + round(t * 1e9)
        tr = transform_stamped(False, ns, "odom_ned", "base_link_frd", [1.0 + t, 2.0, -3.0], _yaw(0.2)[0])
        mt, m = tf_message(False, [tr])
        out.append(("/tf", mt, ns, m))
    f = load(write_messages(tmp_path / "ned.mcap", "mcap", out))
    o = f.odometry
    assert np.allclose(o.pos_w_m[0], [2.0, 1.0, 3.0])                  # NED -> ENU
    assert np.allclose(o.vel_w_m_s, [0.0, 1.0, 0.0], atol=1e-9)        # north is y in ENU
    q = rot.normalize(rot.multiply(rot.multiply(rot.Q_ENU_NED, _yaw(0.2)[0]), rot.Q_FRD_FLU))
    assert np.allclose(o.q_wb, q, atol=1e-12)
    assert any("world NED (odom_ned) -> ENU" in c for c in f.meta.report["conversions"])


def test_an_odometry_topic_is_preferred_to_tf(tmp_path: Path) -> None:
    msgs = robot_tf(False)
    for t in np.arange(0.0, 4.0, 0.05):
        ns = T0 + round(t * 1e9)
        msgs.append(("/odom", "nav_msgs/msg/Odometry", ns,
                     odometry_message(False, ns, "odom", "base_link", [t, 0, 0], [0, 0, 0, 1], [1, 0, 0],
                                      [0, 0, 0])))
    p = write_messages(tmp_path / "both.mcap", "mcap", sorted(msgs, key=lambda x: x[2]))
    f = load(p)
    assert f.odometry.attrs["topic"] == "/odom" and len(f.odometry) == 80
    assert any("tf topic(s) /tf not used" in n for n in f.meta.report["notes"])
    assert load(p, mapping={"odometry": "/tf"}).odometry.attrs["child_frame_id"] == "base_link"


def test_mocap_tree_with_propellers_and_one_transform_per_message_batch(tmp_path: Path) -> None:
    """world -> drone at 100 Hz moves; four propellers spin faster; a message carries several transforms."""
    out = []
    for t in np.arange(0.0, 2.0, 0.01):
        ns = T0 + round(t * 1e9)
        trs = [transform_stamped(False, ns, "world", "drone", [t, 0.0, 1.0], [1, 0, 0, 0])]
        trs += [transform_stamped(False, ns, "drone", f"prop{k}", [0.1, 0.1 * k, 0.0], _yaw(50 * t + k)[0])
                for k in range(4)]
        mt, m = tf_message(False, trs)
        out.append(("/tf", mt, ns, m))
    f = load(write_messages(tmp_path / "m.mcap", "mcap", out))
    o = f.odometry
    assert o.attrs["tf_chain"] == "world -> drone" and len(o) == 200
    assert np.allclose(o.vel_w_m_s, [1.0, 0.0, 0.0], atol=1e-9)


def test_damaged_tf_messages_are_counted_not_fatal(tmp_path: Path) -> None:
    p = _write(tmp_path, "rosbag2", robot_tf(False, duration_s=1.0))
    import sqlite3

    db = next(p.glob("*.db3"))
    with sqlite3.connect(db) as c:
        rows = c.execute("select id, data from messages order by id").fetchall()
        for rid, data in rows[5:8]:
            c.execute("update messages set data = ? where id = ?", (data[:9], rid))
    f = load(p)
    assert sum(f.meta.report["skipped_reasons"].values()) == 3
    assert "undecodable tf2_msgs/msg/TFMessage message" in f.meta.report["skipped_reasons"]
    assert len(f.odometry) >= 47


def _mixed_counts(ros1: bool) -> list:
    """One transform per message on one publisher, five per message on another, an empty message."""
    out = robot_tf(ros1, duration_s=1.0)
    for t in np.arange(0.0, 1.0, 0.02):
        ns = T0 + round(t * 1e9) + 500_000
        trs = [transform_stamped(ros1, ns, "base_link", f"joint{k}", [0.1 * k, 0, 0], _pitch(t + k)[0])
               for k in range(5)]
        mt, m = tf_message(ros1, trs)
        out.append(("/tf", mt, ns, m))
    mt, m = tf_message(ros1, [])
    out.append(("/tf", mt, T0 + 3, m))
    return sorted(out, key=lambda x: x[2])


@pytest.mark.parametrize("container", ["rosbag1", "mcap"])
def test_vectorised_tf_decoding_equals_rosbags_deserializer(tmp_path: Path, container: str) -> None:
    ros1 = container == "rosbag1"
    p = _write(tmp_path, container, _mixed_counts(ros1))
    for child in ("base_link", "joint3"):
        fast = load(p, mapping={"odometry": f"/tf:{child}"})
        slow = load(p, mapping={"odometry": f"/tf:{child}"}, fast_decode=False)
        assert not any("decoded one by one" in n for n in fast.meta.report["notes"])
        assert any("decoded one by one" in n for n in slow.meta.report["notes"])
        assert len(fast.odometry) == len(slow.odometry) == 50 and fast.meta.issues == slow.meta.issues
        for k, v in fast.odometry.arrays().items():
            assert np.array_equal(v, getattr(slow.odometry, k)), (child, k)


def test_damaged_tf_files_give_a_flight_or_one_line_error(tmp_path: Path) -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from mutations import corpus

    from qlog.errors import QlogError
    data = _write(tmp_path, "mcap", _mixed_counts(False)).read_bytes()
    outcomes = set()
    for m in corpus(data, per_kind=3):
        p = tmp_path / f"{m.name}.mcap"
        p.write_bytes(m.data)
        try:
            f = load(p, format="mcap")
        except QlogError as e:
            assert str(e) and "\n" not in str(e), m.name
            outcomes.add("error")
            continue
        assert f.meta.report["status"] in ("complete", "truncated", "malformed"), m.name
        if f.odometry is not None:
            assert np.all(np.isfinite(f.odometry.pos_w_m)) and np.all(np.diff(f.odometry.t_s) > 0)
        outcomes.add("flight")
    assert outcomes == {"error", "flight"}
