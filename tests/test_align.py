"""Clock alignment by content: known offsets and drifts between a simulated SD log and a second recorder."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.signal import decimate

from qlog.clock import shift_flight
from qlog.flight import Battery, Flight, FlightMeta, Imu, Odometry
from qlog.io import load
from qlog.sim import simulate
from qlog.sync.align import AlignmentError, align_flights, chance_std, masked_ncc, observables
from qlog.timebase import unmap_time

OFFSET_S = 3.7123457
"""Sim time at which the second recorder's clock reads 0: it starts 3.7 s after the SD log."""
DRIFT = 40e-6
"""The second recorder's clock runs 40 ppm slow: t_sim = (1 + DRIFT) t_2 + OFFSET_S."""
UNIX_T0_NS = 1_731_234_567_890_123_456


def second_recorder(flight: Flight, t0: float, t1: float, kinds=("odometry",), offset=OFFSET_S,
                    drift=DRIFT) -> Flight:
    """What a second recorder on a unix clock stamps between sim times t0 and t1.

    ``imu`` is decimated x8 (250 Hz) with an anti-alias filter, like a flight controller's IMU topic.
    """
    streams = {}
    if "odometry" in kinds:
        od = flight.odometry.window(t0, t1)
        streams["odometry"] = dataclasses.replace(od, t_s=unmap_time(od.t_s, offset, drift))
    if "imu" in kinds:
        imu = flight.imu.window(t0, t1)
        g, a = (decimate(x, 8, ftype="fir", axis=0, zero_phase=True) for x in (imu.gyro_b_rad_s, imu.accel_b_m_s2))
        streams["imu"] = Imu(unmap_time(imu.t_s[::8][:len(g)], offset, drift), gyro_b_rad_s=g, accel_b_m_s2=a)
    return Flight(FlightMeta(t0_ns=UNIX_T0_NS, clock="unix time", name="recorder2"), streams)


def mapping_error_s(alignment, primary: Flight, sim: Flight, other: Flight) -> float:
    """Largest error of the recovered mapping over the other flight's stamps, s."""
    t = np.concatenate([s.t_s for s in other.streams.values()])
    shift = (primary.meta.t0_ns - sim.meta.t0_ns) / 1e9  # primary t_s = sim t_s - shift
    truth = (1.0 + DRIFT) * t + OFFSET_S - shift
    return float(np.max(np.abs(alignment.map_time(t) - truth)))


@pytest.fixture(scope="module")
def fig8():
    return simulate("figure8", duration_s=60, seed=2)


@pytest.fixture(scope="module")
def sdlog(fig8, tmp_path_factory):
    out = tmp_path_factory.mktemp("fig8")
    fig8.save(out, format="sdlog")
    return load(out / "flight.bin", vehicle=out / "vehicle.toml")


@pytest.fixture(scope="module")
def aligned(fig8, sdlog):
    other = second_recorder(fig8.flight, OFFSET_S, 57.5)
    return align_flights(sdlog, other), other


def test_recovers_offset_and_drift_of_a_later_starting_unix_clock(fig8, sdlog, aligned):
    a, other = aligned
    assert abs(sdlog.meta.t0_ns - other.meta.t0_ns) > 1e18  # unrelated clocks, never compared
    assert mapping_error_s(a, sdlog, fig8.flight, other) < 0.5e-3
    assert abs(a.drift_ppm - 1e6 * DRIFT) < min(5.0, 3.0 * a.details["drift_std_ppm"])
    d = a.details
    assert d["drift_applied"] and d["drift_std_ppm"] < 5.0 and d["offset_std_ms"] < 0.5
    assert {s["pair"] for s in d["signals"]} == {"body_rate", "specific_force", "body_angle"}
    assert d["peak_ncc"] > 0.99 and d["misfit_ratio"] > 10 and d["significance"] > 10 and d["confidence"] > 0.9
    assert 0 < d["lobe_width_ms"] < 5000 and d["overlap_s"] == pytest.approx(57.5 - OFFSET_S, abs=0.5)


def test_alignment_dict_is_json(aligned):
    d = json.loads(json.dumps(aligned[0].to_dict(), allow_nan=False))
    assert d["method"] == "cross-correlation" and d["offset_s"] == pytest.approx(OFFSET_S, abs=1e-3)
    for key in ("drift_ppm", "peak_ncc", "second_ncc", "peak_ratio", "lobe_width_ms", "confidence", "windows"):
        assert key in d


def test_swapping_the_primary_inverts_the_mapping(fig8, sdlog, aligned):
    a, other = aligned
    b = align_flights(other, sdlog)
    t = other.odometry.t_s[::50]
    back = b.map_time(a.map_time(t))
    assert np.max(np.abs(back - t)) < 0.5e-3
    assert b.drift_ppm == pytest.approx(-a.drift_ppm, abs=5.0)


def test_pose_only_motion_capture_is_differentiated(fig8, sdlog):
    other = second_recorder(fig8.flight, OFFSET_S, 57.5)
    od = other.odometry
    other = other.with_streams(odometry=Odometry(od.t_s, pos_w_m=od.pos_w_m, q_wb=od.q_wb))
    a = align_flights(sdlog, other)
    labels = {s["pair"]: s["other"] for s in a.details["signals"]}
    assert labels["body_rate"] == "odometry.d/dt q_wb" and "d2/dt2 pos_w_m" in labels["specific_force"]
    assert mapping_error_s(a, sdlog, fig8.flight, other) < 1e-3


