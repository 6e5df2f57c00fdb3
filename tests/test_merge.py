"""merge_flights: an SD log and a ROS recording of one simulated flight on one clock."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from qlog import rotations as rot
from qlog.app.summary import describe
from qlog.errors import QlogError
from qlog.flight import Flight, FlightMeta, Imu, Odometry
from qlog.io import load
from qlog.io.ros.writers import write_mcap, write_rosbag1
from qlog.io.store import load_flight, save_flight
from qlog.sim import simulate
from qlog.sync.align import AlignmentError, summarize_alignment
from qlog.sync.merge import merge_flights
from qlog.timebase import unmap_time
from qlog.units import GRAVITY_W_M_S2

OFFSET_S, DRIFT, END_S = 3.7123457, 40e-6, 37.5
UNIX_T0_NS = 1_731_234_567_890_123_456


def recorder2(flight: Flight, with_imu: bool) -> Flight:
    """Odometry (100 Hz) and optionally a 250 Hz IMU topic, stamped by a unix clock 40 ppm slow."""
    od = flight.odometry.window(OFFSET_S, END_S)
    streams = {"odometry": dataclasses.replace(od, t_s=unmap_time(od.t_s, OFFSET_S, DRIFT))}
    if with_imu:
        imu = flight.imu.window(OFFSET_S, END_S)
        g, a = (sosfiltfilt(butter(6, 80.0, fs=2000.0, output="sos"), x, axis=0)[::8]
                for x in (imu.gyro_b_rad_s, imu.accel_b_m_s2))
        streams["imu"] = Imu(unmap_time(imu.t_s[::8], OFFSET_S, DRIFT), gyro_b_rad_s=g, accel_b_m_s2=a)
    return Flight(FlightMeta(t0_ns=UNIX_T0_NS, clock="unix"), streams)


@pytest.fixture(scope="module")
def sim():
    return simulate("figure8", duration_s=40, seed=5)


@pytest.fixture(scope="module")
def files(sim, tmp_path_factory):
    out = tmp_path_factory.mktemp("two_recorders")
    sim.save(out, format="sdlog")
    write_mcap(recorder2(sim.flight, with_imu=True), out / "onboard.mcap")
    write_rosbag1(recorder2(sim.flight, with_imu=False), out / "mocap.bag")
    return out


@pytest.fixture(scope="module")
def sd(files):
    return load(files / "flight.bin", vehicle=files / "vehicle.toml")


@pytest.fixture(scope="module")
def mcap(files):
    return load(files / "onboard.mcap")


@pytest.fixture(scope="module")
def merged(sd, mcap):
    return merge_flights([mcap, sd])  # the SD log has the fastest IMU: it becomes the primary


def test_sd_log_and_mcap_become_one_flight_on_the_sd_clock(sim, sd, mcap, merged):
    assert mcap.meta.t0_ns - sd.meta.t0_ns > 1e18
    assert set(merged.streams) == {"imu", "motors", "imu_2", "odometry"}
    assert merged.imu is not None and merged.imu.rate_hz == pytest.approx(2000.0)
    assert merged.streams["imu_2"].rate_hz == pytest.approx(250.0, rel=1e-3)
    assert (merged.meta.t0_ns, merged.meta.clock) == (sd.meta.t0_ns, sd.meta.clock)
    truth = sim.flight.odometry.window(OFFSET_S, END_S).t_s  # SD t_s is the sim's time
    assert np.max(np.abs(merged.odometry.t_s - truth)) < 0.5e-3
    assert merged.meta.report["merge"]["flights"][1]["streams"] == {"imu": "imu_2", "odometry": "odometry"}


def test_sources_record_offset_and_alignment(sd, merged):
    first, second = merged.meta.sources
    assert first.format == "sdlog" and first.alignment["method"] == "reference" and first.offset_s == 0.0
    assert second.format == "mcap" and second.alignment["method"] == "cross-correlation"
    assert second.offset_s == second.alignment["offset_s"]
    assert second.alignment["drift_ppm"] == pytest.approx(1e6 * DRIFT, abs=5.0)
    d = json.loads(json.dumps(second.to_dict(), allow_nan=False))
    assert {"peak_ncc", "lobe_width_ms", "confidence", "signals", "source_t0_ns"} <= set(d["alignment"])
    assert describe(merged)["sources"][1]["alignment"]["method"] == "cross-correlation"
    line = summarize_alignment(second.alignment)
    assert line.startswith("aligned by cross-correlation: offset +3.71") and "ppm" in line and "lobe" in line
    assert summarize_alignment(first.alignment) == "clock reference"


def _residuals(f: Flight) -> tuple[float, float]:
    """RMS (rate rad/s, body-z specific force m/s^2) of odometry against the IMU, both low-passed at 5 Hz."""
    od, imu = f.odometry, f.imu
    lp = lambda x, fs: sosfiltfilt(butter(4, 5.0, fs=fs, output="sos"), x, axis=0)
    force = lp(rot.rotate_inverse(od.q_wb, np.gradient(od.vel_w_m_s, od.t_s, axis=0) - GRAVITY_W_M_S2), 100.0)
    at = lambda x: np.column_stack([np.interp(od.t_s, imu.t_s, c) for c in lp(x, 2000.0).T])
    k = slice(100, -100)
    return (float(np.sqrt(np.mean((lp(od.rate_b_rad_s, 100.0) - at(imu.gyro_b_rad_s))[k] ** 2))),
            float(np.sqrt(np.mean((force - at(imu.accel_b_m_s2))[k, 2] ** 2))))


def test_merged_odometry_agrees_with_the_sd_logs_imu(sd, mcap, merged):
    rate, force = _residuals(merged)
    assert rate < 3e-3 and force < 0.1
    late = merged.with_streams(odometry=merged.odometry.shifted(0.02))
    assert _residuals(late)[0] > 3 * rate
    bad_rate, bad_force = _residuals(merge_flights([sd, mcap], align="none"))
    assert bad_rate > 30 * rate and bad_force > 3 * force


def test_rosbag1_merges_too(sim, files, sd):
    m = merge_flights([sd, load(files / "mocap.bag")])
    truth = sim.flight.odometry.window(OFFSET_S, END_S).t_s
    assert m.meta.sources[1].format == "rosbag1"
    assert np.max(np.abs(m.odometry.t_s - truth)) < 0.5e-3


def test_align_none_keeps_each_clock_and_says_so(sd, mcap):
    m = merge_flights([sd, mcap], align="none")
    np.testing.assert_array_equal(m.odometry.t_s, mcap.odometry.t_s)
    assert m.meta.sources[1].alignment["method"] == "none" and m.meta.sources[1].offset_s == 0.0
    assert any(i.kind == "unaligned" for i in m.meta.issues)


def test_given_offset_and_absolute_clock(sd, mcap):
    m = merge_flights([sd, mcap], align=3.5)
    np.testing.assert_allclose(m.odometry.t_s, mcap.odometry.t_s + 3.5, rtol=0, atol=1e-9)
    assert m.meta.sources[1].alignment["method"] == "given"
    assert merge_flights([sd, mcap], align="3.5").meta.sources[1].offset_s == 3.5
    c = merge_flights([sd, mcap], align="clock")
    assert c.meta.sources[1].offset_s == pytest.approx((mcap.meta.t0_ns - sd.meta.t0_ns) / 1e9)


def test_refuses_to_merge_flights_that_do_not_match(sd):
    hover = simulate("hover", duration_s=12, seed=7).flight
    other = Flight(FlightMeta(t0_ns=UNIX_T0_NS), {"odometry": hover.odometry})
    with pytest.raises(AlignmentError) as e:
        merge_flights([sd, other])
    assert isinstance(e.value, QlogError) and "cannot align" in str(e.value)


def test_saved_merged_flight_keeps_the_alignment(merged, tmp_path):
    back = load_flight(save_flight(merged, tmp_path / "merged.qlog"))
    assert back.meta.sources == merged.meta.sources
    assert set(back.streams) == set(merged.streams)


def test_stream_names_keep_the_plain_name_on_the_fastest_copy():
    def imu(rate, n=50):
        t = np.arange(n) / rate
        return Imu(t, gyro_b_rad_s=np.zeros((n, 3)))

    a = Flight(FlightMeta(name="a"), {"imu": imu(100.0), "imu_2": imu(50.0)})
    b = Flight(FlightMeta(name="b"), {"imu": imu(400.0), "odometry": Odometry(np.arange(3.0), pos_w_m=np.zeros((3, 3)))})
    m = merge_flights([a, b], align=0.0, primary=0)
    assert m.imu.rate_hz == pytest.approx(400.0) and m.streams["imu_1"].rate_hz == pytest.approx(100.0)
    assert m.streams["imu_2"].rate_hz == pytest.approx(50.0) and "odometry" in m.streams
    assert [s.path for s in m.meta.sources] == ["a", "b"]
    assert merge_flights([a]) is a


def test_sources_of_an_already_merged_flight_get_the_composed_offset():
    def flight(name):
        t = np.arange(20) * 0.1
        return Flight(FlightMeta(name=name), {"imu": Imu(t, gyro_b_rad_s=np.zeros((20, 3)))})

    inner = merge_flights([flight("b"), flight("c")], align=1.0, primary=0)
    outer = merge_flights([flight("a"), inner], align=2.0, primary=0)
    assert [(s.path, s.offset_s) for s in outer.meta.sources] == [("a", 0.0), ("b", 2.0), ("c", 3.0)]
    assert outer.meta.sources[2].alignment["via"]["offset_s"] == 1.0
    assert set(outer.streams) == {"imu", "imu_2", "imu_2_1"}


def test_bad_arguments(sd, mcap):
    with pytest.raises(ValueError, match="align"):
        merge_flights([sd, mcap], align="magic")
    with pytest.raises(ValueError, match="offsets"):
        merge_flights([sd, mcap], align=[1.0, 2.0])
    with pytest.raises(ValueError, match="primary"):
        merge_flights([sd, mcap], primary=2)
    with pytest.raises(ValueError):
        merge_flights([])
