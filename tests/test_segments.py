"""Multi-flight detection on synthetic flights with known take-offs and landings."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.errors import QlogError
from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry, Thrust
from qlog.io.segments import detect_segments, find_segments, select_segment, with_segments

RATE_HZ = 50.0


def _airborne(t: np.ndarray, flights: list[tuple[float, float]]) -> np.ndarray:
    return np.any([(t >= a) & (t < b) for a, b in flights], axis=0) if flights else np.zeros(t.size, bool)


def make_flight(duration_s: float, flights: list[tuple[float, float]], *, armed: tuple[float, float] | None = None,
                odometry: bool = True, climb_m: float = 2.0, motors: str = "command", seed: int = 0) -> Flight:
    """Motors at idle while armed, at hover (with noise) while airborne; height follows the flights."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    air = _airborne(t, flights)
    on = np.ones(t.size, bool) if armed is None else (t >= armed[0]) & (t < armed[1])
    level = np.where(air, 0.5, np.where(on | air, 0.12, 0.0)) + 0.02 * rng.standard_normal(t.size) * air
    streams = {}
    if motors == "command":
        streams["motors"] = Motors(t, command_norm=np.clip(np.repeat(level[:, None], 4, 1), 0, 1))
    elif motors == "rpm":
        streams["motors"] = Motors(t, rpm=np.repeat((level * 12000.0)[:, None], 4, 1), attrs={"rpm_source": "measured"})
    elif motors == "thrust":
        streams["thrust"] = Thrust(t, thrust_norm=np.clip(level, 0, 1))
    if odometry:
        z = climb_m * np.convolve(air.astype(float), np.ones(50) / 50, mode="same")
        pos = np.stack([0.1 * rng.standard_normal(t.size) * 0.01, np.zeros(t.size), z], 1)
        streams["odometry"] = Odometry(t, pos_w_m=pos, vel_w_m_s=np.gradient(pos, t, axis=0))
    return Flight(FlightMeta(name="synthetic"), streams)


def _close(found, expected, tol=0.6):
    assert len(found) == len(expected), found
    for (a, b), (ea, eb) in zip(found, expected):
        assert a == pytest.approx(ea, abs=tol) and b == pytest.approx(eb, abs=tol)


@pytest.mark.parametrize("motors", ["command", "rpm", "thrust"])
def test_two_takeoffs(motors):
    f = make_flight(60.0, [(8.0, 22.0), (35.0, 50.0)], motors=motors)
    seg = detect_segments(f)
    _close(seg.segments, [(8.0, 22.0), (35.0, 50.0)])
    assert seg.method.startswith("motors" if motors != "thrust" else "thrust")
    assert [i.message.split(":")[0] for i in seg.issues if i.kind == "segment"] == ["flight 1", "flight 2"]


def test_log_starting_in_the_air_is_one_segment():
    f = make_flight(30.0, [(0.0, 18.0)])
    seg = detect_segments(f)
    _close(seg.segments, [(0.0, 18.0)])
    assert seg.segments[0][0] == 0.0
    assert "starts airborne" in next(i.message for i in seg.issues if i.kind == "segment")


def test_truncated_log_ending_in_the_air():
    f = make_flight(30.0, [(10.0, 40.0)])
    (a, b), = find_segments(f)
    assert a == pytest.approx(10.0, abs=0.6) and b == pytest.approx(f.t_range_s[1])
    assert "ends airborne" in next(i.message for i in detect_segments(f).issues if i.kind == "segment")


def test_whole_log_airborne_with_no_variation():
    f = make_flight(20.0, [(0.0, 30.0)], odometry=False)
    assert find_segments(f) == ((0.0, f.t_range_s[1]),)


def test_blip_is_ignored_and_reported():
    f = make_flight(40.0, [(5.0, 15.0), (25.0, 25.6)])
    seg = detect_segments(f)
    _close(seg.segments, [(5.0, 15.0)])
    assert any(i.kind == "segment_ignored" and "25." in i.message for i in seg.issues)


