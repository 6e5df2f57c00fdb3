"""ROS 1 bags and ROS 2 bags (sqlite3, mcap storage): round trips, recovery of damaged bags, real bags."""

from __future__ import annotations

import shutil
import sqlite3
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_fixtures import assert_matches, small_flight

from qlog.errors import FormatError, MissingDataError, QlogError
from qlog.io import ImportOptions, detect, load
from qlog.io.ros import rosbag1 as rosbag
from qlog.io.ros import rosbag2
from qlog.io.ros.writers import write_rosbag1, write_rosbag2


@pytest.fixture(scope="module")
def sim():
    from qlog.sim import simulate
    return simulate("figure8", duration_s=5, seed=1)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_equals_simulator_truth(sim, tmp_path: Path, storage: str) -> None:
    truth = sim.flight
    p = write_rosbag2(truth, tmp_path / "bag", storage=storage)
    assert rosbag2.detect(p) and not rosbag.detect(p)
    f = load(p, format="rosbag2")
    assert f.meta.t0_ns == truth.meta.t0_ns
    assert_matches(f, truth)
    assert f.imu.attrs["frame_id"] == "imu_link" and f.odometry.attrs["child_frame_id"] == "base_link"
    assert f.motors.attrs["rpm_source"] == "commanded"
    assert f.odometry.attrs["vel_derived"] is False
    rep = f.meta.report
    assert rep["status"] == "complete" and rep["format"] == "rosbag2"
    assert rep["time_source"] == "imu: header.stamp; odometry: header.stamp; motors: header.stamp"
    assert f.meta.params["topics"]["/imu"] == "sensor_msgs/msg/Imu"
    assert abs(f.imu.rate_hz - 2000.0) < 1e-6 and abs(f.odometry.rate_hz - 100.0) < 1e-6


def test_rosbag1_equals_simulator_truth(sim, tmp_path: Path) -> None:
    truth = sim.flight
    p = write_rosbag1(truth, tmp_path / "f.bag", compression="lz4")
    assert rosbag.detect(p)
    f = load(p, format="rosbag1")
    assert_matches(f, truth)
    rep = f.meta.report
    assert rep["status"] == "complete" and "indexed" in rep["layout"] and "lz4" in rep["layout"]
    assert rep["records_read"] == sum(
        len(s) for k, s in truth.streams.items() if k in ("imu", "odometry", "motors")
    )


def test_rosbag1_mocap_pose_gives_derived_velocity(tmp_path: Path) -> None:
    truth = small_flight(odom_hz=120.0, duration_s=3.0)
    p = write_rosbag1(truth, tmp_path / "m.bag", topics={"odometry": None, "pose": "/vicon/quad/pose"})
    f = load(p, format="rosbag1")
    o = f.odometry
    assert o.attrs["topic"] == "/vicon/quad/pose" and o.attrs["vel_derived"] and o.attrs["rate_derived"]
    assert np.allclose(o.pos_w_m, truth.odometry.pos_w_m)
    inner = slice(5, -5)
    assert np.allclose(o.vel_w_m_s[inner], truth.odometry.vel_w_m_s[inner], atol=2e-4)
    expected_rate = _body_rates(truth.odometry.t_s, truth.odometry.q_wb)
    assert np.allclose(o.rate_b_rad_s[inner], expected_rate[inner], atol=1e-3)


def _body_rates(t, q):
    from qlog import rotations as rot
    dq = rot.multiply(rot.conjugate(q[:-1]), q[1:])
    w = rot.log(dq) / np.diff(t)[:, None]
    mid = 0.5 * (w[1:] + w[:-1])
    return np.concatenate([w[:1], mid, w[-1:]])


def _cut_index(path: Path) -> int:
    """Where a rosbags-written bag's index section (connections + chunk infos) starts."""
    with open(path, "rb") as f:
        f.seek(len(rosbag.MAGIC))
        (hlen,) = struct.unpack("<I", f.read(4))
        header = f.read(hlen)
    i = header.index(b"index_pos=") + len(b"index_pos=")
    return struct.unpack("<Q", header[i : i + 8])[0]


