"""PX4 ULog importer: written fixtures with known truth, frames, damage, and the real public logs."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qlog import rotations as rot
from qlog.errors import FormatError, MissingDataError, QlogError
from qlog.flight import Battery, Flight, FlightMeta, Imu, Motors, Odometry, Thrust
from qlog.io import ImportOptions, detect, load
from qlog.io.px4 import ulog as ulog_io
from qlog.io.px4.writer import write_ulog
from qlog.io.store import load_flight, save_flight
from qlog.sim import simulate

T0_NS = 5_000_000_000_000  # 5000 s since boot


def _pyulog(path):
    import pyulog

    with contextlib.redirect_stdout(io.StringIO()):
        return pyulog.ULog(str(path))


def synthetic_flight(duration_s: float = 20.0, imu_hz: float = 250.0) -> tuple[Flight, tuple]:
    """A take-off, climb to 2 m, eastward move and landing, with a landed series; all streams start at 0."""
    t = np.arange(0.0, duration_s, 1.0 / imu_hz)
    gyro = np.stack([0.1 * np.sin(t), 0.2 * np.cos(0.5 * t), 0.3 * np.sin(0.3 * t)], 1)
    accel = np.stack([0.5 * np.sin(t), -0.3 * np.cos(t), 9.81 + 0.2 * np.sin(2 * t)], 1)
    to = np.arange(0.0, duration_s, 0.02)
    up = np.clip((to - 5.0) / 2.0, 0, 1) * np.clip((15.0 - to) / 2.0, 0, 1)
    pos = np.stack([0.1 * to, 0.05 * np.sin(to), 2.0 * up], 1)
    vel = np.gradient(pos, to, axis=0)
    q = rot.from_euler_zyx(0.5 * np.sin(0.2 * to) + 0.3, 0.05 * np.sin(to), 0.04 * np.cos(to))
    rates = np.stack([0.01 * np.cos(to), 0.02 * np.sin(to), 0.03 * np.ones_like(to)], 1)
    tm = np.arange(0.0, duration_s, 0.05)
    flying = (tm > 4.5) & (tm < 15.5)
    rpm = np.round(np.where(flying, 6000.0, 1500.0)[:, None] + 10.0 * np.arange(4)[None, :])
    tt = np.arange(0.0, duration_s, 0.02)
    thrust = np.where((tt > 4.5) & (tt < 15.5), 0.45, 0.05)
    tb = np.arange(0.0, duration_s, 0.2)
    flight = Flight(FlightMeta(t0_ns=T0_NS, clock="test"), {
        "imu": Imu(t, gyro_b_rad_s=gyro, accel_b_m_s2=accel),
        "odometry": Odometry(to, pos_w_m=pos, vel_w_m_s=vel, q_wb=q, rate_b_rad_s=rates),
        "motors": Motors(tm, rpm=rpm),
        "thrust": Thrust(tt, thrust_norm=thrust),
        "battery": Battery(tb, voltage_v=16.0 - 0.01 * tb, current_a=np.where((tb > 5) & (tb < 15), 12.0, 1.0)),
    })
    tl = np.arange(0.0, duration_s, 0.5)
    landed = (tl, ~((tl >= 5.0) & (tl < 15.0)))
    return flight, landed


@pytest.fixture
def written(tmp_path):
    flight, landed = synthetic_flight()
    path = write_ulog(tmp_path / "synthetic.ulg", flight, landed=landed,
                      params={"IMU_GYRO_DNF_EN": 1, "MC_ROLLRATE_P": 0.15, "CA_ROTOR_COUNT": 4},
                      info={"sys_name": "PX4", "ver_hw": "TEST_BOARD"})
    return path, flight


def test_detect_by_content(written, tmp_path):
    path, _ = written
    assert ulog_io.detect(path) and detect(path) == "ulog"
    renamed = tmp_path / "flight.bin"
    renamed.write_bytes(path.read_bytes())
    assert detect(renamed) == "ulog"
    other = tmp_path / "other.ulg"
    other.write_bytes(b"NotULog" + bytes(100))
    assert not ulog_io.detect(other)


def test_round_trip_values_and_frames(written):
    path, truth = written
    f = load(path)
    assert f.meta.t0_ns == T0_NS and f.meta.clock == "PX4 time since boot"
    assert f.meta.report["status"] == "complete"
    imu, ti = f.imu, truth.imu
    assert imu.attrs["source"] == "sensor_combined[0]"
    np.testing.assert_allclose(imu.t_s, ti.t_s, atol=1e-6)
    np.testing.assert_allclose(imu.gyro_b_rad_s, ti.gyro_b_rad_s, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(imu.accel_b_m_s2, ti.accel_b_m_s2, rtol=1e-6, atol=1e-6)
    o, to = f.odometry, truth.odometry
    np.testing.assert_allclose(o.t_s, to.t_s, atol=1e-6)
    np.testing.assert_allclose(o.pos_w_m, to.pos_w_m, atol=1e-5)
    np.testing.assert_allclose(o.vel_w_m_s, to.vel_w_m_s, atol=1e-5)
    np.testing.assert_allclose(o.q_wb, to.q_wb, atol=1e-6)
    np.testing.assert_allclose(o.rate_b_rad_s, to.rate_b_rad_s, atol=1e-6)
    m = f.motors
    assert m.attrs["rpm_source"] == "measured"
    np.testing.assert_array_equal(m.rpm, truth.motors.rpm)
    np.testing.assert_allclose(f.thrust.thrust_norm, truth.thrust.thrust_norm, atol=1e-6)
    np.testing.assert_allclose(f.battery.voltage_v, truth.battery.voltage_v, rtol=1e-6)
    np.testing.assert_allclose(f.battery.current_a, truth.battery.current_a, rtol=1e-6)


def test_raw_ulog_is_in_px4_frames(written):
    """The file holds NED/FRD values, so the round trip above checks real conversions, not identities."""
    path, truth = written
    u = _pyulog(path)
    lp = u.get_dataset("vehicle_local_position").data
    k = 400  # mid-flight: 2 m up in ENU = z -2 in NED
    p = truth.odometry.pos_w_m[k]
    assert lp["x"][k] == pytest.approx(p[1], abs=1e-5) and lp["y"][k] == pytest.approx(p[0], abs=1e-5)
    assert lp["z"][k] == pytest.approx(-p[2], abs=1e-5) and lp["z"][k] < -1.9
    sc = u.get_dataset("sensor_combined").data
    assert np.mean(sc["accelerometer_m_s2[2]"]) == pytest.approx(-9.81, abs=0.05)  # FRD z down at rest
    np.testing.assert_allclose(sc["gyro_rad[1]"], -truth.imu.gyro_b_rad_s[:, 1], atol=1e-6)
    thr = u.get_dataset("vehicle_thrust_setpoint").data
    assert np.min(thr["xyz[2]"]) == pytest.approx(-0.45, abs=1e-6)  # thrust up is -z in FRD


def test_quaternion_conversion_known_heading(tmp_path):
    """Facing north (ENU yaw +90 deg) is PX4 heading 0: identity q_(NED<-FRD); nose-up pitch keeps its sign."""
    t = np.arange(0.0, 2.0, 0.1)
    q_enu = rot.from_euler_zyx(np.full(t.size, np.pi / 2), np.full(t.size, 0.2), np.zeros(t.size))
    flight = Flight(FlightMeta(t0_ns=T0_NS), {"odometry": Odometry(t, q_wb=q_enu)})
    path = write_ulog(tmp_path / "q.ulg", flight)
    q_ned = rot.normalize(np.stack([_pyulog(path).get_dataset("vehicle_attitude").data[f"q[{i}]"] for i in range(4)], 1))
    # PX4 Euler (roll, pitch, yaw) of q_ned: yaw 0 (north), pitch -0.2 (FLU pitch +0.2 is nose down; FRD flips it)
    e = rot.to_euler_zyx(q_ned)
    np.testing.assert_allclose(e[:, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(e[:, 1]), 0.2, atol=1e-6)
    body_x_world = rot.rotate(q_ned, np.array([1.0, 0, 0]))
    assert np.all(body_x_world[:, 0] > 0.9)  # the nose points north
    back = load(path).odometry.q_wb
    np.testing.assert_allclose(back, rot.normalize(q_enu), atol=1e-6)


def test_params_info_and_segments_from_landed(written):
    path, _ = written
    f = load(path)
    p = f.meta.params
    assert p["IMU_GYRO_DNF_EN"] == 1 and p["MC_ROLLRATE_P"] == pytest.approx(0.15)
    assert p["info"]["ver_hw"] == "TEST_BOARD" and p["changed_parameters"] == []
    assert f.meta.report["segmentation"]["method"] == "landed state"
    assert len(f.meta.segments) == 1
    a, b = f.meta.segments[0]
    assert a == pytest.approx(5.0, abs=1e-6) and b == pytest.approx(15.0, abs=1e-6)
    assert any(i.kind == "segment" and "flight 1" in i.message for i in f.meta.issues)


def test_store_round_trip_of_imported_flight(written, tmp_path):
    path, _ = written
    f = load(path)
    back = load_flight(save_flight(f, tmp_path / "x.qlog"))
    assert set(back.streams) == set(f.streams) and back.meta.segments == f.meta.segments
    assert back.meta.params["info"]["sys_name"] == "PX4"


def test_simulated_flight_round_trip(tmp_path):
    res = simulate("figure8", duration_s=6.0, seed=1, imu_rate_hz=500, odom_rate_hz=50)
    truth = res.flight
    f = load(write_ulog(tmp_path / "sim.ulg", truth))
    np.testing.assert_allclose(f.imu.gyro_b_rad_s, truth.imu.gyro_b_rad_s, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(f.imu.accel_b_m_s2, truth.imu.accel_b_m_s2, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(f.odometry.pos_w_m, truth.odometry.pos_w_m, atol=1e-4)
    np.testing.assert_allclose(f.odometry.q_wb, truth.odometry.q_wb, atol=1e-6)
    np.testing.assert_allclose(f.motors.rpm, np.round(truth.motors.rpm), atol=1e-9)
    assert f.imu.rate_hz == pytest.approx(500.0, rel=1e-3)
    # the simulator's specific force rotated to the world holds the vehicle up against gravity
    q = rot.slerp(f.imu.t_s, f.odometry.t_s, f.odometry.q_wb)
    up = rot.rotate(q, f.imu.accel_b_m_s2).mean(axis=0)
    assert up[2] == pytest.approx(9.81, abs=1.0)


def test_fifo_gyro_becomes_imu_raw(tmp_path):
    flight, _ = synthetic_flight(duration_s=4.0)
    t = np.arange(0.0, 4.0, 1e-3)
    g = np.stack([np.sin(40 * t), np.cos(25 * t), 0.5 * np.sin(7 * t)], 1)
    flight = flight.with_streams(imu_raw=Imu(t, gyro_b_rad_s=g))
    f = load(write_ulog(tmp_path / "fifo.ulg", flight, fifo_samples=8))
    raw = f.get("imu_raw")
    assert raw is not None and raw.attrs["source"] == "sensor_gyro_fifo[0]" and raw.accel_b_m_s2 is None
    assert len(raw) == t.size and raw.rate_hz == pytest.approx(1000.0, rel=1e-3)
    np.testing.assert_allclose(raw.t_s, t, atol=1e-6)
    np.testing.assert_allclose(raw.gyro_b_rad_s, g, atol=1.0 / 32000 * 1.01)
    assert f.imu.attrs["source"] == "sensor_combined[0]"


def test_dropouts_are_issues(tmp_path):
    flight, _landed = synthetic_flight(duration_s=6.0)
    f = load(write_ulog(tmp_path / "d.ulg", flight, dropouts=[(2.0, 35), (4.0, 120)]))
    drops = [i for i in f.meta.issues if i.kind == "dropout"]
    assert [i.message for i in drops] == ["logger dropped 35 ms of data", "logger dropped 120 ms of data"]
    assert drops[1].where.startswith("t = 4.0")


def test_truncated_file_keeps_what_was_read(written, tmp_path):
    path, truth = written
    data = path.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: int(len(data) * 0.6) + 5])
    f = load(cut)
    rep = f.meta.report
    assert rep["status"] == "truncated" and rep["truncated_tail_bytes"] > 0
    assert any(i.kind == "truncated" for i in f.meta.issues)
    assert 0.4 * len(truth.imu) < len(f.imu) < 0.8 * len(truth.imu)
    np.testing.assert_allclose(f.imu.gyro_b_rad_s, truth.imu.gyro_b_rad_s[: len(f.imu)], atol=1e-6)


def test_appended_data_after_a_crash(tmp_path):
    flight, landed = synthetic_flight(duration_s=8.0)
    f = load(write_ulog(tmp_path / "app.ulg", flight, landed=landed, appended_at=4.0))
    assert "appended" in f.meta.report["layout"]
    assert len(f.imu) == np.count_nonzero(flight.imu.t_s < 4.0 - 1e-9)  # everything logged before the crash
    assert [x["reason"] for x in f.meta.report["lost_bytes"]] == ["incomplete message before appended data"]
    assert any("hardfault_plain" in n for n in f.meta.report["notes"])


def test_corrupted_bytes_are_reported(written, tmp_path):
    path, truth = written
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 40] = bytes(40)  # zeroed region: framing lost until the next sync
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(data))
    f = load(bad)
    assert f.meta.report["status"] == "malformed"
    assert f.meta.report["lost_bytes"] and any(i.kind == "lost_bytes" for i in f.meta.issues)
    assert len(f.imu) > 0.9 * len(truth.imu)


def test_unreadable_files_raise_format_error(tmp_path):
    p = tmp_path / "short.ulg"
    p.write_bytes(ulog_io.MAGIC + b"\x01")
    with pytest.raises(FormatError, match="short.ulg"):
        load(p)
    flight, _ = synthetic_flight(duration_s=1.0)
    full = write_ulog(tmp_path / "full.ulg", flight).read_bytes()
    defs_only = tmp_path / "defs.ulg"
    defs_only.write_bytes(full[: full.index(b"sensor_combined", 200) - 6])
    with pytest.raises(QlogError):
        load(defs_only)


def test_mapping_overrides_imu_and_reports_unknown_topics(real):
    p = real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg")
    f = ulog_io.read(p, ImportOptions(mapping={"imu": "sensor_gyro"}))
    assert f.imu.attrs["source"] == "sensor_gyro[0]" and f.imu.rate_hz < 5
    with pytest.raises(MissingDataError, match="sensor_combined"):
        ulog_io.read(p, ImportOptions(mapping={"imu": "no_such_topic"}))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=6))
def test_fuzz_truncation_and_corruption(tmp_path_factory, cut, flips):
    base = tmp_path_factory.getbasetemp() / "fuzz_base.ulg"
    if not base.exists():
        flight, landed = synthetic_flight(duration_s=3.0, imu_hz=100.0)
        write_ulog(base, flight, landed=landed, params={"MC_ROLLRATE_P": 0.15})
    data = bytearray(base.read_bytes())
    for where, value in flips:
        data[int(where * (len(data) - 1))] = value
    data = data[: max(1, int(cut * len(data)))]
    p = tmp_path_factory.mktemp("fuzz") / "f.ulg"
    p.write_bytes(bytes(data))
    try:
        f = load(p, format="ulog")
    except QlogError as e:
        assert str(e)
        return
    assert f.meta.report["status"] in ("complete", "truncated", "malformed")
    json.dumps(f.meta.report, allow_nan=False)
    for s in f.streams.values():
        assert len(s) > 0 and np.all(np.diff(s.t_s) > 0)


# --- real public logs (shared/data/real/ulog; see SOURCES.md) -----------------------------------------------

REAL = {
    "px4_auavx21_quad_bench_250hz_sample.ulg":
        {"streams": {"imu", "odometry", "odometry_att", "thrust"}, "imu_hz": 250.0, "duration": 68.9, "segments": 0,
             "param": "MPC_THR_HOVER"},
    "px4_cubeorange_vtol_sample_log_small.ulg":
        {"streams": {"imu", "imu_filtered", "odometry", "odometry_att", "motors", "thrust", "battery"},
             "imu_hz": 204.6, "duration": 6.5, "segments": 1, "param": "MC_ROLLRATE_P"},
    "px4_fmuv3_quad_flight_escrpm_esc_status_log.ulg":
        {"streams": {"imu", "odometry", "odometry_att", "motors", "thrust", "battery"}, "imu_hz": 9.6,
             "duration": 39.6, "segments": 1, "param": "MC_ROLLRATE_P"},
    "px4_fmuv4pro_appended_multiple_sample.ulg":
        {"streams": {"imu", "odometry", "odometry_att", "thrust"}, "imu_hz": 250.0, "duration": 9.6, "segments": 0,
             "param": "MC_ROLLRATE_P"},
    "px4_fmuv5_f450_hop_esczero_roboto_test.ulg":
        {"streams": {"imu", "imu_filtered", "odometry", "odometry_att", "motors", "battery"}, "imu_hz": 199.6,
             "duration": 8.9, "segments": 2, "param": "IMU_GYRO_CUTOFF"},
    "px4_sitl_quad_flight_sample_px4_events.ulg":
        {"streams": {"imu", "imu_filtered", "odometry", "odometry_att", "motors", "motors_command", "thrust",
                      "battery"}, "imu_hz": 250.0, "duration": 31.1, "segments": 1, "param": "IMU_GYRO_DNF_BW"},
    "px4_sitl_tagged_defaultparams_sample.ulg":
        {"streams": {"imu", "imu_filtered", "odometry", "odometry_att", "odometry_groundtruth",
                     "odometry_groundtruth_att", "thrust", "battery"}, "imu_hz": 250.0,
             "duration": 10.8, "segments": 0, "param": "IMU_GYRO_DNF_HMC"},
}


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_ulogs_import(real, name):
    exp = REAL[name]
    f = load(real(f"ulog/{name}"))
    assert set(f.streams) == exp["streams"]
    assert f.imu.rate_hz == pytest.approx(exp["imu_hz"], rel=0.01)
    assert f.duration_s == pytest.approx(exp["duration"], abs=0.15)
    assert len(f.meta.segments) == exp["segments"]
    assert exp["param"] in f.meta.params and f.meta.params["info"]["sys_name"] == "PX4"
    assert f.meta.report["status"] == "complete"
    json.dumps({"p": f.meta.params, "r": f.meta.report}, allow_nan=False)
    # IMU in FLU: the accelerometer's mean specific force points up the body z axis (quads stay near level)
    assert np.mean(f.imu.accel_b_m_s2[:, 2]) > 8.0


def test_real_sitl_flight_frames_and_segment(real):
    f = load(real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg"))
    (a, b), = f.meta.segments
    assert 16.0 < a < 17.5 and 27.5 < b < 28.5
    hover = f.odometry.window(a + 3, b - 3)
    assert np.max(hover.pos_w_m[:, 2]) > 1.5  # NED z -2.16 m is 2.16 m up in ENU
    # attitude and accelerometer agree on "up": R(q_wb) accel_b ~ +g in the world z
    q = rot.slerp(f.imu.t_s, f.get("odometry_att").t_s, f.get("odometry_att").q_wb)
    up = rot.rotate(q, f.imu.accel_b_m_s2).mean(axis=0)
    assert up[2] == pytest.approx(9.81, abs=0.5) and np.hypot(up[0], up[1]) < 0.5
    assert f.motors.attrs["rpm_source"] == "measured" and f.motors.rpm.max() > 3000
    cmd = f.get("motors_command").command_norm
    assert 0.5 < cmd.max() <= 1.0 and cmd.min() >= 0.0
    assert 0.5 < f.thrust.thrust_norm.max() < 0.6


def test_real_esc_rpm_and_esc_zero(real):
    f = load(real("ulog/px4_fmuv3_quad_flight_escrpm_esc_status_log.ulg"))
    assert f.motors.rpm.shape[1] == 4 and f.motors.rate_hz == pytest.approx(3.3, rel=0.05)
    assert 1300 < f.motors.rpm.min() < 1400 and 2900 < f.motors.rpm.max() < 3000
    assert "the log starts airborne" in next(i.message for i in f.meta.issues if i.kind == "segment")
    z = load(real("ulog/px4_fmuv5_f450_hop_esczero_roboto_test.ulg"))
    assert "motors.rpm" in z.meta.report["unavailable"]
    assert any(i.kind == "unavailable" and "esc_count 0" in i.message for i in z.meta.issues)
    assert z.motors.rpm is None and z.motors.command_norm is not None
    assert "PWM_MAIN_MIN" in z.motors.attrs["pwm_range"]


def test_real_bench_log_dropouts_and_no_flight(real):
    f = load(real("ulog/px4_auavx21_quad_bench_250hz_sample.ulg"))
    assert f.meta.segments == ()
    assert len([i for i in f.meta.issues if i.kind == "dropout"]) == 3  # the fourth dropout lasts 0 ms
    assert len(f.meta.params["changed_parameters"]) == 6
    assert any(i.kind == "segment" and "no flight" in i.message for i in f.meta.issues)


def test_real_log_truncated_in_the_air_keeps_the_flight(real, tmp_path):
    data = real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg").read_bytes()
    cut = tmp_path / "cut_in_air.ulg"
    cut.write_bytes(data[: int(len(data) * 0.75)])
    f = load(cut)
    assert f.meta.report["status"] == "truncated"
    (a, b), = f.meta.segments
    assert 16.0 < a < 17.5 and b == pytest.approx(f.t_range_s[1])
    assert "ends airborne" in next(i.message for i in f.meta.issues if i.kind == "segment")


# --- damaged definitions, honest status ---------------------------------------------------------------------

def _streams_equal(a: Flight, b: Flight, names) -> None:
    for name in names:
        sa, sb = a.get(name), b.get(name)
        np.testing.assert_array_equal(sa.t_s, sb.t_s)
        for k, v in sa.arrays().items():
            np.testing.assert_array_equal(v, sb.arrays()[k])


def _delete(data: bytes, at: int, n: int = 24) -> bytes:
    return data[:at] + data[at + n:]


def test_deleted_bytes_in_the_flag_bits_lose_nothing_else(written, tmp_path):
    """24 bytes gone from the flag-bits message: pyulog refuses the file; everything after it is read."""
    path, _ = written
    intact = load(path)
    bad = tmp_path / "flags.ulg"
    bad.write_bytes(_delete(path.read_bytes(), 20))
    f = load(bad)
    rep = f.meta.report
    assert rep["status"] == "malformed"
    assert [(x["start"], x["reason"]) for x in rep["lost_bytes"]] == [(16, "message framing lost")]
    assert rep["lost_bytes"][0]["end"] < 100
    assert set(f.streams) == set(intact.streams)
    _streams_equal(f, intact, intact.streams)
    assert any(i.kind == "lost_definitions" for i in f.meta.issues)


def test_deleted_bytes_in_a_format_lose_only_that_topic(written, tmp_path):
    path, _ = written
    data = path.read_bytes()
    intact = load(path)
    at = data.index(b"sensor_combined:") + 4  # inside the format message's name
    bad = tmp_path / "format.ulg"
    bad.write_bytes(_delete(data, at))
    f = load(bad)
    rep = f.meta.report
    assert rep["status"] == "malformed" and len(rep["lost_bytes"]) == 1
    assert rep["lost_bytes"][0]["start"] == at - 4 - 3  # the damaged format message, from its header
    assert "imu" not in f.streams and set(f.streams) == set(intact.streams) - {"imu"}
    _streams_equal(f, intact, f.streams)
    und = [i for i in f.meta.issues if i.kind == "undecodable"]
    assert len(und) == 1 and "sensor_combined" in und[0].message and "format definition" in und[0].message
    assert "not decodable: sensor_combined" in rep["unavailable"]["imu"]
    assert rep["skipped_reasons"][next(k for k in rep["skipped_reasons"] if k.startswith("sensor_combined"))] \
        == len(intact.imu)


def test_deleted_bytes_in_a_parameter_lose_that_parameter(written, tmp_path):
    path, _ = written
    data = path.read_bytes()
    intact = load(path)
    at = data.index(b"MC_ROLLRATE_P") + 2  # inside the parameter's name
    bad = tmp_path / "param.ulg"
    bad.write_bytes(_delete(data, at))
    f = load(bad)
    assert f.meta.report["status"] == "malformed"
    assert "MC_ROLLRATE_P" not in f.meta.params and f.meta.params["IMU_GYRO_DNF_EN"] == 1
    _streams_equal(f, intact, intact.streams)
    lost = next(i for i in f.meta.issues if i.kind == "lost_definitions")
    assert lost.message.startswith(f"definitions damaged, bytes {data.index(b'MC_ROLLRATE_P') - 10}..")


def test_deleted_subscriptions_are_named_by_size(written, tmp_path):
    """The subscription of vehicle_attitude is lost: its data are reported with the format their size fits."""
    path, _ = written
    data = path.read_bytes()
    at = data.index(b"vehicle_attitude", data.index(b"A\x00")) - 3
    bad = tmp_path / "sub.ulg"
    bad.write_bytes(_delete(data, at, 10))
    f = load(bad)
    rep = f.meta.report
    assert rep["status"] == "malformed"
    unknown = [i for i in f.meta.issues if i.kind == "unknown_id"]
    assert len(unknown) == 1 and "vehicle_attitude" in unknown[0].message
    assert f.odometry.q_wb is None and f.odometry.pos_w_m is not None  # position kept, attitude not invented


def test_no_data_names_the_damage(written, tmp_path):
    path, _ = written
    data = path.read_bytes()
    a = data.index(b"sensor_combined:") - 3
    bad = tmp_path / "nodata.ulg"
    bad.write_bytes(data[:a] + bytes(data.index(b"D\x00") + 200 - a) + data[data.index(b"D\x00") + 200:])
    with pytest.raises(FormatError, match=r"bytes \d+\.\.\d+"):
        load(bad)


def test_dropouts_keep_status_and_give_time_ranges(tmp_path):
    flight, _ = synthetic_flight(duration_s=6.0)
    f = load(write_ulog(tmp_path / "d.ulg", flight, dropouts=[(4.0, 120)]))
    assert f.meta.report["status"] == "complete"  # every byte was read; the logger says what it missed
    (d,) = [i for i in f.meta.issues if i.kind == "dropout"]
    assert d.where == "t = 4.000..4.120 s"


# --- groundtruth and accelerometer stamps -------------------------------------------------------------------

def test_groundtruth_topics_are_their_own_stream(tmp_path):
    flight, _ = synthetic_flight(duration_s=4.0)
    est = flight.odometry
    truth = Odometry(est.t_s[::2], pos_w_m=est.pos_w_m[::2] + 0.5, vel_w_m_s=est.vel_w_m_s[::2],
                     q_wb=est.q_wb[::2], rate_b_rad_s=est.rate_b_rad_s[::2] * 2)
    f = load(write_ulog(tmp_path / "gt.ulg", flight.with_streams(odometry_groundtruth=truth)))
    o, g = f.odometry, f.get("odometry_groundtruth")
    np.testing.assert_allclose(o.pos_w_m, est.pos_w_m, atol=1e-5)
    np.testing.assert_allclose(g.pos_w_m, truth.pos_w_m, atol=1e-5)
    np.testing.assert_allclose(g.rate_b_rad_s, truth.rate_b_rad_s, atol=1e-6)
    assert g.attrs["source"] == "vehicle_local_position_groundtruth[0]"
    assert g.attrs["attitude_source"] == "vehicle_attitude_groundtruth[0]"
    assert o.attrs["attitude_source"] == "vehicle_attitude[0]"
    assert "odometry_groundtruth_att" in f.streams


def test_real_sitl_groundtruth(real):
    f = load(real("ulog/px4_sitl_tagged_defaultparams_sample.ulg"))
    g, o = f.get("odometry_groundtruth"), f.odometry
    assert g.attrs["source"] == "vehicle_local_position_groundtruth[0]" and g.rate_b_rad_s is None
    assert len(g) == 540 and len(f.get("odometry_groundtruth_att")) == 1078
    pg = np.stack([np.interp(o.t_s, g.t_s, g.pos_w_m[:, j]) for j in range(3)], 1)
    assert np.max(np.abs(o.pos_w_m - pg)) < 0.1  # the estimate tracks the simulator's truth
    q = rot.slerp(o.t_s, g.t_s, g.q_wb)
    assert np.min(np.abs(np.sum(q * o.q_wb, axis=1))) > 0.999
    assert any("vehicle_global_position_groundtruth" in n for n in f.meta.report["notes"])


def _accel_truth(t: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(3 * t), np.cos(2 * t), 9.81 + 0.5 * np.sin(t)], 1)


def test_sensor_combined_accel_at_its_relative_stamp(tmp_path):
    """Accel sampled 1.5 ms after the gyro (one row without an accel sample): interpolated to the gyro stamps."""
    t = np.arange(0.0, 4.0, 0.004)
    rel = np.full(t.size, 1500, dtype=np.int64)
    rel[500] = 2147483647
    gyro = np.stack([np.sin(t), np.cos(t), 0 * t], 1)
    flight = Flight(FlightMeta(t0_ns=T0_NS), {"imu": Imu(t, gyro_b_rad_s=gyro,
                                                          accel_b_m_s2=_accel_truth(t + rel * 1e-6))})
    f = load(write_ulog(tmp_path / "rel.ulg", flight, accel_relative_us=rel))
    imu = f.imu
    t_s = imu.t_s + (f.meta.t0_ns - T0_NS) * 1e-9
    np.testing.assert_allclose(t_s, t[1:], atol=1e-6)  # the first gyro sample precedes every accel sample
    np.testing.assert_allclose(imu.gyro_b_rad_s, gyro[1:], atol=1e-6)
    np.testing.assert_allclose(imu.accel_b_m_s2, _accel_truth(t[1:]), atol=2e-5)
    assert imu.attrs["accel_offset_us_median"] == 1500.0
    rep = f.meta.report
    assert any("accelerometer_timestamp_relative (median 1500 us, 1 row(s)" in c for c in rep["conversions"])
    assert rep["skipped_reasons"]["sensor_combined: no accelerometer sample (accelerometer_timestamp_relative "
                                  "invalid)"] == 1


def test_sensor_combined_accel_gap_drops_gyro_rows(tmp_path):
    t = np.arange(0.0, 2.0, 0.004)
    rel = np.zeros(t.size, dtype=np.int64)
    rel[100:110] = 2147483647
    rel[0] = 10  # not all zero
    flight = Flight(FlightMeta(t0_ns=T0_NS), {"imu": Imu(t, gyro_b_rad_s=np.zeros((t.size, 3)),
                                                          accel_b_m_s2=_accel_truth(t))})
    f = load(write_ulog(tmp_path / "gap.ulg", flight, accel_relative_us=rel))
    assert len(f.imu) == t.size - 1 - 10
    assert f.meta.report["skipped_reasons"]["sensor_combined: gyro sample in a gap of the accelerometer"] == 10


def test_format_sizes_refuse_what_pyulog_cannot_decode():
    """Formats pyulog would fail on (or recurse forever in) make their topic undecodable instead."""
    from qlog.io.px4.frame import format_sizes
    ts = ("uint64_t", 0, "timestamp")
    assert format_sizes({"a": [ts, ("float", 0, "x"), ("float", 0, "x")]}, "a") == "its format repeats a field name"
    assert "cycle" in format_sizes({"a": [ts, ("a", 0, "y")]}, "a")
    assert "no uint64_t timestamp" in format_sizes({"a": [("uint32_t", 0, "timestamp")]}, "a")
    assert "'b' is not defined" in format_sizes({"a": [ts, ("b", 1, "y")]}, "a")
    # trailing top-level padding is optional in the data (pyulog strips it), nested types count in full
    assert format_sizes({"a": [ts, ("b", 2, "y"), ("uint8_t", 3, "_padding0")], "b": [("float", 0, "z")]},
                        "a") == (16, 19)
