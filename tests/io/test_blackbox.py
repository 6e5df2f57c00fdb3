"""Betaflight blackbox importer: a written log with known values, every real log, damage, a second decoder."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qlog.errors import FormatError, QlogError
from qlog.flight import Flight
from qlog.io import ImportOptions, detect, load
from qlog.io.blackbox import decode as dec
from qlog.io.blackbox import header as bh
from qlog.io.blackbox import reader as bb

BF = "betaflight/"
BF420 = BF + "bf420_kakutef7_AR8_1khz_LOG00037.BFL"
BF428 = BF + "bf428_aikonf7_Gecko_500hz_btfl_002.bbl"
MULTI = BF + "bf428_aikonf7_Gecko_multilog_btfl_all.bbl"
THREE = BF + "bf429_mambaf722_RomaF5_250hz_3flights_btfl_001.bbl"
TINY = BF + "bf429_mambaf722_RomaF5_3logs_btfl_002.bbl"


# --- a tiny encoder for written logs with known values ------------------------------------------------------

def _uvb(v: int) -> bytes:
    v &= 0xFFFFFFFF
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _svb(v: int) -> bytes:
    return _uvb((v << 1) ^ (v >> 31))


def _tag8_8svb(vals: list[int]) -> bytes:
    head = sum(1 << i for i, v in enumerate(vals) if v)
    return bytes([head]) + b"".join(_svb(v) for v in vals if v)


def _tag2_3s32(vals: list[int]) -> bytes:
    """Selector 3 (8/16/24/32-bit fields) for any values, selector 0 when all fit in 2 bits."""
    if all(-2 <= v <= 1 for v in vals):
        return bytes([(0 << 6) | ((vals[0] & 3) << 4) | ((vals[1] & 3) << 2) | (vals[2] & 3)])
    lead, body = 0xC0, b""
    for i, v in enumerate(vals):
        size = 0 if -128 <= v < 128 else 1 if -32768 <= v < 32768 else 3
        lead |= size << (2 * i)
        body += (v & 0xFFFFFFFF).to_bytes(4, "little")[:(1, 2, 3, 4)[size]]
    return bytes([lead]) + body


def _tag8_4s16(vals: list[int]) -> bytes:
    """Data version 2, 8- and 16-bit fields only (byte-aligned)."""
    sel, body = 0, b""
    for i, v in enumerate(vals):
        if v == 0:
            continue
        if -128 <= v < 128:
            sel |= 2 << (2 * i)
            body += bytes([v & 0xFF])
        else:
            sel |= 3 << (2 * i)
            body += (v & 0xFFFF).to_bytes(2, "big")
    return bytes([sel]) + body


FIELDS = ["loopIteration", "time", "gyroADC[0]", "gyroADC[1]", "gyroADC[2]", "accSmooth[0]", "accSmooth[1]",
          "accSmooth[2]", "motor[0]", "motor[1]", "motor[2]", "motor[3]"]


def write_blackbox(path, gyro_dps: np.ndarray, acc_lsb: np.ndarray, motors: np.ndarray, t0_us: int = 5_000_000,
                   dt_us: int = 1000, i_interval: int = 4, logs: int = 1, garbage_at: int | None = None,
                   restart: bool = False) -> None:
    """A Betaflight-like log: I-frames (signed/unsigned VB, minmotor + motor[0] predictors) every i_interval
    frames, P-frames (increment, straight line, previous; tag8_8svb, tag2_3s32, tag8_4s16 encodings)."""
    header = [
        "Product:Blackbox flight data recorder by Nicholas Sherlock", "Data version:2",
        "Field I name:" + ",".join(FIELDS), "Field I signed:0,0,1,1,1,1,1,1,0,0,0,0",
        "Field I predictor:0,0,0,0,0,0,0,0,11,5,5,5", "Field I encoding:1,1,0,0,0,0,0,0,1,0,0,0",
        "Field P predictor:6,2,1,1,1,1,1,1,1,1,1,1", "Field P encoding:9,0,7,7,7,6,6,6,8,8,8,8",
        "Firmware type:Cleanflight", "Firmware revision:Betaflight 4.2.0 (test) STM32F745", "Craft name:TEST",
        f"I interval:{i_interval}", "P interval:1", "gyro_scale:0x3f800000", "motorOutput:158,2047",
        "acc_1G:2048", "motor_pwm_protocol:7", "motor_poles:14", "debug_mode:0", "looptime:1000",
        "pid_process_denom:1", "minthrottle:1070", "vbatref:420",
    ]
    out = bytearray()
    n = len(gyro_dps)
    for k in range(logs):
        out += b"".join(f"H {h}\n".encode() for h in header)
        prev = prev2 = None
        for i in range(n):
            row = [int(x) for x in (i, t0_us + (0 if restart else k * 100_000_000) + i * dt_us, *gyro_dps[i],
                                    *acc_lsb[i], *motors[i])]
            if i % i_interval == 0:
                out += b"I" + _uvb(row[0]) + _uvb(row[1]) + b"".join(_svb(v) for v in row[2:8])
                out += _uvb(row[8] - 158) + b"".join(_svb(v - row[8]) for v in row[9:12])
                prev = prev2 = row
            else:
                d = [row[j] - prev[j] for j in range(12)]
                line = row[1] - (2 * prev[1] - prev2[1])
                out += b"P" + _svb(line) + _tag2_3s32(d[2:5]) + _tag8_8svb(d[5:8]) + _tag8_4s16(d[8:12])
                prev2, prev = prev, row
            if garbage_at is not None and i == garbage_at:
                out += b"\x07\x07\x07"
        out += b"E\xff" + b"End of log\x00"
    path.write_bytes(bytes(out))


def _signals(n: int = 400, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    gyro = np.stack([200 * np.sin(t / 20), -150 * np.cos(t / 33), 40 * np.sin(t / 7)], 1).astype(int)
    gyro += rng.integers(-3, 4, gyro.shape)
    acc = np.stack([50 * np.sin(t / 9), -80 * np.ones(n), 2048 + 300 * np.sin(t / 15)], 1).astype(int)
    motors = (900 + 700 * np.abs(np.sin(t[:, None] / 40 + np.arange(4)))).astype(int)
    motors[:5] = 48  # disarmed/idle below motorOutput[0]: encoded as a negative unsigned I-frame value
    return gyro, acc, motors


def test_written_log_round_trip(tmp_path):
    gyro, acc, motors = _signals()
    p = tmp_path / "LOG00001.TXT"
    write_blackbox(p, gyro, acc, motors)
    assert bb.detect(p) and detect(p) == "blackbox"
    for use_numba in (True, False):
        data = p.read_bytes()
        (s, e), = bh.split_logs(data)
        h = bh.parse_header(data, s, e)
        r = dec.run(data[h.data_start:e], *bh.plan(h), use_numba=use_numba)
        m = r["main"]
        assert m.shape == (400, 12)
        np.testing.assert_array_equal(m[:, 2:5], gyro)
        np.testing.assert_array_equal(m[:, 5:8], acc)
        np.testing.assert_array_equal(m[:, 8:12], motors)
        np.testing.assert_array_equal(m[:, 1], 5_000_000 + 1000 * np.arange(400))
        assert r["stats"][dec.END_MARKER] == 1 and r["stats"][dec.CORRUPT] == 0
    f = bb.read(p, ImportOptions())
    np.testing.assert_allclose(f.imu.gyro_b_rad_s, np.deg2rad(gyro), rtol=1e-12)
    np.testing.assert_allclose(f.imu.accel_b_m_s2, acc * 9.81 / 2048)
    np.testing.assert_allclose(f.motors.command_norm, np.clip((motors - 48) / 1999, 0, 1))
    assert f.imu.attrs["role"] == "filtered" and f.meta.t0_ns == 5_000_000_000
    assert f.meta.params["Craft name"] == "TEST" and f.meta.params["motorOutput"] == [158, 2047]
    assert f.meta.report["status"] == "complete" and len(f.meta.segments) == 1 and f.meta.segments[0] == pytest.approx((0.0, 0.399))


def test_written_log_damage_and_reboot(tmp_path):
    gyro, acc, motors = _signals(200)
    p = tmp_path / "dump.bfl"
    write_blackbox(p, gyro, acc, motors, logs=2, garbage_at=50, restart=True)
    f = bb.read(p, ImportOptions())
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"]
    assert rep["skipped_reasons"]  # the frames between the damage and the next I-frame
    (_, b0), (a1, _) = f.meta.segments
    assert a1 == pytest.approx(b0 + bb.LOG_GAP_S, abs=1e-6)  # log 2 restarts the clock: shifted after log 1
    assert any("restarts the clock" in n for n in rep["notes"])
    assert np.all(np.diff(f.imu.t_s) > 0)
    assert len(f.imu) < 400 and len(f.imu) > 380
    one = bb.read(p, ImportOptions(extra={"log_index": 2}))
    assert len(one.meta.segments) == 1 and 2 * len(one.imu) == len(f.imu)
    with pytest.raises(QlogError, match="log_index 3"):
        bb.read(p, ImportOptions(extra={"log_index": 3}))


# --- the real logs ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("rel, kept, durations, rate", [
    (BF420, [1], [17.0], 1000.0),
    (BF428, [1], [133.8], 500.0),
    (THREE, [1, 2, 3], [65.9, 89.0, 130.0], 250.0),
    (TINY, [1, 2, 3], [4.5, 0.1, 46.6], 250.0),
])
def test_real_logs(real, rel, kept, durations, rate):
    f = load(real(rel))
    logs = f.meta.report["logs"]
    assert [x["index"] for x in logs if x["kept"]] == kept
    assert [round(x["duration_s"], 1) for x in logs if x["kept"]] == durations
    assert len(f.meta.segments) == len(kept)
    for name in ("imu", "motors", "thrust", "battery"):
        assert f.streams[name].rate_hz == pytest.approx(rate, rel=1e-3)
    assert f.motors.n_rotors == 4 and f.motors.attrs["rpm_source"] == "commanded"
    assert "motors.rpm" in f.meta.report["unavailable"]
    g = np.abs(f.imu.gyro_b_rad_s).max()
    assert 0.3 < g < np.deg2rad(2000)
    # on the ground at arming: +1 g on FLU z
    a0 = f.imu.accel_b_m_s2[: int(0.2 * rate)].mean(0)
    assert a0[2] == pytest.approx(9.81, abs=0.8) and np.all(np.abs(a0[:2]) < 1.5)
    assert f.meta.report["status"] == "complete"


def test_bf420_pre_filter_gyro_and_params(real):
    f = load(real(BF420))
    p = f.meta.params
    assert p["Firmware revision"].startswith("Betaflight 4.2.0") and p["Craft name"] == "AR8"
    assert p["debug_mode"] == 6 and p["debug_mode_name"] == "GYRO_SCALED"
    assert "motor_poles" not in p  # Betaflight 4.2 does not log it (4.3+ does, with eRPM fields)
    assert p["gyro_rpm_notch_harmonics"] == 3 and p["dshot_bidir"] == 1
    assert p["rpm_filter"] == {"harmonics": 3, "q": 800, "min_hz": 100, "lpf_hz": 150}
    assert p["dyn_notch_min_hz"] == 125 and p["dyn_notch_max_hz"] == 350 and p["gyro_lowpass_hz"] == 200
    assert p["looptime"] == 125 and p["P interval"] == 8 and p["gyro_scale"] == 1.0
    assert f.imu.attrs["role"] == "raw" and "GYRO_SCALED" in f.imu.attrs["source"]
    filt = f.streams["imu_filtered"]
    assert filt.attrs["role"] == "filtered" and len(filt) == len(f.imu) == 16774
    r = [np.corrcoef(f.imu.gyro_b_rad_s[:, j], filt.gyro_b_rad_s[:, j])[0, 1] for j in range(3)]
    assert min(r) > 0.95 and max(r) < 0.999
    cmd = f.motors.command_norm
    assert cmd.min() == pytest.approx((157 - 48) / 1999, abs=1e-9) and cmd.max() == 1.0


def test_multilog_flash_dump(real):
    f = load(real(MULTI))
    logs = f.meta.report["logs"]
    assert len(logs) == 44
    kept = [x for x in logs if x["kept"]]
    assert [x["index"] for x in kept] == [1, 4, 12, 16, 28, 33, 35]
    big = next(x for x in kept if x["index"] == 4)
    assert big["frames"] == 72455 and big["duration_s"] == pytest.approx(145.5, abs=0.1)
    bad = [x for x in logs if not x["kept"]]
    assert all(x["reason"] for x in bad)
    assert sum("logging paused" in x["reason"] for x in bad) == 36
    assert "header only" in logs[43]["reason"]
    # the dump ends inside log 44's header (erased flash follows): the file is cut
    assert f.meta.report["status"] == "truncated" and f.meta.report["truncated_tail_bytes"] == 4096
    notes = " ".join(f.meta.report["notes"])
    assert "log(s) 2-3, 5-11" in notes and "logging paused" in notes
    assert f.imu.rate_hz == pytest.approx(500.0)
    one = load(real(MULTI), log_index=4)
    assert len(one.imu) == 72455 and len(one.meta.segments) == 1
    with pytest.raises(QlogError, match="log 2 holds no usable data"):
        load(real(MULTI), log_index=2)


def test_against_orangebox(real):
    """A second decoder: orangebox agrees on every field of every frame it decodes on its own clock
    (it mishandles the LOGGING_RESUME event that starts the bf428 logs, so those are not compared)."""
    orangebox = pytest.importorskip("orangebox")
    path = real(TINY)
    parser = orangebox.Parser.load(str(path))
    data = path.read_bytes()
    for li in (1, 3):
        parser.set_log_index(li)
        ob = np.array([fr.data[:38] for fr in parser.frames()], dtype=np.int64)
        s, e = bh.split_logs(data)[li - 1]
        h = bh.parse_header(data, s, e)
        ours = dec.run(data[h.data_start:e], *bh.plan(h))["main"]
        assert ours.shape == ob.shape
        np.testing.assert_array_equal(ours, ob)


def test_python_fallback_matches_numba(real):
    data = real(TINY).read_bytes()
    s, e = bh.split_logs(data)[0]
    h = bh.parse_header(data, s, e)
    plan = bh.plan(h)
    a = dec.run(data[h.data_start:e], *plan, use_numba=True)
    b = dec.run(data[h.data_start:e], *plan, use_numba=False)
    for k in ("main", "slow", "events", "stats"):
        np.testing.assert_array_equal(a[k], b[k])


def test_detect_by_content(real, tmp_path):
    p = tmp_path / "flight.dat"
    p.write_bytes(real(TINY).read_bytes()[:20000])
    assert detect(p) == "blackbox"
    q = tmp_path / "other.bbl"
    q.write_bytes(b"H Product:Something else\n" + bytes(100))
    assert not bb.detect(q)
    r = tmp_path / "empty_header.bbl"
    r.write_bytes(bh.LOG_START + b"H Data version:2\n")
    with pytest.raises(FormatError, match="header only"):
        bb.read(r, ImportOptions())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(200, 30000), flips=st.lists(st.tuples(st.integers(0, 29999), st.integers(0, 255)),
                                                     max_size=8))
def test_fuzz_truncation_and_corruption(real, tmp_path, cut, flips):
    raw = bytearray(real(TINY).read_bytes()[:30000])
    for pos, val in flips:
        raw[pos] = val
    p = tmp_path / "fuzz.bbl"
    p.write_bytes(bytes(raw[:cut]))
    try:
        f = bb.read(p, ImportOptions())
    except QlogError:
        return
    assert isinstance(f, Flight)
    for s in f.streams.values():
        assert np.all(np.diff(s.t_s) > 0)
    assert f.meta.report["status"] in ("complete", "truncated", "malformed")


# --- damaged headers (issue 12) -----------------------------------------------------------------------------

def _damage(data: bytes, needle: bytes, k: int, xor: int = 0x20) -> bytes:
    b = bytearray(data)
    b[data.index(needle) + k] ^= xor
    return bytes(b)


@pytest.mark.parametrize("needle, k", [(b"H Field I name:", 4), (b"H Field I name:", 0), (b"H Field I name:", 14),
                                       (b"loopIteration,", 3), (b"H Data version:", 3), (b"H Product:", 5)])
def test_damaged_first_header_is_malformed_and_recovered(real, tmp_path, needle, k):
    """One damaged byte in log 1's header: every row still recovered (repaired line, or log 2's definitions),
    the damaged line reported as lost bytes."""
    ref = load(real(TINY))
    p = tmp_path / "damaged.bbl"
    p.write_bytes(_damage(real(TINY).read_bytes(), needle, k))
    f = load(p)
    rep = f.meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"][0]["start"] < 4000
    assert len(f.imu) == len(ref.imu) == 12789
    np.testing.assert_array_equal(f.imu.gyro_b_rad_s, ref.imu.gyro_b_rad_s)


def test_unrecoverable_header_loses_the_log_data(tmp_path):
    gyro, acc, motors = _signals(100)
    p = tmp_path / "one.bbl"
    write_blackbox(p, gyro, acc, motors, logs=2)
    data = p.read_bytes()
    bad = data.replace(b"H Field I name:loopIteration", b"H Field I name:loopIteratiXn", 1)
    bad = bad.replace(b"H Field I name:loopIteration", b"H Field I name:loopIteratiYn", 1)  # both logs
    p.write_bytes(bad)
    with pytest.raises(FormatError, match="main fields start with"):
        bb.read(p, ImportOptions())
    p.write_bytes(data.replace(b"H Field I name:loopIteration", b"H Field I name:loopIteratiXn", 1))
    f = bb.read(p, ImportOptions())  # log 2's header agrees on every other line: its definitions decode log 1
    assert f.meta.report["status"] == "malformed" and len(f.imu) == 200
    assert any("from log 2" in n for n in f.meta.report["notes"])


def test_cut_at_a_frame_boundary_is_truncated(tmp_path):
    gyro, acc, motors = _signals(100)
    p = tmp_path / "cut.bbl"
    write_blackbox(p, gyro, acc, motors)
    data = p.read_bytes()
    p.write_bytes(data[:data.rindex(b"E\xff")])  # the end-of-log event cut off
    rep = bb.read(p, ImportOptions()).meta.report
    assert rep["status"] == "truncated" and "no end-of-log marker" in rep["truncated_reason"]


def test_zero_current_is_unavailable(real):
    f = load(real(BF428))
    assert f.battery.current_a is None
    assert "amperageLatest is zero throughout" in f.meta.report["unavailable"]["battery.current_a"]


def test_false_first_frame_is_retracted(real, tmp_path):
    """A byte of the first I-frame's time damaged: that frame has nothing to be checked against, and must not
    become the reference that rejects every true frame after it (1128 of 1136 rows were lost this way)."""
    data = bytearray(real(TINY).read_bytes())
    first = data.index(b"\nI", 0, 5000) + 1
    data[first + 5] ^= 0x20
    p = tmp_path / "false_start.bbl"
    p.write_bytes(bytes(data))
    f = load(p)
    rep = f.meta.report
    assert rep["status"] == "malformed" and len(f.imu) >= 12789 - 16
    assert any("false first frame" in x["reason"] for x in rep["lost_bytes"])