def test_runs_closer_than_the_merge_gap_are_one_flight():
    f = make_flight(40.0, [(5.0, 15.0), (15.8, 25.0)])
    seg = detect_segments(f)
    _close(seg.segments, [(5.0, 25.0)])
    assert "2 runs" in next(i.message for i in seg.issues if i.kind == "segment")


def test_ground_run_without_motion_is_not_a_flight():
    f = make_flight(30.0, [(5.0, 20.0)], climb_m=0.0)
    seg = detect_segments(f)
    assert seg.segments == ()
    assert any(i.kind == "segment_ignored" and "ground run" in i.message for i in seg.issues)
    assert any(i.kind == "segment" and "no flight" in i.message for i in seg.issues)


def test_idle_bench_log_has_no_flight():
    f = make_flight(30.0, [], armed=(5.0, 25.0))
    assert find_segments(f) == ()
    disarmed = make_flight(30.0, [], armed=(0.0, 0.0))
    assert find_segments(disarmed) == ()


def test_landed_state_wins_and_holds_between_samples():
    f = make_flight(60.0, [(8.0, 22.0), (35.0, 50.0)])
    tl = np.array([-2.0, 7.5, 21.0, 36.0, 51.0])
    landed = np.array([True, False, True, False, True])
    seg = detect_segments(f, landed=(tl, landed))
    assert seg.method == "landed state" and seg.segments == ((7.5, 21.0), (36.0, 51.0))
    starts_air = detect_segments(f, landed=(np.array([3.0, 12.0]), np.array([False, True])))
    assert starts_air.segments == ((0.0, 12.0),)
    ends_air = detect_segments(f, landed=(np.array([3.0, 12.0]), np.array([True, False])))
    assert ends_air.segments == ((12.0, f.t_range_s[1]),)
    assert detect_segments(f, landed=(np.array([1.0]), np.array([True]))).segments == ()


def test_odometry_only():
    f = make_flight(60.0, [(10.0, 30.0)], motors="none")
    seg = detect_segments(f)
    assert seg.method.startswith("odometry")
    _close(seg.segments, [(10.0, 30.0)], tol=1.0)


def test_imu_vibration_only():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 40.0, 1 / 500)
    air = _airborne(t, [(10.0, 25.0)])
    accel = np.array([0, 0, 9.81]) + rng.standard_normal((t.size, 3)) * np.where(air, 2.0, 0.05)[:, None]
    f = Flight(FlightMeta(), {"imu": Imu(t, accel_b_m_s2=accel)})
    seg = detect_segments(f)
    assert seg.method == "IMU vibration"
    _close(seg.segments, [(10.0, 25.0)])


def test_nothing_to_decide_from_is_reported():
    t = np.arange(0.0, 10.0, 0.01)
    f = Flight(FlightMeta(), {"imu": Imu(t, gyro_b_rad_s=np.zeros((t.size, 3)))})
    seg = detect_segments(f)
    assert seg.segments == () and seg.method == "none"
    assert "not determined" in seg.issues[0].message


def test_with_segments_is_idempotent_and_select_segment_windows():
    f = with_segments(make_flight(60.0, [(8.0, 22.0), (35.0, 50.0)]))
    assert len(f.meta.segments) == 2 and f.meta.report["segmentation"]["segments"] == 2
    n_issues = len(f.meta.issues)
    assert with_segments(f).meta.issues == f.meta.issues and len(f.meta.issues) == n_issues
    two = select_segment(f, 2)
    a, b = f.meta.segments[1]
    assert two.meta.segments == ((a, b),) and two.meta.name == "synthetic#2"
    for s in two.streams.values():
        assert s.t_s[0] >= a and s.t_s[-1] <= b
    assert two.motors.t_s[-1] == pytest.approx(b, abs=1 / RATE_HZ)
    with pytest.raises(QlogError, match="it has 2"):
        select_segment(f, 3)
    with pytest.raises(QlogError, match="segment 0"):
        select_segment(f, 0)


def test_select_segment_on_a_log_without_flights():
    f = with_segments(make_flight(30.0, [], armed=(5.0, 25.0)))
    with pytest.raises(QlogError, match="no flight segments"):
        select_segment(f, 1)