def test_rosbag1_without_index_is_recovered_by_scanning(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag1(truth, tmp_path / "f.bag")
    data = p.read_bytes()
    cut = tmp_path / "killed.bag"
    cut.write_bytes(data[: _cut_index(p)])  # recording killed: no index, header still says where
    f = load(cut, format="rosbag1")
    assert_matches(f, truth)
    rep = f.meta.report
    assert "scanned without index" in rep["layout"]
    assert any("rosbag reindex" in n for n in rep["notes"])
    zero = bytearray(data)  # an unindexed bag: index_pos 0 in the bag header
    i = data.index(b"index_pos=") + len(b"index_pos=")
    zero[i : i + 8] = bytes(8)
    z = tmp_path / "zero.bag"
    z.write_bytes(bytes(zero[: _cut_index(p)]))
    assert_matches(load(z, format="rosbag1"), truth)


def test_rosbag1_truncated_inside_a_chunk_keeps_the_complete_chunks(tmp_path: Path) -> None:
    truth = small_flight(duration_s=6.0)
    p = write_rosbag1(truth, tmp_path / "f.bag", chunk_size=1 << 16)
    data = p.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(0.6 * len(data))])
    f = load(cut, format="rosbag1")
    rep = f.meta.report
    assert rep["status"] == "truncated" and rep["truncated_tail_bytes"] > 0
    n = len(f.imu)
    assert 0 < n < len(truth.imu)
    assert np.array_equal(f.imu.gyro_b_rad_s, truth.imu.gyro_b_rad_s[:n])
    assert any(i.kind == "truncated" for i in f.meta.issues)


def test_rosbag1_corrupted_chunk_is_skipped_with_a_report(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_rosbag1(truth, tmp_path / "f.bag", compression="bz2", chunk_size=1 << 16)
    data = bytearray(p.read_bytes())
    starts = [m for m in range(len(data)) if data.startswith(b"BZh9", m)]
    assert len(starts) >= 3
    mid = starts[1] + 200
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    f = load(bad, format="rosbag1")
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["skipped_reasons"].get("damaged chunk") == 1
    assert len(rep["lost_bytes"]) == 1 and "decompression failed" in rep["lost_bytes"][0]["reason"]
    assert 0 < len(f.imu) < len(truth.imu)
    kept = np.isin(np.round(truth.imu.t_s * 1e9), np.round(f.imu.t_s * 1e9))
    assert kept[0] and kept[-1] and not kept.all()


def test_rosbag1_garbage_is_a_format_error(tmp_path: Path) -> None:
    p = tmp_path / "x.bag"
    p.write_bytes(b"#ROSBAG V1.2\n" + bytes(100))
    assert not rosbag.detect(p)
    with pytest.raises(FormatError):
        rosbag.read(p, ImportOptions())


def test_rosbag2_bare_db3_and_missing_storage(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag")
    db = next(p.glob("*.db3"))
    assert rosbag2.detect(db)
    assert_matches(load(db, format="rosbag2"), truth)
    db.unlink()
    with pytest.raises(FormatError, match="missing"):
        load(p, format="rosbag2")


def test_rosbag2_with_message_compression_reads_through_rosbags(tmp_path: Path) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

    from qlog.io.ros.msgs import base_typestore
    from qlog.io.ros.writers import messages
    truth = small_flight()
    ts = base_typestore("humble")
    p = tmp_path / "zbag"
    w = Writer(p, version=9)
    w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    conns = {}
    with w:
        for topic, msgtype, lt, msg in messages(truth, False):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], lt, ts.serialize_cdr(msg, msgtype))
    f = load(p, format="rosbag2")
    assert_matches(f, truth)
    assert "message compression" in f.meta.report["layout"]


