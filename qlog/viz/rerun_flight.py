"""A flight in Rerun: full-rate time series of every stream plus a decimated 3D scene.

Entity layout under ``prefix`` (default ``flight``)::

    {prefix}/info                       TextDocument (static): name, streams, issues
    {prefix}/{stream}/{field}           Scalars at the stream's full rate, e.g. imu/gyro_b_rad_s (N, 3)
    {prefix}/{odometry}/euler_deg       roll, pitch, yaw (unwrapped), from q_wb
    {prefix}/imu_notch/{field}          notch-filtered IMU, when given
    {prefix}/residual/accel_m_s2        residual accelerations, when given
    {prefix}/world                      ENU, z up (static ViewCoordinates)
    {prefix}/world/path                 flown path (static LineStrips3D)
    {prefix}/world/reference            reference path (static) and .../setpoint (Points3D over time)
    {prefix}/world/vehicle              pose over time (Transform3D columns)
    {prefix}/world/vehicle/arms         body model (static LineStrips3D), .../heading (static Arrows3D)
    {prefix}/world/vehicle/rotors       rotor discs (static Ellipsoids3D), colours over time from RPM
                                        (or normalised commands), turbo scale over the 1..99th percentile
    {prefix}/world/vehicle/thrust       thrust vector (Arrows3D over time)
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from qlog import rotations
from qlog.dynamics.nominal import thrust_torque
from qlog.flight import Flight, Imu, Odometry, kind_of
from qlog.units import G0_M_S2
from qlog.vehicle import Vehicle
from qlog.viz.rerun_recording import (
    AXIS_COLOURS,
    SERIES_COLOURS,
    Recording,
    colormap,
    decimate_index,
    new_recording,
    require_rows,
    rr,
)

XYZ = ("x", "y", "z")
SERIES_FIELDS = {
    "imu": ("gyro_b_rad_s", "accel_b_m_s2"),
    "motors": ("rpm", "command_norm"),
    "odometry": ("pos_w_m", "vel_w_m_s", "rate_b_rad_s"),
    "reference": ("pos_w_m", "vel_w_m_s", "accel_w_m_s2", "yaw_rad"),
    "thrust": ("thrust_n", "thrust_norm"),
    "battery": ("voltage_v", "current_a"),
}
LABELS = {"gyro_b_rad_s": "gyro", "accel_b_m_s2": "accel", "pos_w_m": "pos", "vel_w_m_s": "vel",
          "rate_b_rad_s": "rate", "accel_w_m_s2": "accel", "rpm": "rotor", "command_norm": "cmd"}
DEFAULT_ARM_M = 0.17
DISC_HEIGHT_M = 0.004


def log_flight(flight: Flight, rec: Recording | None = None, vehicle: Vehicle | None = None,
               notch: Imu | Mapping[str, np.ndarray] | None = None, prefix: str = "flight",
               residual: tuple[np.ndarray, np.ndarray] | None = None, rate_3d_hz: float = 50.0) -> Recording:
    """Log a flight column-wise: every stream's series at full rate and a 3D scene at ``rate_3d_hz``.

    Parameters
    ----------
    flight : the flight; time is its ``t_s`` on the ``time`` timeline
    rec : recording to log into (default a new one for this flight)
    vehicle : rotor geometry, mass and thrust curve for the body model and the thrust vector
        (default: a generic X frame sized from the motor count, and the flight's thrust stream)
    notch : notch-filtered IMU, an ``Imu`` stream or a mapping with ``gyro_b_rad_s`` /
        ``accel_b_m_s2`` arrays (N, 3) at the primary IMU's stamps (or with its own ``t_s``)
    prefix : root of every entity logged
    residual : (t_s (M,), accel (M, 3) m/s^2) residual accelerations to plot
    rate_3d_hz : rate of the 3D columns (pose, rotor colours, thrust); the series keep full rate

    Returns
    -------
    Recording : ``rec`` (or the new recording), with part "flight" registered at ``prefix``
    """
    rec = rec if rec is not None else new_recording(flight)
    rec.add_part("flight", prefix)
    if notch is not None:
        _log_notch_imu(rec, flight, notch, prefix)
    if residual is not None:
        t_r, a_r = (np.asarray(x, dtype=np.float64) for x in residual)
        require_rows("residual", t_r, [("accel", a_r)], 3)
        rec.send_scalars(f"{prefix}/residual/accel_m_s2", t_r, a_r, [f"residual {c}" for c in XYZ], AXIS_COLOURS)
    _log_info(rec, flight, prefix)
    for name, stream in flight.streams.items():
        kind = kind_of(name)
        for fname in SERIES_FIELDS[kind]:
            a = getattr(stream, fname, None)
            if a is not None:
                _series(rec, f"{prefix}/{name}/{fname}", stream.t_s, a, fname)
        if isinstance(stream, Odometry) and stream.q_wb is not None:
            euler = np.degrees(rotations.to_euler_zyx(stream.q_wb))
            euler[:, 2] = np.degrees(np.unwrap(np.radians(euler[:, 2])))
            rec.send_scalars(f"{prefix}/{name}/euler_deg", stream.t_s, euler,
                             ["roll deg", "pitch deg", "yaw deg (unwrapped)"], AXIS_COLOURS)
    _log_scene(rec, flight, vehicle, f"{prefix}/world", rate_3d_hz)
    return rec


def _series(rec: Recording, path: str, t_s: np.ndarray, a: np.ndarray, fname: str) -> None:
    if a.ndim == 1:
        rec.send_scalars(path, t_s, a, [fname])
        return
    if a.shape[1] == 3 and fname != "rpm" and fname != "command_norm":
        rec.send_scalars(path, t_s, a, [f"{LABELS.get(fname, fname)} {c}" for c in XYZ], AXIS_COLOURS)
        return
    colours = [SERIES_COLOURS[i % len(SERIES_COLOURS)] for i in range(a.shape[1])]
    rec.send_scalars(path, t_s, a, [f"{LABELS.get(fname, fname)} {i + 1}" for i in range(a.shape[1])], colours)


def _log_notch_imu(rec: Recording, flight: Flight, notch: Imu | Mapping[str, np.ndarray], prefix: str) -> None:
    arrays = notch.arrays() if isinstance(notch, Imu) else dict(notch)
    t_s = notch.t_s if isinstance(notch, Imu) else arrays.pop("t_s", None)
    if t_s is None:
        if not flight.has("imu"):
            raise ValueError("notch arrays without t_s need the flight's imu stream for their stamps")
        t_s = flight.imu.t_s
    for fname in ("gyro_b_rad_s", "accel_b_m_s2"):
        a = arrays.get(fname)
        if a is None:
            continue
        a = np.asarray(a, dtype=np.float64)
        require_rows("notch", t_s, [(fname, a)], 3)
        rec.send_scalars(f"{prefix}/imu_notch/{fname}", t_s, a,
                         [f"{LABELS[fname]} {c} (notch)" for c in XYZ], [tuple(c // 2 for c in col) for col in AXIS_COLOURS])


def _log_info(rec: Recording, flight: Flight, prefix: str) -> None:
    t0, t1 = flight.t_range_s
    span = f"{t1 - t0:.2f} s from t = {t0:.3f} s (time origin {flight.meta.t0_ns} ns, {flight.meta.clock})"
    lines = [f"# {flight.meta.name or 'flight'}", "", span, "", "| stream | samples | rate Hz |", "|---|---|---|"]
    lines += [f"| {n} | {len(s)} | {s.rate_hz:.1f} |" for n, s in flight.streams.items()]
    if flight.meta.issues:
        lines += ["", "## Issues", ""] + [f"- **{i.kind}** {i.message} ({i.where})" for i in flight.meta.issues]
    rec.log_static(f"{prefix}/info", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN))


def _rotor_geometry(vehicle: Vehicle | None, n_rotors: int) -> np.ndarray:
    if vehicle is not None:
        return np.asarray(vehicle.rotor_pos_b_m, dtype=np.float64)
    angle = np.pi / n_rotors + np.arange(n_rotors) * 2.0 * np.pi / n_rotors
    return DEFAULT_ARM_M * np.stack([np.cos(angle), np.sin(angle), np.zeros(n_rotors)], axis=1)


def _log_scene(rec: Recording, flight: Flight, vehicle: Vehicle | None, world: str, rate_hz: float) -> None:
    rec.log_static(world, rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    odom, motors, ref = flight.get("odometry"), flight.get("motors"), flight.get("reference")
    if odom is not None and odom.pos_w_m is not None:
        rec.log_static(f"{world}/path", rr.LineStrips3D([odom.pos_w_m], colors=[[200, 200, 200]], radii=[0.004]))
    if ref is not None and ref.pos_w_m is not None:
        idx = decimate_index(ref.t_s, rate_hz)
        rec.log_static(f"{world}/reference", rr.LineStrips3D([ref.pos_w_m[idx]], colors=[[255, 176, 0]], radii=[0.003]))
        pos = ref.pos_w_m[idx]
        rec.send(f"{world}/reference/setpoint", ref.t_s[idx],
                 lambda i0, i1: rr.Points3D.columns(positions=pos[i0:i1]))
        rec.log_static(f"{world}/reference/setpoint", rr.Points3D.from_fields(colors=[[255, 176, 0]], radii=[0.02]))
    vehicle_path = f"{world}/vehicle"
    if odom is not None and (odom.pos_w_m is not None or odom.q_wb is not None):
        idx = decimate_index(odom.t_s, rate_hz)
        pos = None if odom.pos_w_m is None else odom.pos_w_m[idx]
        q_xyzw = None if odom.q_wb is None else rotations.to_xyzw(odom.q_wb[idx])
        rec.send(vehicle_path, odom.t_s[idx], lambda i0, i1: rr.Transform3D.columns(
            translation=None if pos is None else pos[i0:i1], quaternion=None if q_xyzw is None else q_xyzw[i0:i1]))
    n_rotors = motors.n_rotors if motors is not None else (vehicle.n_rotors if vehicle is not None else 4)
    rotor_pos = _rotor_geometry(vehicle, n_rotors)
    arm_m = float(np.median(np.linalg.norm(rotor_pos[:, :2], axis=1)))
    speed = None if motors is None else (motors.rpm if motors.rpm is not None else motors.command_norm)
    if speed is not None and speed.shape[1] != len(rotor_pos):
        speed = None  # speeds that do not match the rotor geometry leave the rotors grey
    _log_body(rec, vehicle_path, rotor_pos, arm_m, grey=speed is None)
    if motors is not None and speed is not None:
        idx = decimate_index(motors.t_s, rate_hz)
        lo, hi = np.percentile(speed, [1.0, 99.0])
        colours = colormap((speed[idx] - lo) / max(hi - lo, 1e-9)).reshape(-1, 3)
        n = len(rotor_pos)
        rec.send(f"{vehicle_path}/rotors", motors.t_s[idx], lambda i0, i1: rr.Ellipsoids3D.columns(
            colors=colours[i0 * n:i1 * n]).partition(np.full(i1 - i0, n)))
    _log_thrust(rec, flight, vehicle, f"{vehicle_path}/thrust", rate_hz, 2.0 * arm_m)


def _log_body(rec: Recording, vehicle_path: str, rotor_pos: np.ndarray, arm_m: float, grey: bool) -> None:
    strips = [[[0.0, 0.0, 0.0], list(p)] for p in rotor_pos]
    arm_colours = [[230, 80, 80] if p[0] > 0 else [170, 170, 170] for p in rotor_pos]
    rec.log_static(f"{vehicle_path}/arms", rr.LineStrips3D(strips, colors=arm_colours, radii=[0.008]))
    rec.log_static(f"{vehicle_path}/heading", rr.Arrows3D(vectors=[[1.2 * arm_m, 0.0, 0.0]], colors=[[230, 80, 80]],
                                                          radii=[0.006]))
    disc = 0.45 * _min_spacing(rotor_pos, arm_m)
    # A static colour would shadow the RPM colours logged over time, so grey only without RPM.
    colours = np.full((len(rotor_pos), 3), 128, np.uint8) if grey else None
    rec.log_static(f"{vehicle_path}/rotors", rr.Ellipsoids3D(
        centers=rotor_pos, half_sizes=np.tile([disc, disc, DISC_HEIGHT_M], (len(rotor_pos), 1)),
        labels=[str(i + 1) for i in range(len(rotor_pos))], colors=colours, fill_mode="solid"))


def _min_spacing(rotor_pos: np.ndarray, default: float) -> float:
    if len(rotor_pos) < 2:
        return default
    d = np.linalg.norm(rotor_pos[:, None, :] - rotor_pos[None, :, :], axis=-1)
    return float(np.min(d[np.triu_indices(len(rotor_pos), 1)]))


def _log_thrust(rec: Recording, flight: Flight, vehicle: Vehicle | None, path: str, rate_hz: float,
                hover_length_m: float) -> None:
    motors, thrust = flight.get("motors"), flight.get("thrust")
    if vehicle is not None and motors is not None and motors.rpm is not None and motors.n_rotors == vehicle.n_rotors:
        idx = decimate_index(motors.t_s, rate_hz)
        t_s, thrust_n = motors.t_s[idx], thrust_torque(vehicle, motors.rpm[idx])[0]
        scale = hover_length_m / (vehicle.mass_kg * G0_M_S2)
    elif thrust is not None and (values := thrust.thrust_n if thrust.thrust_n is not None
                                 else thrust.thrust_norm) is not None:
        idx = decimate_index(thrust.t_s, rate_hz)
        t_s, thrust_n = thrust.t_s[idx], values[idx]
        scale = hover_length_m / max(float(np.median(np.abs(values))), 1e-9)
    else:
        return
    vectors = np.zeros((t_s.size, 3))
    vectors[:, 2] = thrust_n * scale
    rec.log_static(path, rr.Arrows3D.from_fields(colors=[[0, 229, 255]], radii=[0.006]))
    rec.send(path, t_s, lambda i0, i1: rr.Arrows3D.columns(vectors=vectors[i0:i1]))

