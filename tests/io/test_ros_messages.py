"""Messages that used to be dropped or fatal: PoseWithCovarianceStamped, unset orientations, nothing to
import, wild pose stamps."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_fixtures import small_flight, stamps_ns

from qlog import rotations as rot
from qlog.cli import main
from qlog.errors import MissingDataError
from qlog.io import load
from qlog.io.ros.derive import local_derivative
from qlog.io.ros.writers import (
    odometry_message,
    pose_with_covariance_stamped,
    typestore,
    write_mcap,
    write_messages,
)

T0 = 1_700_000_000_000_000_000
POSE_ONLY = {"pose": "/mocap/pose", "odometry": None, "imu": None, "motors": None}


def _circle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.stack([np.cos(t), np.sin(t), 1.0 + 0.1 * t], 1), rot.from_euler_zyx(0.5 * t, 0.1 * t, 0 * t)


@pytest.mark.parametrize("container", ["rosbag1", "mcap"])
def test_pose_with_covariance_stamped_is_a_pose(tmp_path: Path, container: str) -> None:
    ros1 = container == "rosbag1"
    t = np.arange(0.0, 2.0, 0.01)
    pos, q = _circle(t)
    msgs = []
    for i, ti in enumerate(t):
        ns = T0 + round(ti * 1e9)
        msgs.append(("/amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", ns,
                     pose_with_covariance_stamped(ros1, ns, "map", pos[i], q[i])))
        # rviz's "2D Pose Estimate" is a command even when published faster: never odometry
        for k in range(2):
            msgs.append(("/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped", ns + k,
                         pose_with_covariance_stamped(ros1, ns + k, "map", [0, 0, 0], [1, 0, 0, 0])))
    p = write_messages(tmp_path / ("f.bag" if ros1 else "f.mcap"), container, msgs)
    f = load(p)
    o = f.odometry
    assert o.attrs["topic"] == "/amcl_pose" and o.attrs["frame_id"] == "map" and len(o) == t.size
    assert np.allclose(o.pos_w_m, pos, atol=1e-12) and np.allclose(o.q_wb, q, atol=1e-12)
    assert o.attrs["vel_derived"] and np.allclose(o.vel_w_m_s[3:-3], np.stack(
        [-np.sin(t), np.cos(t), np.full_like(t, 0.1)], 1)[3:-3], atol=1e-4)
    assert any("/initialpose" in n and "command/setpoint" in n for n in f.meta.report["notes"])


def _odometry_bag(tmp_path: Path, moving: bool) -> tuple[Path, np.ndarray]:
    t = np.arange(0.0, 2.0, 0.02)
    pos = _circle(t)[0] if moving else np.zeros((t.size, 3))
    msgs = []
    for i, ti in enumerate(t):
        ns = T0 + round(ti * 1e9)
        msgs.append(("/odometry/filtered", "nav_msgs/msg/Odometry", ns,
                     odometry_message(True, ns, "odom", "base_link", pos[i], [0, 0, 0, 0], [1.0, 0, 0],
                                      [0, 0, 0.5])))
    return write_messages(tmp_path / f"rl_{moving}.bag", "rosbag1", msgs), t


def test_odometry_with_unset_orientation_keeps_position_velocity_and_rates(tmp_path: Path) -> None:
    p, t = _odometry_bag(tmp_path, moving=True)
    f = load(p)
    o = f.odometry
    assert len(o) == t.size and f.meta.report["records_skipped"] == 0   # nothing dropped
    assert o.q_wb is None
    assert np.allclose(o.pos_w_m, _circle(t)[0])
    assert o.attrs["vel_derived"] is True and o.attrs["rate_derived"] is False
    assert np.allclose(o.vel_w_m_s[3:-3], np.stack([-np.sin(t), np.cos(t), np.full_like(t, 0.1)], 1)[3:-3],
                       atol=1e-3)
    assert np.allclose(o.rate_b_rad_s, [0.0, 0.0, 0.5])              # twist.angular: body frame, kept
    issue = next(i for i in f.meta.issues if i.kind == "orientation_unavailable")
    assert issue.where == "odometry" and "zero in all 100 messages" in issue.message
    assert "velocity differentiated from the positions" in issue.message
    conv = f.meta.report["conversions"]
    assert not any("twist.linear" in c for c in conv) and any("of the positions" in c for c in conv)


def test_odometry_with_unset_orientation_and_position_has_no_world_velocity(tmp_path: Path) -> None:
    f = load(_odometry_bag(tmp_path, moving=False)[0])
    o = f.odometry
    assert len(o) == 100 and o.q_wb is None and o.vel_w_m_s is None
    assert np.all(o.pos_w_m == 0.0) and np.allclose(o.rate_b_rad_s, [0.0, 0.0, 0.5])
    issue = next(i for i in f.meta.issues if i.kind == "orientation_unavailable")
    assert "velocity unavailable" in issue.message and "child frame" in issue.message


def test_nothing_to_import_exits_1_with_the_topics_listed(tmp_path: Path) -> None:
    ts = typestore(False)
    F = ts.types["std_msgs/msg/Float64"]
    msgs = [(f"/t{k:02d}", "std_msgs/msg/Float64", 1_000_000 * (k + 1), F(float(k))) for k in range(40)]
    p = write_messages(tmp_path / "floats.mcap", "mcap", msgs)
    with pytest.raises(MissingDataError) as e:
        load(p)
    msg = str(e.value)
    assert "nothing to import" in msg and "40 topic(s) present: /t00 (std_msgs/msg/Float64)" in msg
    assert "/t29 (std_msgs/msg/Float64), ... and 10 more" in msg and "/t30" not in msg
    r = CliRunner().invoke(main, ["info", str(p)])
    assert r.exit_code == 1 and "nothing to import" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_local_derivative_never_fits_across_a_wild_stamp() -> None:
    t = np.arange(200) * 0.01
    x = np.stack([3 * t**2 - t, -2 * t, np.ones_like(t)], 1)
    t[-1] += 1e6                  # this input raised numpy.linalg.LinAlgError: Singular matrix
    d = local_derivative(t, x)
    assert np.all(np.isnan(d[-1]))                                     # alone in its run: undefined
    assert np.allclose(d[:-1], np.stack([6 * t - 1, -2 + 0 * t, 0 * t], 1)[:-1], atol=1e-8)
    t2 = np.arange(50) * 0.01
    t2[20] = t2[19] + 1e-12                                            # all but coincident stamps
    d2 = local_derivative(t2, np.stack([2 * t2, t2**2, 0 * t2], 1))
    assert np.all(np.isfinite(d2)) and np.allclose(d2[:, 0], 2.0)
    three = local_derivative(np.array([0.0, 1e-13, 1.0]), np.array([[0.0], [2e-13], [2.0]]))
    assert np.allclose(three, 2.0)                           # degenerate quadratic: the straight-line slope
    runs = local_derivative(np.array([0.0, 0.5, 1.0, 5e6, 5e6 + 0.5]), np.array([[0.0], [1], [2], [7], [8]]))
    assert np.allclose(runs, 2.0)                                      # a run of two: difference quotient
    with pytest.raises(ValueError, match="strictly increasing"):
        local_derivative(np.array([0.0, 1.0, 1.0]), np.zeros((3, 1)))


def _unchunked_pose_mcap(tmp_path: Path, n: int = 200) -> tuple[Path, bytes, list[int], np.ndarray]:
    ts = typestore(False)
    T = ts.types
    t = np.arange(n) * 0.01
    pos, q = _circle(t)
    msgs = []
    for i in range(n):
        ns = T0 + round(t[i] * 1e9)
        m = T["geometry_msgs/msg/PoseStamped"](
            T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                            nanosec=ns % 10**9),
                                     frame_id="world"),
            T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](*pos[i]),
                                        T["geometry_msgs/msg/Quaternion"](*rot.to_xyzw(q[i]))))
        msgs.append(("/mocap/pose", "geometry_msgs/msg/PoseStamped", ns, m))
    p = write_messages(tmp_path / "pose.mcap", "mcap", msgs, mcap_chunks=False)
    data = p.read_bytes()
    offs = [data.find(bytes(ts.serialize_cdr(m, mt))) for _, mt, _, m in msgs]
    assert min(offs) > 0 and len(set(offs)) == n
    return p, data, offs, t


def test_mcap_with_two_damaged_stamp_bytes_is_reported_not_fatal(tmp_path: Path) -> None:
    p, data, offs, t = _unchunked_pose_mcap(tmp_path)
    b = bytearray(data)
    b[offs[-1] + 4 + 2] ^= 0x10      # last pose: header.stamp.sec bit 20 -> about 12 days later
    b[offs[100] - 16 + 6] ^= 0x01    # pose 100: record log_time byte 6 -> 2.3 days later, then back
    p.write_bytes(bytes(b))
    f = load(p, format="mcap")
    o = f.odometry
    rep = f.meta.report
    kinds = {i.kind for i in f.meta.issues if i.where == "odometry"}
    assert {"clock_jump", "isolated_samples"} <= kinds      # both clocks jump: stamps kept and reported
    assert rep["skipped_reasons"] == {"odometry: isolated pose, velocity undefined": 1}
    assert len(o) == t.size - 1 and np.allclose(o.t_s, t[:-1], atol=1e-9)   # t0 = earliest kept stamp
    assert np.allclose(o.vel_w_m_s[3:-3], np.stack([-np.sin(t), np.cos(t), 0.1 + 0 * t], 1)[3:-4], atol=1e-4)
    assert np.all(np.isfinite(o.rate_b_rad_s))


def test_stamps_closer_than_float_resolution_after_a_wild_t0_are_duplicates(tmp_path: Path) -> None:
    truth = small_flight(imu_hz=100.0, odom_hz=100.0, duration_s=1.0)
    h = stamps_ns(truth, "imu").copy()
    h[0] -= 1_500_000_000 * 10**9            # both clocks 47 years back: t0 moves, t_s ~ 1.5e9 s
    h[49] = h[0] + (h[49] - h[0]) // 256 * 256   # a whole float64 step of ns that far from t0
    h[50] = h[49] + 1                            # 1 ns later: the same float64 t_s
    log = h.copy()
    log[50] = h[50] + 5_000_000
    p = write_mcap(truth, tmp_path / "w.mcap", topics={"motors": None, "odometry": None},
                   header_ns={"imu": h}, log_ns={"imu": log})
    f = load(p, format="mcap")
    s = f.meta.report["streams"]["imu"]
    assert s["duplicates"] == 1 and np.all(np.diff(f.imu.t_s) > 0) and len(f.imu) == len(truth.imu) - 1
    assert any(i.kind == "gap" and i.where == "imu" for i in f.meta.issues)    # the wild stamp is visible


@pytest.mark.parametrize(("at", "jump_s"), [(-1, 2_000_000), (0, -1_000_000)])
def test_pose_mcap_with_a_wild_stamp_in_both_clocks_loads(tmp_path: Path, at: int, jump_s: int) -> None:
    """These files raised numpy.linalg.LinAlgError: Singular matrix in local_derivative."""
    truth = small_flight(imu_hz=50.0, odom_hz=100.0, duration_s=2.0)
    h = stamps_ns(truth, "odometry").copy()
    h[at] += jump_s * 10**9
    topics = {"pose": "/pose", "odometry": None, "motors": None, "imu": None}
    f = load(write_mcap(truth, tmp_path / "w.mcap", topics=topics, header_ns={"pose": h}, log_ns={"pose": h}),
             format="mcap")
    o = f.odometry
    keep = np.ones(len(truth.odometry), bool)
    keep[at] = False
    assert np.array_equal(f.meta.t0_ns + np.round(o.t_s * 1e9).astype(np.int64), h[keep])
    assert any(i.kind == "isolated_samples" and i.where == "odometry" for i in f.meta.issues)
    assert np.allclose(o.pos_w_m, truth.odometry.pos_w_m[keep], atol=1e-12)
    assert np.allclose(o.vel_w_m_s[3:-3], truth.odometry.vel_w_m_s[keep][3:-3], atol=1e-3)
