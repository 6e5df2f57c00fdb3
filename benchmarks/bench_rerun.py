"""Write a 10-minute 2 kHz flight to .rrd: qlog (columnar) vs a per-sample ``rr.log`` loop.

The flight is synthesised directly: IMU (6 axes) and 4 rotor RPMs at 2 kHz, odometry
(pos, vel, q, rates) at 100 Hz. qlog writes it whole with ``log_flight`` + ``write_recording``.
The baseline logs the same entities one sample at a time (``set_time`` + ``rr.log`` per
stream and sample, 3D at the same 50 Hz) for the first ``--loop-s`` seconds only; its time
is extrapolated linearly to the whole flight (it is linear in the sample count).

    python benchmarks/bench_rerun.py [--minutes 10] [--loop-s 30]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry
from qlog.rotations import from_euler_zyx, to_euler_zyx, to_xyzw
from qlog.viz.rerun_log import log_flight, new_recording, write_recording
from qlog.viz.rerun_recording import colormap, decimate_index, rr

IMU_HZ, ODOM_HZ, SCENE_HZ = 2000.0, 100.0, 50.0


def synthetic_flight(minutes: float, seed: int = 0) -> Flight:
    """A figure-eight-ish flight with vibration: IMU + RPM at 2 kHz, odometry at 100 Hz."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * IMU_HZ)
    t = np.arange(n) / IMU_HZ
    rpm = 6700 + 300 * np.sin(2 * np.pi * 0.2 * t)[:, None] + rng.normal(0, 20, (n, 4))
    vib = np.sin(2 * np.pi * (rpm[:, :1] / 60.0) * t[:, None])
    gyro = 0.05 * rng.standard_normal((n, 3)) + 0.2 * vib
    accel = np.array([0.0, 0.0, 9.81]) + 0.3 * rng.standard_normal((n, 3)) + 2.0 * vib
    m = int(minutes * 60 * ODOM_HZ)
    to = np.arange(m) / ODOM_HZ
    w = 2 * np.pi * 0.1
    pos = np.stack([3 * np.sin(w * to), 1.5 * np.sin(2 * w * to), 2 + 0.2 * np.sin(w * to)], axis=1)
    vel = np.gradient(pos, to, axis=0)
    q = from_euler_zyx(0.3 * np.sin(w * to), 0.1 * np.sin(2 * w * to), 0.1 * np.cos(w * to))
    rate = 0.1 * rng.standard_normal((m, 3))
    return Flight(FlightMeta(name="bench"), {
        "imu": Imu(t, gyro_b_rad_s=gyro, accel_b_m_s2=accel),
        "motors": Motors(t, rpm=rpm, attrs={"rpm_source": "measured"}),
        "odometry": Odometry(to, pos_w_m=pos, vel_w_m_s=vel, q_wb=q, rate_b_rad_s=rate),
    })


def write_qlog(flight: Flight, path: Path) -> float:
    t0 = time.perf_counter()
    write_recording(path, log_flight(flight, new_recording(flight)))
    return time.perf_counter() - t0


def write_loop(flight: Flight, path: Path, seconds: float) -> tuple[float, int]:
    """The same entities logged sample by sample for the first ``seconds``; returns (time, samples)."""
    w = flight.window(flight.t_range_s[0], flight.t_range_s[0] + seconds)
    imu, mot, odo = w.imu, w.motors, w.odometry
    t0 = time.perf_counter()
    rec = rr.RecordingStream("qlog_bench_loop", recording_id="loop")
    rec.save(str(path))
    for i in range(len(imu)):
        rec.set_time("time", duration=float(imu.t_s[i]))
        rec.log("flight/imu/gyro_b_rad_s", rr.Scalars(imu.gyro_b_rad_s[i]))
        rec.log("flight/imu/accel_b_m_s2", rr.Scalars(imu.accel_b_m_s2[i]))
        rec.log("flight/motors/rpm", rr.Scalars(mot.rpm[i]))
    euler = np.degrees(to_euler_zyx(odo.q_wb))
    for i in range(len(odo)):
        rec.set_time("time", duration=float(odo.t_s[i]))
        rec.log("flight/odometry/pos_w_m", rr.Scalars(odo.pos_w_m[i]))
        rec.log("flight/odometry/vel_w_m_s", rr.Scalars(odo.vel_w_m_s[i]))
        rec.log("flight/odometry/rate_b_rad_s", rr.Scalars(odo.rate_b_rad_s[i]))
        rec.log("flight/odometry/euler_deg", rr.Scalars(euler[i]))
    for i in decimate_index(odo.t_s, SCENE_HZ):
        rec.set_time("time", duration=float(odo.t_s[i]))
        rec.log("flight/world/vehicle", rr.Transform3D(translation=odo.pos_w_m[i], quaternion=to_xyzw(odo.q_wb[i])))
    lo, hi = np.percentile(mot.rpm, [1.0, 99.0])
    for i in decimate_index(mot.t_s, SCENE_HZ):
        rec.set_time("time", duration=float(mot.t_s[i]))
        rec.log("flight/world/vehicle/rotors", rr.Ellipsoids3D.from_fields(colors=colormap((mot.rpm[i] - lo) / (hi - lo))))
        rec.log("flight/world/vehicle/thrust", rr.Arrows3D(vectors=[[0.0, 0.0, 1e-8 * float(np.sum(mot.rpm[i] ** 2))]]))
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t0, len(imu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--loop-s", type=float, default=30.0, help="seconds of flight the rr.log loop writes")
    args = ap.parse_args()
    flight = synthetic_flight(args.minutes)
    n = len(flight.imu)
    print(f"flight: {args.minutes:g} min, imu+motors {n} samples at {IMU_HZ:g} Hz (6 + 4 channels), "
          f"odometry {len(flight.odometry)} at {ODOM_HZ:g} Hz")
    with tempfile.TemporaryDirectory() as d:
        q_path, l_path = Path(d) / "qlog.rrd", Path(d) / "loop.rrd"
        t_q = write_qlog(flight, q_path)
        t_l, n_l = write_loop(flight, l_path, args.loop_s)
        size_q, size_l = os.path.getsize(q_path), os.path.getsize(l_path)
    t_l_full = t_l * n / n_l
    print(f"qlog log_flight + write_recording (whole flight): {t_q:8.2f} s  ({size_q / 1e6:.1f} MB)")
    print(f"per-sample rr.log loop, first {args.loop_s:g} s ({n_l} samples): {t_l:8.2f} s  ({size_l / 1e6:.1f} MB)")
    print(f"per-sample rr.log loop, extrapolated to the whole flight: {t_l_full:8.2f} s")
    print(f"ratio (loop / qlog): {t_l_full / t_q:.1f}x   target >= 20x; qlog {'<=' if t_q <= 5 else '>'} 5 s")


if __name__ == "__main__":
    main()