def test_rosbag2_unreadable_database_is_a_format_error(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag")
    db = next(p.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:100] + bytes(5000))
    with pytest.raises(QlogError):
        load(p, format="rosbag2")


def test_rosbag2_without_definitions_uses_the_distro_store(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag", topics={"motors": None})
    db = next(p.glob("*.db3"))
    con = sqlite3.connect(db)
    con.execute("DELETE FROM message_definitions")
    con.commit()
    con.close()
    f = load(p, format="rosbag2")
    assert_matches(f, truth, names=("imu", "odometry"))


def _records(data: bytes, pos: int) -> list[tuple[int, int, int, int]]:
    """(start, op, data start, end) of every record of a ROS 1 bag from ``pos`` on."""
    out = []
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4 : pos + 4 + hlen]
        op = header[header.index(b"op=") + 3]
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        body = pos + 8 + hlen
        out.append((pos, op, body, body + dlen))
        pos = body + dlen
    return out


def test_rosbag1_cut_to_4_kb_is_truncated_with_what_the_header_declares(tmp_path: Path) -> None:
    p = write_rosbag1(small_flight(duration_s=3.0), tmp_path / "f.bag", chunk_size=1 << 18)
    data = p.read_bytes()
    chunks = sum(1 for r in _records(data, len(rosbag.MAGIC)) if r[1] == 5)
    assert chunks >= 2 and load(p, format="rosbag1").meta.report["layout"].startswith(
        f"rosbag v2.0, indexed, {chunks} chunk(s)")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:4096])  # inside the bag header's padding: not one message survives
    with pytest.raises(MissingDataError) as e:
        load(cut, format="rosbag1")
    msg = str(e.value)
    assert "\n" not in msg and "nothing to import" in msg
    assert "bytes from 4096 declared but missing" in msg and f"declares {chunks} chunk(s)" in msg
    header_end = _records(data, len(rosbag.MAGIC))[0][3]
    cut.write_bytes(data[:header_end])  # the whole bag header, nothing else
    with pytest.raises(MissingDataError) as e:
        load(cut, format="rosbag1")
    msg = str(e.value)
    assert f"bytes from {header_end} declared but missing" in msg and f"byte {_cut_index(p)}" in msg


def test_rosbag1_cut_inside_the_index_keeps_every_message_but_is_truncated(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag1(truth, tmp_path / "f.bag", chunk_size=1 << 14)
    data = p.read_bytes()
    infos = [r for r in _records(data, _cut_index(p)) if r[1] == 6]
    assert len(infos) > 3
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: infos[-1][0]])  # the last chunk info record is gone
    f = load(cut, format="rosbag1")
    rep = f.meta.report
    assert_matches(f, truth)
    assert rep["status"] == "truncated" and "indexed" in rep["layout"] and not rep["lost_bytes"]
    assert "chunk info records" in rep["missing_bytes"][0]["reason"]


def test_rosbag1_chunk_info_count_not_met_is_malformed_at_that_chunk(tmp_path: Path) -> None:
    p = write_rosbag1(small_flight(), tmp_path / "f.bag", chunk_size=1 << 14)
    data = bytearray(p.read_bytes())
    start, _, body, _ = [r for r in _records(bytes(data), _cut_index(p)) if r[1] == 6][1]
    (chunk_pos,) = struct.unpack_from("<Q", data, data.index(b"chunk_pos=", start) + len(b"chunk_pos="))
    (count,) = struct.unpack_from("<I", data, body + 4)
    struct.pack_into("<I", data, body + 4, count + 1)  # the second chunk's first connection: one more
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    rep = load(bad, format="rosbag1").meta.report
    assert rep["status"] == "malformed" and rep["records_read"] == load(p).meta.report["records_read"]
    (lost,) = rep["lost_bytes"]
    assert lost["start"] == chunk_pos and "chunk info declares" in lost["reason"]


