import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qlog import rotations as rot
from qlog.clock import overlap, resample_stream, shift_flight, shift_stream
from qlog.flight import Flight, FlightMeta, Imu, Odometry
from qlog.timebase import contiguous_runs, estimate_rate, map_time, resample, uniform_grid, unmap_time


def test_estimate_rate_is_the_median_rate():
    t = np.arange(1000) / 250.0
    t[500:] += 0.3  # one gap does not move the median
    assert estimate_rate(t) == pytest.approx(250.0)
    assert estimate_rate(np.array([1.0])) == 0.0


def test_contiguous_runs_split_at_gaps():
    t = np.concatenate([np.arange(100) * 0.01, 2.0 + np.arange(50) * 0.01, 3.0 + np.arange(10) * 0.01])
    runs = contiguous_runs(t)
    assert [(r.start, r.stop) for r in runs] == [(0, 100), (100, 150), (150, 160)]
    assert contiguous_runs(t, max_gap_s=5.0) == [slice(0, 160)]
    assert contiguous_runs(np.array([])) == []


def test_overlap_of_spans_and_streams():
    imu = Imu(np.linspace(0.0, 10.0, 11), gyro_b_rad_s=np.zeros((11, 3)))
    assert overlap((0.0, 5.0), (3.0, 8.0)) == (3.0, 5.0)
    assert overlap(imu, (4.0, 20.0), (-1.0, 6.5)) == (4.0, 6.5)
    assert overlap((0.0, 1.0), (2.0, 3.0)) is None
    with pytest.raises(ValueError):
        overlap()


def test_uniform_grid_includes_the_end_within_rounding():
    g = uniform_grid(1.0, 2.0, 100.0)
    assert len(g) == 101 and g[0] == 1.0 and g[-1] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        uniform_grid(0.0, 1.0, 0.0)


def test_resample_linear_cubic_and_fill():
    t = np.linspace(0.0, 1.0, 201)
    v = np.column_stack([np.sin(2 * np.pi * t), t**2])
    tn = np.array([-0.1, 0.123, 0.5, 1.2])
    lin = resample(t, v, tn)
    cub = resample(t, v, tn, method="cubic")
    assert np.isnan(lin[0]).all() and np.isnan(cub[-1]).all()
    exact = np.array([np.sin(2 * np.pi * 0.123), 0.123**2])
    assert np.abs(cub[1] - exact).max() < 1e-7 < np.abs(lin[1] - exact).max() < 1e-3
    assert resample(t, v[:, 0], tn, fill=0.0)[0] == 0.0
    with pytest.raises(ValueError):
        resample(t, v, tn, method="nearest")


def test_resample_stream_slerps_attitude():
    t = np.array([0.0, 1.0])
    q = rot.from_euler_zyx(np.array([0.0, 1.0]), np.zeros(2), np.zeros(2))
    o = Odometry(t, q_wb=q, pos_w_m=np.array([[0.0, 0, 0], [2.0, 0, 0]]))
    half = resample_stream(o, np.array([0.5]))
    np.testing.assert_allclose(rot.to_euler_zyx(half.q_wb)[0, 2], 0.5, atol=1e-12)
    np.testing.assert_allclose(half.pos_w_m, [[1.0, 0, 0]])
    with pytest.raises(ValueError, match="inside"):
        resample_stream(o, np.array([1.5]))


@settings(max_examples=50, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e-3, 1e-3), st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=20))
def test_map_unmap_round_trip(offset, drift, ts):
    t = np.array(ts)
    np.testing.assert_allclose(unmap_time(map_time(t, offset, drift), offset, drift), t, atol=1e-9)


def test_shift_stream_and_flight():
    imu = Imu(np.arange(5) * 0.5, gyro_b_rad_s=np.zeros((5, 3)))
    f = Flight(FlightMeta(segments=((0.5, 1.5),)), {"imu": imu})
    g = shift_flight(f, 10.0, 100e-6)
    np.testing.assert_allclose(g.imu.t_s, (1 + 100e-6) * imu.t_s + 10.0)
    np.testing.assert_allclose(g.meta.segments, [[10.50005, 11.50015]], rtol=0, atol=1e-12)
    assert shift_stream(imu, -1.0).t_s[0] == -1.0
    with pytest.raises(ValueError):
        shift_stream(imu, 0.0, -1.0)


# moved from tests/signal/test_smoothing.py: one resample, the end value held outside the span
def test_resample_hold_linear_and_clamped():
    t = np.array([0.0, 1.0, 2.0])
    x = np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
    out = resample(t, x, np.array([-1.0, 0.5, 1.5, 3.0]), outside="hold")
    assert np.allclose(out, [[0, 1], [1, 2], [3, 4], [4, 5]])
