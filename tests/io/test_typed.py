"""qlog.io.typed: the writers take a flight's streams as their own types."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.errors import MissingDataError
from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry
from qlog.io.typed import require_as, stream_as


def _flight() -> Flight:
    t = np.arange(5) * 0.01
    return Flight(FlightMeta(name="typed"), {"imu": Imu(t, gyro_b_rad_s=np.zeros((5, 3))),
                                             "motors": Motors(t, rpm=np.ones((5, 4)))})


def test_stream_as_returns_the_stream_with_its_type() -> None:
    f = _flight()
    imu = stream_as(f, "imu", Imu)
    assert imu is f.streams["imu"]
    assert stream_as(f, "odometry", Odometry) is None


def test_stream_as_refuses_another_type() -> None:
    with pytest.raises(TypeError, match="'motors' is a Motors, not a Imu"):
        stream_as(_flight(), "motors", Imu)


def test_require_as_names_the_streams_present() -> None:
    assert require_as(_flight(), "motors", Motors).n_rotors == 4
    with pytest.raises(MissingDataError, match=r"no stream 'odometry' in the flight \(streams: imu, motors\)"):
        require_as(_flight(), "odometry", Odometry)
