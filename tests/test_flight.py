import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qlog.errors import MissingDataError
from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry, kind_of


def make_imu(n=10, t0=0.0):
    t = t0 + np.arange(n) * 0.001
    return Imu(t, gyro_b_rad_s=np.ones((n, 3)), accel_b_m_s2=np.zeros((n, 3)))


def test_stream_invariants():
    with pytest.raises(ValueError, match="strictly increasing"):
        Imu(np.array([0.0, 0.0, 1.0]), gyro_b_rad_s=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        Imu(np.arange(3.0), gyro_b_rad_s=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        Imu(np.arange(2.0), gyro_b_rad_s=np.array([[0, 0, np.nan], [0, 0, 0]]))
    with pytest.raises(ValueError, match="at least one"):
        Imu(np.arange(2.0))
    with pytest.raises(ValueError, match="widths"):
        Motors(np.arange(2.0), rpm=np.zeros((2, 4)), command_norm=np.zeros((2, 6)))


def test_streams_are_frozen():
    s = make_imu()
    with pytest.raises(ValueError):
        s.gyro_b_rad_s[0, 0] = 5.0
    with pytest.raises(AttributeError):
        s.t_s = np.zeros(3)  # type: ignore[misc]


def test_odometry_quaternion_canonical():
    q = np.array([[-1.0, 0, 0, 0], [0.0, 0, 0, 2.0]])
    o = Odometry(np.arange(2.0), q_wb=q)
    np.testing.assert_allclose(o.q_wb, [[1, 0, 0, 0], [0, 0, 0, 1]])


def test_flight_names_and_window():
    f = Flight(FlightMeta(), {"imu": make_imu(), "imu_2": make_imu(5, 0.0005)})
    assert f.imu is f.streams["imu"] and f.get("motors") is None and not f.has("motors")
    w = f.window(0.002, 0.004)
    np.testing.assert_allclose(w.imu.t_s, [0.002, 0.003])
    assert kind_of("imu_filtered") == "imu"
    with pytest.raises(ValueError):
        Flight(FlightMeta(), {"motors": make_imu()})
    assert list(f.to_frame("imu").columns) == ["t", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"]


def test_typed_accessors_raise_naming_what_the_flight_has():
    f = Flight(FlightMeta(name="bench"), {"imu": make_imu(), "imu_2": make_imu(5, 0.0005)})
    assert isinstance(f.imu, Imu) and f.get("imu") is f.imu and f.require("imu_2") is f.streams["imu_2"]
    for name in ("motors", "odometry", "thrust", "battery", "reference"):
        assert not f.has(name) and f.get(name) is None
        with pytest.raises(MissingDataError, match=f"bench: needs stream '{name}'; it has imu \\(10 samples\\), "
                                                   r"imu_2 \(5 samples\)$"):
            getattr(f, name)
    assert f.has("imu", "gyro_b_rad_s", "accel_b_m_s2")
    only_gyro = f.with_streams(imu=Imu(np.arange(3.0), gyro_b_rad_s=np.zeros((3, 3))))
    assert not only_gyro.has("imu", "accel_b_m_s2")
    with pytest.raises(MissingDataError, match=r"needs imu\.accel_b_m_s2"):
        only_gyro.require("imu", "accel_b_m_s2")


def test_missing_stream_message_speaks_of_the_mapping_not_a_cli_flag():
    meta = FlightMeta(name="bag", params={"topics": {"/esc": "std_msgs/msg/Float32MultiArray"}},
                      report={"unavailable": {"motors": "no converter for /esc"}})
    with pytest.raises(MissingDataError) as e:
        Flight(meta, {"imu": make_imu()}).motors
    msg = str(e.value)
    assert "/esc (std_msgs/msg/Float32MultiArray)" in msg and "mapping motors=TOPIC" in msg
    assert "--" not in msg and msg.endswith("(no converter for /esc)")


def test_a_stream_is_of_its_names_class():
    with pytest.raises(ValueError, match="holds a imu stream"):
        Flight(FlightMeta(), {"odometry_2": make_imu()})


@settings(max_examples=50, deadline=None)
@given(st.integers(2, 200), st.floats(0, 0.2), st.floats(0, 0.2))
def test_window_partition_identity(n, a, b):
    s = make_imu(n)
    cut = a + b
    left, right = s.window(-1, cut), s.window(cut, 1e9)
    assert len(left) + len(right) == n
    np.testing.assert_array_equal(np.concatenate([left.t_s, right.t_s]), s.t_s)


def test_stale_motor_channel_detected_but_not_across_gaps():
    from qlog.io.report import stale_channels
    t = np.arange(2000) * 0.002
    rpm = 6000 + 50 * np.sin(np.outer(t, [3.0, 4.0, 5.0, 6.0]))
    rpm[500:1500, 2] = rpm[500, 2]  # ESC 3 stops reporting for 2 s
    found = stale_channels(Motors(t, rpm=rpm))
    assert [(s["channel"], round(s["length_s"], 1)) for s in found] == [(3, 2.0)]
    # a logging gap with all channels frozen is not a stale ESC
    t2 = np.concatenate([t[:1000], t[1000:] + 60.0])
    rpm2 = 6000 + 50 * np.sin(np.outer(np.arange(2000) * 0.002, [3.0, 4.0, 5.0, 6.0]))
    assert stale_channels(Motors(t2, rpm=rpm2)) == []
