"""ArduPilot DataFlash importer: the real logs (modern, legacy TimeMS, truncated batch-sampler, plane), damage."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qlog import rotations as rot
from qlog.errors import FormatError, QlogError
from qlog.flight import Flight
from qlog.io import ImportOptions, detect, load
from qlog.io.dataflash import reader as df

AP = "ardupilot/"
INDOOR = AP + "arducopter368_pixhawk1_quad_indoor_beacons_dataflash-sample-3.bin"
LEGACY = AP + "arducopter33dev_erlepxf_quad_gps_loiter_rtl_legacyTimeMS.bin"
TRUNC = AP + "arducopter462_pixhawk4_quad_truncated80k_backend_log_80k.bin"
PLANE = AP + "arduplane382_px4v4_1s_pymavlink_test.BIN"


def test_modern_copter_log(real):
    f = load(real(INDOOR))
    assert f.meta.report["layout"].startswith("DataFlash, TimeUS")
    assert f.imu.rate_hz == pytest.approx(25.0, rel=0.02) and f.streams["imu_2"].rate_hz == pytest.approx(25.0, rel=0.02)
    for name in ("motors", "odometry", "odometry_att", "thrust", "battery"):
        assert f.streams[name].rate_hz == pytest.approx(10.0, rel=0.05), name
    assert f.imu.duration_s == pytest.approx(125.1, abs=0.1)
    assert f.motors.n_rotors == 4 and f.motors.attrs["motor_channels"] == "SERVOn_FUNCTION 33-40"
    assert "RC3_MIN/MAX" in f.motors.attrs["pwm_range"]  # MOT_PWM_MIN/MAX are 0 in this log
    assert f.odometry.attrs["source"] == "XKF1"
    assert "motors.rpm" in f.meta.report["unavailable"]
    # two take-offs, from the land detector's events
    assert f.meta.report["segmentation"]["method"] == "landed state" and len(f.meta.segments) == 2
    a, b = f.meta.segments[0]
    w = (f.odometry.t_s > a + 5) & (f.odometry.t_s < b - 5)
    assert f.odometry.pos_w_m[w, 2].max() > 0.8  # ENU up: airborne between take-off and landing
    assert f.meta.params["FRAME_CLASS"] == 1 and f.meta.params["info"]["firmware"].startswith("ArduCopter V3.6.8")


def test_legacy_timems_log(real):
    f = load(real(LEGACY))
    rep = f.meta.report
    assert "legacy TimeMS" in rep["time_source"] and f.imu.attrs["time_field"] == "TimeMS"
    assert f.imu.rate_hz == pytest.approx(50.0, rel=0.02)
    assert f.odometry.attrs["source"] == "EKF1" and f.odometry.rate_hz == pytest.approx(10.0, rel=0.05)
    assert f.motors.attrs["source"] == "RCOU Ch1,Ch2,Ch3,Ch4" and f.motors.rate_hz == pytest.approx(10.0, rel=0.05)
    assert f.thrust.attrs["source"] == "CTUN ThrOut / 1000"
    assert f.duration_s == pytest.approx(257.9, abs=0.2)  # boot ms, not the GPS-week TimeMS
    assert f.meta.t0_ns == 20_664_000_000
    assert "battery" in rep["unavailable"]  # CURR.Volt 0: no voltage sensor
    assert len(f.meta.segments) >= 1 and rep["segmentation"]["method"] == "landed state"
    # GPS loiter flight: it climbs
    assert np.ptp(f.odometry.pos_w_m[:, 2]) > 5


def test_truncated_batch_sampler_log(real):
    f = load(real(TRUNC))
    rep = f.meta.report
    assert rep["status"] == "truncated" and rep["truncated_tail_bytes"] > 0 and not rep["lost_bytes"]
    raw = f.streams["imu_raw"]
    assert len(raw) == 18 * 32 and raw.attrs["batches"] == 1
    assert raw.rate_hz == pytest.approx(2000.3, abs=0.5) and raw.attrs["sample_rate_hz"] == pytest.approx(2000.3, abs=0.1)
    assert raw.accel_b_m_s2 is None and raw.gyro_b_rad_s is not None
    assert f.imu.rate_hz == pytest.approx(25.0, rel=0.05)
    assert f.meta.params["INS_HNTCH_MODE"] == 1 and "INS_HNTCH_FREQ" in f.meta.params
    assert f.meta.params["info"]["firmware"].startswith("ArduCopter V4.6.2")
    # frames: on the ground, level: +1 g on FLU z; the batch gyro agrees in sign with the IMU gyro
    acc = f.imu.accel_b_m_s2.mean(0)
    assert acc[2] == pytest.approx(9.76, abs=0.2) and np.all(np.abs(acc[:2]) < 1.5)
    g_imu, g_raw = f.imu.gyro_b_rad_s.mean(0), raw.gyro_b_rad_s.mean(0)
    assert np.sign(g_raw[0]) == np.sign(g_imu[0]) and abs(g_raw[0] - g_imu[0]) < 0.003
    # ATT yaw 99.2 deg (NED heading, clockwise from north) -> ENU yaw 90 - 99.2 deg
    yaw = rot.to_euler_zyx(f.streams["odometry_att"].q_wb)[0, 2]
    assert np.degrees(yaw) == pytest.approx(90 - 99.18, abs=0.1)
    assert f.motors.attrs["pwm_range"].startswith("1120-1920")


def test_plane_snippet(real):
    f = load(real(PLANE))
    assert f.imu.rate_hz == pytest.approx(50.0, rel=0.02) and f.odometry.attrs["source"] == "NKF1"
    assert "motors" not in f.streams and "motors" in f.meta.report["unavailable"]
    assert f.meta.report["status"] == "truncated"
    assert f.meta.params["info"]["firmware"].startswith("ArduPlane V3.8.2")


def test_detect_by_content(real, tmp_path):
    p = tmp_path / "log.dat"
    p.write_bytes(real(TRUNC).read_bytes())
    assert detect(p) == "dataflash" and df.detect(p)
    q = tmp_path / "x.bin"
    q.write_bytes(b"\xa3\x95\x81" + bytes(200))
    assert not df.detect(q)
    with pytest.raises(FormatError, match="not a DataFlash log"):
        df.read(q, ImportOptions())


def test_damage_in_the_middle_is_reported(real, tmp_path):
    raw = bytearray(real(TRUNC).read_bytes())
    raw[60000:60400] = bytes(400)
    p = tmp_path / "damaged.bin"
    p.write_bytes(bytes(raw))
    f = load(p)
    assert f.meta.report["status"] == "malformed"
    lost = f.meta.report["lost_bytes"][0]
    assert lost["start"] <= 60000 + 200 and lost["end"] >= 60400


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(100, 81920), flips=st.lists(st.tuples(st.integers(0, 81919), st.integers(0, 255)),
                                                    max_size=8))
def test_fuzz_truncation_and_corruption(real, tmp_path, cut, flips):
    raw = bytearray(real(TRUNC).read_bytes())
    for pos, val in flips:
        raw[pos] = val
    p = tmp_path / "fuzz.bin"
    p.write_bytes(bytes(raw[:cut]))
    try:
        f = df.read(p, ImportOptions())
    except QlogError:
        return
    assert isinstance(f, Flight)
    for s in f.streams.values():
        assert np.all(np.diff(s.t_s) > 0)


def _boundaries(data: bytes) -> list[int]:
    lengths, pos, out = {0x80: 89}, 0, []
    while pos + 3 <= len(data):
        typ = data[pos + 2]
        if typ == 0x80:
            lengths[data[pos + 3]] = data[pos + 4]
        pos += lengths[typ]
        out.append(pos)
    return out


def test_cut_at_a_message_boundary_while_flying_is_truncated(real, tmp_path):
    data = real(INDOOR).read_bytes()
    ref = load(real(INDOOR))
    assert ref.meta.report["status"] == "complete"  # ends with the DISARMED event
    cut = next(b for b in _boundaries(data) if b >= 0.93 * len(data))
    p = tmp_path / "cut.bin"
    p.write_bytes(data[:cut])
    f = load(p)
    rep = f.meta.report
    assert len(f.imu) < len(ref.imu) and rep["truncated_tail_bytes"] == 0
    assert rep["status"] == "truncated" and "ends while the vehicle is armed" in rep["truncated_reason"]


def test_legacy_log_ends_armed(real):
    rep = load(real(LEGACY)).meta.report
    assert rep["status"] == "truncated" and "ARMED event at t = 30.90 s" in rep["truncated_reason"]


def test_damaged_unit_definition_does_not_lose_the_file(real, tmp_path):
    """Zeroed bytes that cut an FMTU short made pymavlink's indexer fail on the whole file (IndexError):
    the file is re-read without the damaged bytes and the unusable definitions."""
    raw = bytearray(real(TRUNC).read_bytes())
    raw[68271:70388] = bytes(70388 - 68271)
    p = tmp_path / "fmtu.bin"
    p.write_bytes(bytes(raw))
    f = load(p)
    rep = f.meta.report
    assert rep["status"] == "malformed" and any("re-read without the damaged bytes" in n for n in rep["notes"])
    assert len(f.imu) >= 8 and "imu_raw" in f.streams