def test_rosbag1_index_pos_pointing_into_the_data_is_header_damage(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag1(truth, tmp_path / "f.bag", chunk_size=1 << 14)
    data = bytearray(p.read_bytes())
    i = data.index(b"index_pos=") + len(b"index_pos=")
    struct.pack_into("<Q", data, i, 30_000)  # inside the first chunk's data
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    f = load(bad, format="rosbag1")
    assert_matches(f, truth)
    rep = f.meta.report
    assert rep["status"] == "malformed" and not rep["missing_bytes"] and "scanned without index" in rep["layout"]
    (lost,) = rep["lost_bytes"]
    assert lost["start"] == len(rosbag.MAGIC) and "points at no index record" in lost["reason"]


def test_rosbag1_damaged_lz4_chunk_keeps_every_other_chunk(tmp_path: Path) -> None:
    truth = small_flight(duration_s=3.0)
    p = write_rosbag1(truth, tmp_path / "f.bag", compression="lz4", chunk_size=1 << 14)
    data = bytearray(p.read_bytes())
    chunks = [r for r in _records(bytes(data), len(rosbag.MAGIC)) if r[1] == 5]
    assert len(chunks) >= 4
    s, _, body, e = chunks[2]
    data[body : body + 16] = b"\xff" * 16  # the lz4 frame header of chunk 3
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    f = load(bad, format="rosbag1")
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["skipped_reasons"] == {"damaged chunk": 1}
    assert [(x["start"], x["end"]) for x in rep["lost_bytes"]] == [(s, e)]
    kept = np.isin(np.round(truth.imu.t_s * 1e9), np.round(f.imu.t_s * 1e9))
    assert kept[0] and kept[-1] and 0 < np.count_nonzero(~kept) < len(truth.imu) // 3


def _db(bag: Path) -> Path:
    return next(bag.glob("*.db3"))


def test_rosbag2_cut_db3_keeps_the_readable_rows_and_reports_the_missing_pages(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_rosbag2(truth, tmp_path / "bag")
    db = _db(p)
    data = db.read_bytes()
    cut = len(data) // 2 + 123
    db.write_bytes(data[:cut])
    f = load(p, format="rosbag2")
    rep = f.meta.report
    assert rep["status"] == "truncated" and not rep["lost_bytes"]
    (gone,) = rep["missing_bytes"]
    assert (gone["start"], gone["end"]) == (cut, len(data)) and "sqlite header declares" in gone["reason"]
    kept = np.isin(np.round(truth.imu.t_s * 1e9), np.round(f.imu.t_s * 1e9))
    assert kept[:10].all() and len(truth.imu) // 4 < kept.sum() < len(truth.imu)  # the pages that are there
    assert np.array_equal(f.imu.gyro_b_rad_s, truth.imu.gyro_b_rad_s[kept])
    assert any("unreadable" in x for x in rep["notes"])


@pytest.mark.parametrize("share", [0.1, 0.5, 0.9])
def test_a_bare_cut_db3_is_detected_and_read_as_far_as_it_goes(tmp_path: Path, share: float) -> None:
    truth = small_flight(duration_s=4.0)
    data = _db(write_rosbag2(truth, tmp_path / "bag")).read_bytes()
    cut = tmp_path / "cut.db3"
    cut.write_bytes(data[: int(len(data) * share)])
    assert detect(cut) == "rosbag2"  # sqlite refuses to query it; its schema page still names the tables
    f = load(cut)
    assert f.meta.report["status"] == "truncated" and 0 < len(f.imu) < len(truth.imu)


def test_rosbag2_damaged_page_inside_the_db3_is_skipped(tmp_path: Path) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_rosbag2(truth, tmp_path / "bag")
    db = _db(p)
    data = bytearray(db.read_bytes())
    page = int.from_bytes(data[16:18], "big")
    mid = (len(data) // page // 2) * page
    data[mid : mid + page] = bytes(page)
    db.write_bytes(bytes(data))
    f = load(p, format="rosbag2")
    rep = f.meta.report
    assert rep["status"] == "malformed" and not rep["missing_bytes"]
    kept = np.isin(np.round(truth.imu.t_s * 1e9), np.round(f.imu.t_s * 1e9))
    assert kept[0] and kept[-1] and 0 < np.count_nonzero(~kept) < len(truth.imu) // 4


def test_rosbag2_unreadable_metadata_reads_the_storage_without_it(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag")
    meta = p / "metadata.yaml"
    meta.write_bytes(meta.read_bytes()[:40] + b"\x00\xff: [" + meta.read_bytes()[40:])
    f = load(p, format="rosbag2")
    assert_matches(f, truth)
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"][0]["reason"].startswith("metadata.yaml: ")
    meta.unlink()  # never written: the recording was not closed
    f = load(p, format="rosbag2")
    assert_matches(f, truth)
    assert f.meta.report["status"] == "truncated" and any("no metadata.yaml" in x for x in f.meta.report["notes"])


def test_rosbag2_metadata_counts_are_declarations(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag")
    meta = p / "metadata.yaml"
    text = meta.read_text()
    k, n = len(truth.odometry), len(truth.imu) + len(truth.odometry) + len(truth.motors)
    assert text.count(f"message_count: {k}") == 1 and text.count(f"message_count: {n}") == 2  # /odom; total, file
    meta.write_text(text.replace(f"message_count: {k}", f"message_count: {k + 10}"))
    rep = load(p, format="rosbag2").meta.report
    assert rep["status"] == "malformed" and "topics' counts sum to" in rep["lost_bytes"][0]["reason"]
    meta.write_text(text.replace(f"message_count: {k}", f"message_count: {k + 10}").replace(
        f"message_count: {n}", f"message_count: {n + 10}"))   # consistent in itself, not met by the storage
    rep = load(p, format="rosbag2").meta.report
    assert rep["status"] == "malformed" and not rep["lost_bytes"]
    assert any(f"/odom: {k + 10} declared, {k} read" in x for x in rep["notes"])
    meta.write_text(text.replace("version: 9", "version: 4"))
    rep = load(p, format="rosbag2").meta.report
    assert rep["status"] == "complete"  # the keys of later versions are allowed
    meta.write_text(text.replace("  ros_distro: rosbags\n", ""))
    rep = load(p, format="rosbag2").meta.report
    assert rep["status"] == "malformed" and "keys missing for version 9: ros_distro" in rep["lost_bytes"][0][
        "reason"]


def test_rosbag2_absent_split_file_is_truncated(tmp_path: Path) -> None:
    truth = small_flight()
    p = write_rosbag2(truth, tmp_path / "bag")
    meta = p / "metadata.yaml"
    db = _db(p).name
    meta.write_text(meta.read_text().replace(f"relative_file_paths:\n  - {db}\n",
                                             f"relative_file_paths:\n  - {db}\n  - bag_1.db3\n"))
    f = load(p, format="rosbag2")
    assert_matches(f, truth)
    rep = f.meta.report
    assert rep["status"] == "malformed"  # and the files list no longer matches relative_file_paths
    assert any(m["reason"].startswith("bag_1.db3: listed in metadata.yaml") for m in rep["missing_bytes"])


@pytest.mark.parametrize("mode", ["message", "file"])
def test_rosbag2_zstd_compressed_bags_are_read_and_recovered(tmp_path: Path, mode: str) -> None:
    truth = small_flight(duration_s=4.0)
    p = write_rosbag2(truth, tmp_path / "bag", compression=mode)
    f = load(p, format="rosbag2")
    assert_matches(f, truth)
    assert f"zstd {mode} compression" in f.meta.report["layout"] and f.meta.report["status"] == "complete"
    storage = next(x for x in p.iterdir() if x.name != "metadata.yaml")
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) * 3 // 4])
    try:
        f = load(p, format="rosbag2")
    except QlogError as e:  # a file-compressed stream this small is one zstd block: nothing decompresses
        assert mode == "file" and "\n" not in str(e)
        return
    rep = f.meta.report
    assert rep["status"] in ("truncated", "malformed") and 0 < len(f.imu) < len(truth.imu)
    assert np.all(np.isin(np.round(f.imu.t_s * 1e9), np.round(truth.imu.t_s * 1e9)))


# real bags ------------------------------------------------------------------------------------


def test_real_jay_rosbag1(real) -> None:
    p = real("rosbag1/asl_jay_mavros_imu_attsetpoint_2017-04-10-10-09-32.bag")
    assert detect(p) == "rosbag1"
    f = load(p)
    assert set(f.streams) == {"imu"}
    imu = f.imu
    assert len(imu) == 4982 and abs(imu.duration_s - 49.5) < 0.05
    assert abs((len(imu) - 1) / imu.duration_s - 100.6) < 0.5  # 100 Hz (jittery header stamps)
    assert imu.attrs["topic"] == "/jay/mavros/imu/data" and imu.attrs["frame_id"] == "fcu"
    assert 0.5 < float(np.std(imu.gyro_b_rad_s)) < 1.2  # aggressive excitation
    assert abs(float(np.median(imu.accel_b_m_s2[:, 2])) - 9.8) < 1.0  # FLU: +g at rest
    rep = f.meta.report
    assert rep["status"] == "complete" and rep["records_read"] == 6896 and rep["records_kept"] == 4982
    assert rep["time_source"] == "imu: header.stamp"
    assert any("setpoint" in n for n in rep["notes"])  # the attitude setpoint is not odometry
    assert (
        f.meta.params["topics"]["/jay/mavros/setpoint_attitude/attitude"] == "geometry_msgs/msg/PoseStamped"
    )
    assert "odometry" in rep["unavailable"] and "motors" in rep["unavailable"]


def test_real_rosbag2_sqlite_without_definitions(real) -> None:
    p = real("rosbag2/rosbag2_test")
    assert detect(p) == "rosbag2"
    f = load(p)
    assert set(f.streams) == {"imu", "odometry"}
    for s in (f.imu, f.odometry):
        assert len(s) == 1565 and abs(s.rate_hz - 25.0) < 0.1 and abs(s.duration_s - 62.56) < 0.05
    assert f.imu.attrs["frame_id"] == "hello_world"
    assert f.odometry.attrs["vel_derived"] is True and f.odometry.attrs["topic"] == "/pose"
    assert f.meta.params["ros_distro"] == "foxy" and f.meta.report["status"] == "complete"


def test_real_rosbag2_cdr_test_has_no_mappable_topic(real) -> None:
    from qlog.errors import MissingDataError
    for rel in ("rosbag2/rosbag2_cdr_test_sqlite3", "mcap/rosbag2_cdr_test_mcap"):
        p = real(rel)
        assert detect(p) == "rosbag2"
        with pytest.raises(MissingDataError) as e:
            load(p)
        msg = str(e.value)
        assert "nothing to import" in msg and "\n" not in msg
        assert "/test_topic (test_msgs/msg/BasicTypes)" in msg and "/array_topic (test_msgs/msg/Arrays)" in msg


def test_real_rosbag2_copy_is_detected_by_content(real, tmp_path: Path) -> None:
    src = real("rosbag2/rosbag2_cdr_test_sqlite3")
    dst = tmp_path / "renamed_without_suffix"
    shutil.copytree(src, dst)
    (dst / "cdr_test_0.db3").rename(dst / "storage")
    meta = (dst / "metadata.yaml").read_text().replace("cdr_test_0.db3", "storage")
    (dst / "metadata.yaml").write_text(meta)
    assert detect(dst) == "rosbag2"
    assert detect(dst / "storage") == "rosbag2"
    from qlog.errors import MissingDataError
    with pytest.raises(MissingDataError, match="/test_topic"):  # read as a bag: its topics are listed
        load(dst)
