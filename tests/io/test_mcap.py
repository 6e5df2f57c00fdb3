"""Plain MCAP: round trip against the simulator, recovery of truncated and corrupted files, real files."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_fixtures import assert_matches, small_flight

from qlog.errors import FormatError
from qlog.io import ImportOptions, detect, load
from qlog.io.ros import mcap as qmcap
from qlog.io.ros import mcap_records
from qlog.io.ros.msgs import base_typestore
from qlog.io.ros.writers import write_mcap


def test_mcap_equals_simulator_truth(tmp_path: Path) -> None:
    from qlog.sim import simulate
    truth = simulate("figure8", duration_s=5, seed=1).flight
    p = write_mcap(truth, tmp_path / "sim.mcap")
    assert qmcap.detect(p)
    f = load(p, format="mcap")
    assert f.meta.t0_ns == truth.meta.t0_ns
    assert_matches(f, truth)
    assert f.odometry.attrs["frame_id"] == "odom" and f.odometry.attrs["vel_derived"] is False
    rep = f.meta.report
    assert rep["status"] == "complete" and "zstd" in rep["layout"] and rep["lost_bytes"] == []


def _chunks(path: Path) -> list[tuple[int, int]]:
    """(start, end) of every top-level chunk record."""
    data = path.read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 6:
            out.append((pos, pos + 9 + length))
        if op == 0x0F:
            break
        pos += 9 + length
    return out


@pytest.mark.parametrize("frac", [0.35, 0.7, 0.999])
def test_truncated_mcap_recovers_every_complete_chunk(tmp_path: Path, frac: float) -> None:
    truth = small_flight(duration_s=6.0)
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14)
    chunks = _chunks(p)
    assert len(chunks) > 5
    data = p.read_bytes()
    cut = int(frac * chunks[-1][1])
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    f = load(tmp_path / "cut.mcap", format="mcap")
    rep = f.meta.report
    complete = [c for c in chunks if c[1] <= cut]
    assert rep["status"] == "truncated"
    assert rep["truncated_tail_bytes"] == cut - complete[-1][1] or rep["truncated_tail_bytes"] > 0
    assert any("mcap recover" in n for n in rep["notes"])
    n = len(f.imu)
    assert 0 < n <= len(truth.imu)
    assert np.array_equal(f.imu.gyro_b_rad_s, truth.imu.gyro_b_rad_s[:n])
    assert np.array_equal(np.round(f.imu.t_s * 1e9), np.round(truth.imu.t_s[:n] * 1e9))


def test_mcap_cut_exactly_after_a_record_has_no_tail_but_is_truncated(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14)
    end = _chunks(p)[-1][1]
    q = tmp_path / "cut.mcap"
    q.write_bytes(p.read_bytes()[:end])
    f = load(q, format="mcap")
    assert f.meta.report["status"] == "truncated" and f.meta.report["truncated_tail_bytes"] == 0
    assert_matches(f, truth)


def test_corrupted_chunk_is_skipped_and_its_messages_counted(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14, compression="none")
    chunks = _chunks(p)
    data = bytearray(p.read_bytes())
    s, e = chunks[2]
    mid = (s + e) // 2
    data[mid : mid + 8] = b"\xff" * 8  # payload damage: the chunk CRC no longer matches
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(data))
    f = load(q, format="mcap")
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["skipped_reasons"] == {"damaged chunk": 1}
    assert rep["lost_bytes"][0]["start"] == s and "CRC mismatch" in rep["lost_bytes"][0]["reason"]
    note = next(n for n in rep["notes"] if n.startswith(f"chunk at byte {s}"))
    lost = int(note.split(": ")[1].split(" ")[0])
    total = sum(len(x) for x in truth.streams.values())
    assert rep["records_read"] + lost == total
    assert 0 < len(f.imu) < len(truth.imu)


def test_damaged_record_frame_resyncs_on_the_next_chunk(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14)
    chunks = _chunks(p)
    data = bytearray(p.read_bytes())
    s, _ = chunks[3]
    data[s] = 0x00  # an impossible opcode where chunk 4 starts
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(data))
    f = load(q, format="mcap")
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"][0]["start"] == s
    assert rep["lost_bytes"][0]["end"] == chunks[4][0]
    assert len(f.imu) < len(truth.imu) and f.imu.t_s[-1] == truth.imu.t_s[-1]


def test_index_and_walk_locate_the_same_messages(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_mcap(truth, tmp_path / "f.mcap", compression="none")
    raw = p.read_bytes()
    s, e = _chunks(p)[0]
    body = raw[s + 9 : e]
    (clen,) = struct.unpack_from("<I", body, 28)
    records = np.frombuffer(body[40 + clen :], np.uint8)
    walked, others, broken = mcap_records.walk_records(records)
    assert broken is None and walked[0].size > 100
    assert {op for op, _, _ in others} <= {3, 4}
    index, pos = [], e  # the message index records right after the chunk
    while raw[pos] == 7:
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        cid, n = struct.unpack_from("<HI", raw, pos + 9)
        pairs = np.frombuffer(raw, "<u8", count=n // 8, offset=pos + 15).reshape(-1, 2).astype(np.int64)
        index.append((cid, pairs[:, 0], pairs[:, 1]))
        pos += 9 + length
    indexed = mcap_records.from_index(records, index, {cid: None for cid, _, _ in index})
    assert indexed is not None
    for a, b in zip(walked, indexed):
        assert np.array_equal(a, b)


def test_unchunked_and_ros1_encoded_mcap(tmp_path: Path) -> None:
    from mcap.writer import Writer

    truth = small_flight()
    ts1 = base_typestore("noetic")
    from qlog.io.ros.writers import messages
    p = tmp_path / "ros1.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start(profile="ros1")
        chans = {}
        for topic, mt, lt, msg in messages(truth, True):
            if topic not in chans:
                text = ts1.generate_msgdef(mt)[0].encode()
                sid = w.register_schema(mt.replace("/msg/", "/"), "ros1msg", text)
                chans[topic] = w.register_channel(topic, "ros1", sid)
            w.add_message(chans[topic], lt, bytes(ts1.serialize_ros1(msg, mt)), lt)
        w.finish()
    f = load(p, format="mcap")
    assert_matches(f, truth)
    assert "0 chunk(s)" in f.meta.report["layout"]


def test_zero_quaternions_are_dropped_and_counted(tmp_path: Path) -> None:
    from mcap.writer import Writer

    ts = base_typestore("humble")
    T = ts.types
    mt = "geometry_msgs/msg/PoseStamped"
    p = tmp_path / "mocap.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema(mt, "ros2msg", ts.generate_msgdef(mt, ros_version=2)[0].encode())
        cid = w.register_channel("/mocap/pose", "cdr", sid)
        for i in range(40):
            q = (0.0, 0.0, 0.0, 0.0) if i in (5, 6) else (0.0, 0.0, 0.0, 1.0)
            m = T[mt](
                T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](10, 10_000_000 * i), "mocap"),
                T["geometry_msgs/msg/Pose"](
                    T["geometry_msgs/msg/Point"](0.01 * i, 0.0, 1.0), T["geometry_msgs/msg/Quaternion"](*q)
                ),
            )
            w.add_message(cid, 10_000_000_000 + 10_000_000 * i, bytes(ts.serialize_cdr(m, mt)), 0)
        w.finish()
    f = load(p, format="mcap")
    assert len(f.odometry) == 38
    assert f.meta.report["skipped_reasons"] == {"odometry: non-finite or zero-quaternion sample": 2}
    assert np.allclose(f.odometry.vel_w_m_s, [1.0, 0.0, 0.0])


def test_not_mcap(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"\x89MCAP1\r\n" + bytes(64))
    assert not qmcap.detect(p)
    with pytest.raises(FormatError, match="magic"):
        qmcap.read(p, ImportOptions())


def _tail(path: Path) -> tuple[int, list[tuple[int, int, int]]]:
    """(position of the data end record, [(opcode, start, end)] of the records after it)."""
    data = path.read_bytes()
    pos = 8
    while data[pos] != 0x0F:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    end_at, out = pos, []
    pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    while pos < len(data) - 8:
        end = pos + 9 + struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((data[pos], pos, end))
        pos = end
    return end_at, out


def test_mcap_cut_inside_the_summary_is_truncated(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14)
    end_at, summary = _tail(p)
    assert [op for op, _, _ in summary][-1] == 2 and 11 in [op for op, _, _ in summary]
    data = p.read_bytes()
    for cut in (summary[0][2], summary[-1][2], len(data) - 3):  # after a summary record, the footer, in the magic
        q = tmp_path / "cut.mcap"
        q.write_bytes(data[:cut])
        f = load(q, format="mcap")
        rep = f.meta.report
        assert_matches(f, truth)
        assert rep["status"] == "truncated" and not rep["lost_bytes"] and rep["missing_bytes"], cut
    q.write_bytes(data[: end_at + 13])  # exactly after the data end record
    rep = load(q, format="mcap").meta.report
    assert rep["status"] == "truncated" and rep["missing_bytes"][0]["start"] == end_at + 13


def test_mcap_statistics_are_declarations(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14)
    _, summary = _tail(p)
    data = bytearray(p.read_bytes())
    (_, s, _) = next(r for r in summary if r[0] == 11)
    footer = next(r for r in summary if r[0] == 2)[1]
    (count,) = struct.unpack_from("<Q", data, s + 9)
    assert count == len(truth.imu) + len(truth.odometry) + len(truth.motors)
    struct.pack_into("<Q", data, s + 9, count + 1)
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(data))
    rep = load(q, format="mcap").meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"][0]["reason"] == "summary CRC mismatch"
    struct.pack_into("<I", data, footer + 9 + 16, 0)  # summary CRC 0: not available; now only the count lies
    q.write_bytes(bytes(data))
    rep = load(q, format="mcap").meta.report
    assert rep["status"] == "malformed" and len(rep["lost_bytes"]) == 1
    assert f"the statistics declare {count + 1} message(s)" in rep["lost_bytes"][0]["reason"]
    data[-1] ^= 0xFF  # the closing magic
    q.write_bytes(bytes(data))
    reasons = [x["reason"] for x in load(q, format="mcap").meta.report["lost_bytes"]]
    assert "the closing magic expected after the footer" in reasons


def test_mcap_damaged_chunk_count_mismatch_is_explained_not_doubled(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_mcap(truth, tmp_path / "f.mcap", chunk_size=1 << 14, compression="none")
    s, e = _chunks(p)[2]
    data = bytearray(p.read_bytes())
    data[(s + e) // 2] ^= 0xFF
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(data))
    rep = load(q, format="mcap").meta.report
    assert rep["status"] == "malformed" and len(rep["lost_bytes"]) == 1
    assert any("the statistics declare" in n and "explained by the damage" in n for n in rep["notes"])


def test_real_cubs2_mocap_mcap(real) -> None:
    p = real("mcap/cubs2_sportcub_fixedwing_qualisys_cub_stabilize_2025_11_13.mcap")
    assert detect(p) == "mcap"
    f = load(p)
    assert set(f.streams) == {"odometry"}
    o = f.odometry
    assert o.attrs["topic"] == "/cub1/pose" and o.attrs["frame_id"] == "qualisys"
    assert o.attrs["vel_derived"] and o.attrs["rate_derived"]
    assert len(o) == 19703 and abs(o.rate_hz - 99.6) < 0.2 and abs(o.duration_s - 198.0) < 0.1
    speed = np.linalg.norm(o.vel_w_m_s, axis=1)
    assert 1.0 < np.percentile(speed, 90) < 30.0  # a flying RC plane
    rep = f.meta.report
    assert rep["status"] == "complete" and rep["records_read"] == 21258 and "4 chunk(s)" in rep["layout"]
    assert f.meta.params["topics"]["/cub1/joy_serial_status"] == "std_msgs/msg/UInt16MultiArray"
    g = load(p, mapping={"motors": "/cub1/joy_serial_status:pwm"})
    u = g.motors.command_norm
    assert u.shape == (1555, 5) and 0.0 <= u.min() and u.max() <= 1.0 and np.ptp(u) > 0.3  # RC sticks moved
    assert g.meta.report["streams"]["motors"]["time_handling"] == "log time (message has no stamp)"


def test_real_rosbag2_mcap_storage_file_reads_as_plain_mcap(real) -> None:
    p = real("mcap/rosbag2_cdr_test_mcap/cdr_test_0.mcap")
    assert detect(p) == "mcap"
    from qlog.errors import MissingDataError
    with pytest.raises(MissingDataError, match="nothing to import") as e:
        load(p)
    assert "/test_topic (test_msgs/msg/BasicTypes)" in str(e.value) and "/array_topic" in str(e.value)
