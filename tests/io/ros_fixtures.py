"""Shared helpers of the ROS importer tests: a small synthetic flight and one writer per container."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry
from qlog.io.ros.writers import write_mcap, write_rosbag1, write_rosbag2

T0_NS = 1_700_000_000_123_456_789


def small_flight(
    imu_hz: float = 200.0, odom_hz: float = 100.0, duration_s: float = 2.0, seed: int = 0
) -> Flight:
    """Known pos / vel / q / rates: a yawing circle; imu, odometry and commanded motors."""
    rng = np.random.default_rng(seed)
    t_i = np.arange(0.0, duration_s, 1.0 / imu_hz)
    t_o = np.arange(0.0, duration_s, 1.0 / odom_hz)
    yaw = 0.5 * t_o
    q = rot.from_euler_zyx(yaw, 0.1 * np.sin(t_o), 0.05 * np.cos(t_o))
    pos = np.stack([np.cos(t_o), np.sin(t_o), 1.0 + 0.1 * t_o], 1)
    vel = np.stack([-np.sin(t_o), np.cos(t_o), np.full_like(t_o, 0.1)], 1)
    streams = {
        "imu": Imu(
            t_i,
            gyro_b_rad_s=rng.normal(0, 1, (t_i.size, 3)),
            accel_b_m_s2=rng.normal(0, 1, (t_i.size, 3)) + [0, 0, 9.81],
        ),
        "odometry": Odometry(
            t_o, pos_w_m=pos, vel_w_m_s=vel, q_wb=q, rate_b_rad_s=rng.normal(0, 0.1, (t_o.size, 3))
        ),
        "motors": Motors(t_i, rpm=rng.uniform(4000, 9000, (t_i.size, 4)), attrs={"rpm_source": "commanded"}),
    }
    return Flight(FlightMeta(t0_ns=T0_NS, clock="unix", name="small"), streams)


def _bag1(f: Flight, d: Path, **kw: Any) -> Path:
    return write_rosbag1(f, d / "flight.bag", **kw)


def _bag2(f: Flight, d: Path, **kw: Any) -> Path:
    return write_rosbag2(f, d / "bag2", storage="sqlite3", **kw)


def _bag2m(f: Flight, d: Path, **kw: Any) -> Path:
    return write_rosbag2(f, d / "bag2m", storage="mcap", **kw)


def _mcap(f: Flight, d: Path, **kw: Any) -> Path:
    return write_mcap(f, d / "flight.mcap", **kw)


WRITERS: dict[str, Callable[..., Path]] = {
    "rosbag1": _bag1,
    "rosbag2": _bag2,
    "rosbag2-mcap": _bag2m,
    "mcap": _mcap,
}
FORMAT = {"rosbag1": "rosbag1", "rosbag2": "rosbag2", "rosbag2-mcap": "rosbag2", "mcap": "mcap"}


def stamps_ns(f: Flight, name: str) -> np.ndarray:
    return f.meta.t0_ns + np.round(f.streams[name].t_s * 1e9).astype(np.int64)


def assert_matches(got: Flight, truth: Flight, names=("imu", "odometry", "motors")) -> None:
    """The imported flight equals the written one: stamps (ns), values, frames."""
    for name in names:
        a, b = got.streams[name], truth.streams[name]
        assert len(a) == len(b), name
        assert np.array_equal(
            got.meta.t0_ns + np.round(a.t_s * 1e9).astype(np.int64), stamps_ns(truth, name)
        ), name
        for field, v in b.arrays().items():
            w = getattr(a, field)
            assert w is not None, (name, field)
            assert np.allclose(w, v, rtol=1e-12, atol=1e-9), (name, field, np.max(np.abs(w - v)))
        assert abs(a.rate_hz - b.rate_hz) < 1e-6 * b.rate_hz