def test_rotor_commands_against_the_other_recorders_accelerometer(fig8):
    motors_only = Flight(fig8.flight.meta, {"motors": fig8.flight.motors})
    other = second_recorder(fig8.flight, OFFSET_S, 57.5, kinds=("imu",))
    a = align_flights(motors_only, other)
    assert [s["pair"] for s in a.details["signals"]] == ["thrust~specific_force_z"]
    assert mapping_error_s(a, motors_only, fig8.flight, other) < 1e-3


def test_without_drift_estimation_the_offset_is_the_overlap_mean(fig8, sdlog):
    other = second_recorder(fig8.flight, OFFSET_S, 57.5, drift=0.0)
    a = align_flights(sdlog, other, drift=False)
    assert a.drift_ppm == 0.0 and not a.details["drift_estimated"]
    assert abs(a.offset_s - OFFSET_S) < 0.3e-3


def test_refuses_a_hover_against_a_figure8(fig8):
    hover = simulate("hover", duration_s=15, seed=3).flight
    with pytest.raises(AlignmentError, match="no clear correlation peak"):
        align_flights(Flight(hover.meta, {"imu": hover.imu}), second_recorder(fig8.flight, 20.0, 40.0))


def test_refuses_windows_of_one_flight_that_do_not_overlap():
    sweep = simulate("yaw_sweep", duration_s=20, seed=4).flight
    first = Flight(sweep.meta, {"imu": sweep.imu.window(0.0, 10.0)})
    with pytest.raises(AlignmentError, match="do not overlap"):
        align_flights(first, second_recorder(sweep, 10.0, 20.0, offset=10.0))


def test_refuses_noise(sdlog):
    t = np.arange(0.0, 40.0, 0.01)
    noise = Flight(FlightMeta(name="noise"), {"odometry": Odometry(
        t, rate_b_rad_s=np.random.default_rng(0).standard_normal((t.size, 3)))})
    with pytest.raises(AlignmentError, match="cannot align noise"):
        align_flights(sdlog, noise)


def test_refuses_without_a_common_signal(sdlog):
    t = np.arange(0.0, 10.0, 0.1)
    battery = Flight(FlightMeta(name="bms"), {"battery": Battery(t, voltage_v=np.full(t.size, 16.0))})
    with pytest.raises(AlignmentError, match="no signal observed by both"):
        align_flights(sdlog, battery)


def test_refuses_when_no_offset_leaves_the_overlap_asked_for(fig8, sdlog):
    with pytest.raises(AlignmentError, match="no offset leaves 100.0 s of overlap"):
        align_flights(sdlog, second_recorder(fig8.flight, OFFSET_S, 57.5), min_overlap_s=100.0)


def test_observables_prefer_the_imu_and_the_fastest_stream(fig8):
    f = fig8.flight
    obs = observables(Flight(f.meta, {"imu": f.imu, "odometry": f.odometry, "motors": f.motors,
                                      "motors_slow": f.motors.take(slice(0, None, 20))}))
    assert obs["body_rate"].label == "imu.gyro_b_rad_s" and obs["thrust"].label == "motors.sum rpm^2"
    assert obs["body_angle"].label.startswith("odometry.") and obs["body_angle_gyro"].order == -1


def test_masked_ncc_matches_a_direct_computation():
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal((40, 2)), rng.standard_normal((25, 2))
    x[5], y[7] = np.nan, np.nan
    rho, n = masked_ncc(x, y)
    for k in (-20, -3, 0, 4, 30):
        i = np.arange(len(y)) + k
        ok = (i >= 0) & (i < len(x))
        a, b = x[i[ok]], y[ok]
        keep = np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)
        want = [np.corrcoef(a[keep, j], b[keep, j])[0, 1] for j in range(2)]
        np.testing.assert_allclose(rho[k + len(y) - 1], want, atol=1e-9)
        assert n[k + len(y) - 1] == keep.sum()


def test_chance_std_is_larger_for_smooth_signals():
    rng = np.random.default_rng(2)
    white = rng.standard_normal(4000)
    assert chance_std(white, rng.standard_normal(4000), 4000, 200) == pytest.approx(1 / np.sqrt(4000), rel=0.3)
    smooth = np.convolve(rng.standard_normal(4200), np.ones(200) / 200, "valid")[:4000]
    assert chance_std(smooth, np.roll(smooth, 1000), 4000, 400) > 5 / np.sqrt(4000)


def test_real_log_split_into_two_recorders_recovers_an_injected_shift(real):
    # one ULog as two recorders (IMU vs attitude/odometry): their own relative lag is unknown
    # (PX4's rate filter), but an injected offset and drift must come back on top of it
    f = load(real("ulog/px4_auavx21_quad_bench_250hz_sample.ulg"))
    imu = Flight(f.meta, {"imu": f.imu})
    odo = Flight(dataclasses.replace(f.meta, t0_ns=UNIX_T0_NS), {k: s for k, s in f.streams.items()
                                                               if s.kind == "odometry"})
    base = align_flights(imu, odo, drift=False)
    o, d = -2.345678, 50e-6
    shifted = shift_flight(odo, -o / (1 + d), 1 / (1 + d) - 1)
    a = align_flights(imu, shifted)
    t = shifted.streams["odometry_att"].t_s
    assert np.max(np.abs(a.map_time(t) - base.map_time((1 + d) * t + o))) < 0.5e-3
    assert a.drift_ppm == pytest.approx(50.0, abs=10.0)


def test_alignment_error_is_a_core_error_type():
    from qlog import errors

    assert AlignmentError is errors.AlignmentError and issubclass(AlignmentError, errors.QlogError)
