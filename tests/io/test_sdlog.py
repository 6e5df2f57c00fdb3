"""SD-log importer and writer: round trips, layouts, scales, errors, stamps, schema-driven records."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import qlog
from qlog.errors import FormatError, QlogError, SchemaError
from qlog.flight import Imu, Motors
from qlog.io import ImportOptions, sha256_of
from qlog.io.sdlog import reader as sdlog
from qlog.io.sdlog.layout import load_record_schema
from qlog.schema import load_schema
from qlog.vehicle import vehicle_from_dict

GYRO, ACCEL = 1.0652644e-3, 4.7884e-3
T0_US = 12_345_678
LAYOUTS = [("packed", "little", "packed little-endian"), ("packed", "big", "packed big-endian"),
           ("aligned", "little", "aligned little-endian"), ("aligned", "big", "aligned big-endian")]


def synthetic(n: int = 4000, seed: int = 0, motor_every: float = 1.0, jitter_s: float = 2e-6):
    """IMU at 2 kHz (sinusoids + noise, body FLU) and commanded RPM at 2 kHz / motor_every."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 5e-4 + rng.uniform(0, jitter_s, n)
    k = np.arange(n)[:, None]
    gyro = 0.8 * np.sin(2 * np.pi * 3.0 * t[:, None] + np.arange(3)) + rng.normal(0, 0.02, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + 2.0 * np.sin(k * 0.05) + rng.normal(0, 0.4, (n, 3))
    imu = Imu(t, gyro_b_rad_s=gyro, accel_b_m_s2=accel)
    m = np.unique(np.floor(np.arange(0, n, motor_every)).astype(int))
    tm = t[m] + 1e-6
    rpm = 6500 + 400 * np.sin(2 * np.pi * 0.5 * tm[:, None] + np.arange(4)) + rng.normal(0, 20, (m.size, 4))
    return imu, Motors(tm, rpm=rpm, attrs={"rpm_source": "commanded"})


def opts(**kw) -> ImportOptions:
    return ImportOptions(gyro_scale=GYRO, accel_scale=ACCEL, **kw)


def write(path, imu, motors, layout="packed", byteorder="little"):
    return sdlog.write_sdlog(path, imu, motors, GYRO, ACCEL, T0_US, layout, byteorder)


@pytest.mark.parametrize("layout,byteorder,name", LAYOUTS)
def test_round_trip_within_half_lsb_and_exact_times(tmp_path, layout, byteorder, name):
    imu, motors = synthetic()
    p = tmp_path / "flight.bin"
    info = write(p, imu, motors, layout, byteorder)
    assert sdlog.detect(p)
    f = sdlog.read(p, opts())
    rep = f.meta.report
    assert rep["layout"] == name and rep["status"] == "complete" and not rep["lost_bytes"]
    assert rep["records_read"] == rep["records_kept"] == info["imu_records"] + info["rpm_records"]
    t_us = T0_US + np.rint(imu.t_s * 1e6).astype(np.int64)
    assert f.meta.t0_ns == int(t_us[0]) * 1000
    np.testing.assert_array_equal(f.imu.t_s, (t_us - t_us[0]) / 1e6)
    half = 0.5 + 1e-9
    assert np.max(np.abs(f.imu.gyro_b_rad_s - imu.gyro_b_rad_s)) <= half * GYRO
    assert np.max(np.abs(f.imu.accel_b_m_s2 - imu.accel_b_m_s2)) <= half * ACCEL
    assert np.max(np.abs(f.motors.rpm - motors.rpm)) <= half
    owner = np.searchsorted(t_us, T0_US + np.rint(motors.t_s * 1e6).astype(np.int64), side="right") - 1
    np.testing.assert_array_equal(f.motors.t_s, (t_us[owner] - t_us[0]) / 1e6)
    assert f.motors.attrs["rpm_source"] == "commanded"


@pytest.mark.parametrize("every", [2, 3, 1.5, 0.5])
def test_round_trip_of_other_record_patterns(tmp_path, every):
    """[imu imu rpm], [imu imu imu rpm], [imu rpm imu rpm imu] and [imu rpm rpm] repeating."""
    imu, _ = synthetic(1200, seed=4, jitter_s=0.0)
    rng = np.random.default_rng(5)
    if every < 1:
        tm = np.sort(np.concatenate([imu.t_s + 1e-6, imu.t_s + 2e-6]))
    else:
        tm = imu.t_s[np.unique(np.floor(np.arange(0, 1200, every)).astype(int))] + 1e-6
    motors = Motors(tm, rpm=rng.uniform(3000, 9000, (tm.size, 4)))
    p = tmp_path / "pattern.bin"
    write(p, imu, motors, "aligned", "little")
    f = sdlog.read(p, opts())
    assert f.meta.report["status"] == "complete"
    t_us = T0_US + np.rint(imu.t_s * 1e6).astype(np.int64)
    owner = np.searchsorted(t_us, T0_US + np.rint(tm * 1e6).astype(np.int64), side="right") - 1
    last = np.flatnonzero(np.append(owner[1:] != owner[:-1], True))  # the last rpm record per imu record
    np.testing.assert_array_equal(f.motors.t_s, (t_us[owner[last]] - t_us[0]) / 1e6)
    assert np.max(np.abs(f.motors.rpm - motors.rpm[last])) <= 0.5
    assert np.max(np.abs(f.imu.gyro_b_rad_s - imu.gyro_b_rad_s)) <= 0.5 * GYRO + 1e-12
    np.testing.assert_array_equal(f.imu.t_s, (t_us - t_us[0]) / 1e6)


def test_irregular_motor_rate_round_trip(tmp_path):
    """Motors at 0.4x the IMU rate: no periodic pattern, so the walkers find every boundary."""
    imu, motors = synthetic(3000, seed=3, motor_every=2.5)
    p = tmp_path / "irregular.bin"
    info = write(p, imu, motors)
    f = sdlog.read(p, opts())
    assert f.meta.report["status"] == "complete"
    assert len(f.imu) == info["imu_records"] == 3000 and len(f.motors) == info["rpm_records"] == 1200
    assert np.max(np.abs(f.motors.rpm - motors.rpm)) <= 0.5


def test_meta_report_and_provenance(tmp_path):
    imu, motors = synthetic(500)
    p = tmp_path / "m.bin"
    write(p, imu, motors)
    f = sdlog.read(p, opts())
    (src,) = f.meta.sources
    assert (src.sha256, src.format, src.importer, src.importer_version) == \
        (sha256_of(p), "sdlog", "qlog.io.sdlog.reader", qlog.__version__)
    assert f.meta.clock == "firmware time since boot"
    rep = f.meta.report
    assert rep["time_source"] == "record timestamps (type 1 imu); type 2 takes the preceding type 1's time"
    conv = " | ".join(rep["conversions"])
    assert "gyro LSB x 0.00106526 -> rad/s" in conv and "body FLU" in conv and "s since the first record" in conv
    assert f.meta.params["sdlog"]["layout"] == "packed little-endian"
    assert rep["streams"]["imu"]["nominal_hz"] == pytest.approx(2000, rel=0.01)


def test_load_through_registry_and_vehicle_scales(tmp_path):
    imu, motors = synthetic(400)
    p = tmp_path / "v.bin"
    write(p, imu, motors)
    veh = vehicle_from_dict({"vehicle": {"mass": 1.0, "inertia": [0.01, 0.01, 0.02]},
                             "rotors": {"positions": [[0.1, -0.1, 0], [-0.1, 0.1, 0], [0.1, 0.1, 0], [-0.1, -0.1, 0]],
                                        "directions": [1, 1, -1, -1], "thrust_curve": [6e-8, 0, 0],
                                        "torque_coefficient": 0.016},
                             "imu": {"gyro_scale": GYRO, "accel_scale": ACCEL}})
    f = qlog.load(p, vehicle=veh)
    assert np.max(np.abs(f.imu.gyro_b_rad_s - imu.gyro_b_rad_s)) <= 0.5 * GYRO + 1e-12
    doubled = sdlog.read(p, ImportOptions(vehicle=veh, gyro_scale=2 * GYRO))
    np.testing.assert_allclose(doubled.imu.gyro_b_rad_s, 2 * f.imu.gyro_b_rad_s)


@pytest.mark.parametrize("given,flag,key", [({}, "--gyro-scale", "[imu] gyro_scale"),
                                            ({"gyro_scale": GYRO}, "--accel-scale", "[imu] accel_scale")])
def test_missing_scale_names_flag_and_vehicle_key(tmp_path, given, flag, key):
    imu, motors = synthetic(200)
    p = tmp_path / "s.bin"
    write(p, imu, motors)
    with pytest.raises(QlogError) as e:
        sdlog.read(p, ImportOptions(**given))
    assert flag in str(e.value) and key in str(e.value) and "\n" not in str(e.value)


def test_empty_and_non_log_files_are_one_line_format_errors(tmp_path):
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    noise = tmp_path / "noise.bin"
    noise.write_bytes(np.random.default_rng(1).integers(0, 256, 50_000, dtype=np.uint8).tobytes())
    for p in (empty, noise):
        assert not sdlog.detect(p)
        with pytest.raises(FormatError) as e:
            sdlog.read(p, opts())
        assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_detect_rejects_other_formats(tmp_path):
    imu, motors = synthetic(200)
    log = tmp_path / "log.bin"
    write(log, imu, motors)
    body = log.read_bytes()
    for magic in (b"ULog\x01\x12\x35\x01", b"#ROSBAG V2.0\n", b"\x89MCAP0\r\n", b"H Product:Blackbox\n"):
        other = tmp_path / "other.bin"
        other.write_bytes(magic + body)
        assert not sdlog.detect(other), magic
    assert not sdlog.detect(tmp_path)
    (tmp_path / "two.bin").write_bytes(body[:21])  # one record is not a log
    assert not sdlog.detect(tmp_path / "two.bin")


def test_detect_rejects_real_foreign_logs(real):
    for rel in ("ulog/px4_sitl_tagged_defaultparams_sample.ulg", "mcap/rosbag2_cdr_test_mcap/cdr_test_0.mcap",
                "betaflight/bf428_aikonf7_Gecko_500hz_btfl_002.bbl",
                "ardupilot/arducopter368_pixhawk1_quad_indoor_beacons_dataflash-sample-3.bin"):
        assert not sdlog.detect(real(rel)), rel


def test_truncation_at_every_offset_of_the_last_record(tmp_path):
    imu, motors = synthetic(300)
    p = tmp_path / "t.bin"
    write(p, imu, motors)
    data = p.read_bytes()
    clean = sdlog.read(p, opts())
    for size, streams in ((9, ("imu", 300, "motors", 299)), (21, ("imu", 299, "motors", 299))):
        for keep in range(1, size):
            cut = len(data) - 9 - (21 if size == 21 else 0) + keep
            p.write_bytes(data[:cut])
            f = sdlog.read(p, opts())
            rep = f.meta.report
            assert rep["status"] == "truncated" and rep["truncated_tail_bytes"] == keep and not rep["lost_bytes"]
            assert len(f.imu) == streams[1] and len(f.motors) == streams[3]
            np.testing.assert_array_equal(f.imu.gyro_b_rad_s, clean.imu.gyro_b_rad_s[:streams[1]])
            assert any(i.kind == "truncated" for i in f.meta.issues)


def test_saturation_counted_per_axis(tmp_path):
    imu, motors = synthetic(1000)
    gyro = imu.gyro_b_rad_s.copy()
    gyro[:7, 0] = 100.0   # beyond +32767 LSB
    gyro[10:13, 2] = -100.0
    accel = imu.accel_b_m_s2.copy()
    accel[20, 1] = 32767 * ACCEL
    p = tmp_path / "sat.bin"
    info = write(p, Imu(imu.t_s, gyro_b_rad_s=gyro, accel_b_m_s2=accel), motors)
    f = sdlog.read(p, opts())
    sat = f.meta.report["streams"]["imu"]["saturation"]
    assert sat == info["saturated"] == {"gyro_x": 7, "gyro_y": 0, "gyro_z": 3,
                                        "accel_x": 0, "accel_y": 1, "accel_z": 0}
    assert {i.message for i in f.meta.issues if i.kind == "saturation"} == \
        {"7 clipped sample(s) on gyro_x", "3 clipped sample(s) on gyro_z", "1 clipped sample(s) on accel_y"}


def _stamps_view(data: bytearray) -> np.ndarray:
    """Writable view of the u64 stamps of a packed little-endian [imu, rpm] log."""
    return np.ndarray((len(data) // 30,), dtype="<u8", buffer=data, offset=1, strides=(30,))


def test_duplicated_and_out_of_order_stamps_counted(tmp_path):
    imu, motors = synthetic(1000, jitter_s=0.0)
    p = tmp_path / "d.bin"
    write(p, imu, motors)
    data = bytearray(p.read_bytes())
    t = _stamps_view(data)
    t[100] = t[99]                     # duplicate
    t[200], t[201] = t[201], t[200]    # swapped pair: one step backwards
    p.write_bytes(bytes(data))
    f = sdlog.read(p, opts())
    s = f.meta.report["streams"]["imu"]
    assert (s["duplicates"], s["out_of_order"]) == (1, 1) and "first kept" in s["time_handling"]
    assert len(f.imu) == 999 and np.all(np.diff(f.imu.t_s) > 0)
    kinds = {i.kind for i in f.meta.issues}
    assert {"duplicate_stamps", "out_of_order"} <= kinds
    assert f.meta.report["skipped_reasons"]["imu: duplicated stamp (first kept)"] == 1


def test_two_rpm_records_after_one_imu_record_keep_the_last(tmp_path):
    imu, _ = synthetic(100)
    tm = np.sort(np.concatenate([imu.t_s + 1e-6, imu.t_s[10:13] + 2e-6]))
    rpm = np.arange(tm.size)[:, None] + np.zeros(4)
    p = tmp_path / "r.bin"
    info = write(p, imu, Motors(tm, rpm=rpm))
    assert info["rpm_records"] == 103
    f = sdlog.read(p, opts())
    s = f.meta.report["streams"]["motors"]
    assert s["duplicates"] == 3 and "last is kept" in s["time_handling"]
    assert len(f.motors) == 100
    later = np.searchsorted(tm, imu.t_s[10:13] + 2e-6)
    np.testing.assert_array_equal(f.motors.rpm[10:13, 0], later)


def _with_baro(tmp_path):
    """A copy of the record schema with a type-7 record, and a log that interleaves it."""
    schema = load_schema("sdlog.records.json")
    custom = json.loads(json.dumps(schema))
    custom["records"].append({"name": "baro", "type": 7, "time": {"field": "t"},
                              "fields": [{"name": "msg_type", "type": "u8"}, {"name": "t", "type": "u64"},
                                         {"name": "pressure", "type": "f32"}]})
    path = tmp_path / "custom.records.json"
    path.write_text(json.dumps(custom))
    imu, motors = synthetic(600, jitter_s=0.0)
    p = tmp_path / "plain.bin"
    write(p, imu, motors)
    frames = np.frombuffer(p.read_bytes(), dtype=np.uint8).reshape(-1, 30)
    baro = np.zeros(60, dtype=[("msg_type", "u1"), ("t", "<u8"), ("pressure", "<f4")])
    baro["msg_type"], baro["pressure"] = 7, 101325.0
    every = 10
    baro["t"] = frames[every - 1::every, 1:9].copy().view("<u8").ravel() + 100
    out = []
    for k in range(frames.shape[0]):
        out.append(frames[k].tobytes())
        if k % every == every - 1:
            out.append(baro[k // every].tobytes())
    log = tmp_path / "baro.bin"
    log.write_bytes(b"".join(out))
    return path, log, imu


def test_record_added_to_a_schema_copy_is_parsed_counted_and_not_a_stream(tmp_path):
    schema_path, log, _ = _with_baro(tmp_path)
    f = qlog.load(log, gyro_scale=GYRO, accel_scale=ACCEL, record_schema=str(schema_path))
    rep = f.meta.report
    assert rep["status"] == "complete" and set(f.streams) == {"imu", "motors"}
    assert len(f.imu) == 600 and len(f.motors) == 600
    assert rep["skipped_reasons"] == {"type 7 (baro) records are not mapped to a stream": 60}
    assert f.meta.params["sdlog"]["record_counts"]["baro (type 7)"] == 60
    assert rep["records_read"] == 1260 and rep["records_kept"] == 1200
    plain = sdlog.read(log, opts())  # the built-in schema does not know type 7: each one is lost
    assert plain.meta.report["status"] == "malformed" and len(plain.meta.report["lost_bytes"]) == 60
    assert {x["end"] - x["start"] for x in plain.meta.report["lost_bytes"]} == {13}
    assert all("record type 7 is unknown" in x["reason"] for x in plain.meta.report["lost_bytes"])
    np.testing.assert_array_equal(plain.imu.gyro_b_rad_s, f.imu.gyro_b_rad_s)
    np.testing.assert_array_equal(plain.motors.t_s, f.motors.t_s)


def test_bad_record_schema_is_a_schema_error(tmp_path):
    bad = json.loads(json.dumps(load_schema("sdlog.records.json")))
    bad["records"][1]["type"] = 1
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(SchemaError, match="declared twice"):
        load_record_schema(path)
    bad["records"][1]["type"] = 2
    bad["records"][1]["stream"]["fields"] = {"rpm": {"field": "nope"}}
    path.write_text(json.dumps(bad))
    with pytest.raises(SchemaError, match="'nope', which is not a field"):
        load_record_schema(path)


def test_layout_sizes_follow_the_c_compiler():
    schema = load_record_schema()
    packed, natural = schema.find_layout("packed", "little"), schema.find_layout("natural", "big")
    assert (packed.size_lut[1], packed.size_lut[2]) == (21, 9)
    assert (natural.size_lut[1], natural.size_lut[2]) == (32, 10)
    assert natural.time_fields[1][0] == 8


def test_chunked_reading_gives_the_same_flight(tmp_path, monkeypatch):
    imu, motors = synthetic(3000, motor_every=1.5)
    p = tmp_path / "c.bin"
    write(p, imu, motors)
    data = bytearray(p.read_bytes())
    data[20_000] = 0xEE
    data[41_000:41_000] = b"\x00" * 17
    p.write_bytes(bytes(data))
    whole = sdlog.read(p, opts())
    monkeypatch.setattr(sdlog, "CHUNK_BYTES", 3000)
    chunked = sdlog.read(p, opts())
    assert chunked.meta.report["lost_bytes"] == whole.meta.report["lost_bytes"] != []
    for name in ("imu", "motors"):
        for a, b in zip(whole.streams[name].arrays().values(), chunked.streams[name].arrays().values()):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(whole.streams[name].t_s, chunked.streams[name].t_s)
    assert chunked.meta.sources[0].sha256 == sha256_of(p)


def test_writer_is_atomic_and_validates(tmp_path):
    imu, motors = synthetic(50)
    p = tmp_path / "w.bin"
    p.write_bytes(b"old")
    info = write(p, imu, motors, "aligned", "big")
    assert info["bytes"] == p.stat().st_size == 50 * 32 + 50 * 10
    assert os.listdir(tmp_path) == ["w.bin"]
    with pytest.raises(ValueError):
        sdlog.write_sdlog(p, imu, motors, GYRO, ACCEL, T0_US, layout="sparse")
    with pytest.raises(ValueError):
        sdlog.write_sdlog(p, imu, motors, -1.0, ACCEL, T0_US)
