"""Learning targets: what the nominal model misses, measured on a log (thesis (4.64), (5.11)).

Acceleration disturbance, world ENU (or body FLU), m/s^2::

    velocity        y = dv/dt - (u z + g)                  thesis (4.64), dv/dt noncausal
    specific_force  y = R (f_meas - u e3)                  same quantity from the accelerometer
                                                           (thesis 6.2: GPS velocity at 5 Hz is too slow)

Angular-acceleration disturbance, body FLU, rad/s^2::

    y = alpha - I^-1 (tau - w x I w)                       thesis (5.11); alpha from the notch-filtered,
                                                           smoothed, differentiated gyro; tau from the
                                                           rotors through the mixer (2.9)

``u`` is the mass-normalised collective thrust: from the rotors (rotor speeds through the
vehicle's lag and thrust curve, / mass), from a thrust setpoint in newtons (/ mass), or from a
normalised thrust setpoint scaled by a hover-thrust calibration ``u = k thrust_norm`` with
``k = G0 / hover_thrust`` (given) or the least-squares ``k`` over the in-air samples (estimated).

Derivatives are noncausal (thesis 6.8): Savitzky-Golay (default) or an RTS smoother. The
nominal term is smoothed by the same Savitzky-Golay window so both sides of the subtraction
have the same bandwidth. The gyro (and a fast accelerometer) first pass a zero-phase
rotor-harmonic notch cascade (:mod:`qlog.measure.notch`, forward then backward, aliased lines
at their folded frequency), the one ``qlog gap`` uses.

Samples: inside the flight's take-off..landing segments, trimmed 2 s at each end (land detectors
call take-off while the rotors spool up on the ground) and without samples whose thrust is below
half the weight; a flight without segments (a simulation) keeps all but half a smoothing window
at each end. Every choice made is recorded in :attr:`Targets.method`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.dynamics.nominal import nominal_ang_accel_b, rotor_forces_n
from qlog.dynamics.target_sources import (
    ThrustSource,
    attitude_at,
    calibrate_hover,
    find_stream,
    hold_last,
    in_air_mask,
    lowpass,
    missing_data,
    notch_filter,
    resample,
    rotor_rpm,
    savgol_window_s,
    thrust_floor,
    thrust_source,
    to_grid,
    white_noise_std,
)
from qlog.errors import MissingDataError
from qlog.flight import Flight, Imu, Odometry, Stream
from qlog.models import FeatureSpec, build_inputs
from qlog.signal.smoothing import rts_smooth, savgol_derivative
from qlog.units import GRAVITY_W_M_S2
from qlog.vehicle import Vehicle

__all__ = ["ObserverInput", "Targets", "accel_targets", "angular_targets", "build_targets"]

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ObserverInput:
    """What a causal disturbance observer sees, at the data rate (thesis 2.4).

    t_s : (M,) s;  state : (M, 3) measured velocity (m/s, world) or body rate (rad/s, body);
    nominal : (M, 3) predicted acceleration u z + g (m/s^2, world) or angular acceleration
    I^-1 (tau - w x I w) (rad/s^2, body), both causal (no smoothing across samples).
    """

    t_s: np.ndarray
    state: np.ndarray
    nominal: np.ndarray
    frame: str


@dataclass(frozen=True)
class Targets:
    """A disturbance target and the model inputs on one time grid.

    Attributes
    ----------
    kind : ``"accel"`` or ``"angular"``
    t_s : (N,) s since the flight's t0
    y : (N, 3) disturbance (measured minus nominal), ``unit`` in ``frame``
    measured, nominal : (N, 3) the two sides of the subtraction
    frame : ``"world"`` (ENU) or ``"body"`` (FLU)
    unit : ``"m/s^2"`` or ``"rad/s^2"``
    inputs : keyword arrays of :func:`qlog.models.build_inputs` on the same grid
        (pos_w_m, vel_w_m_s, vel_b_m_s, q_wb, yaw_rad, uz_w_m_s2, thrust_accel_m_s2, rate_b_rad_s, rpm)
    observer : data for the causal observer replay, or None
    method : JSON-able description of the construction (sources, derivative, windows, notch, ...)
    name : the flight's name
    correlation_s : span over which the smoothing correlates the target's noise, s (0: none);
        samples this far apart carry nearly independent noise
    """

    kind: str
    t_s: np.ndarray
    y: np.ndarray
    measured: np.ndarray
    nominal: np.ndarray
    frame: str
    unit: str
    inputs: Mapping[str, np.ndarray]
    observer: ObserverInput | None
    method: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""
    correlation_s: float = 0.0

    @property
    def n(self) -> int:
        """Number of samples N."""
        return int(self.t_s.size)

    def take(self, index: np.ndarray | slice) -> Targets:
        """The selected samples (observer input kept whole: it replays the full log causally)."""
        return replace(self, t_s=self.t_s[index], y=self.y[index], measured=self.measured[index],
                       nominal=self.nominal[index], inputs={k: v[index] for k, v in self.inputs.items()})

    def features(self, spec: FeatureSpec) -> np.ndarray:
        """Design matrix (N, d) of ``spec`` (raises MissingDataError for an absent quantity)."""
        X, _ = build_inputs(spec, n_samples=self.n, **self.inputs)
        return X


# -- acceleration target -----------------------------------------------------------------------------------

def accel_targets(flight: Flight, vehicle: Vehicle | None = None, *, source: str = "auto",
                  thrust: str = "auto", derivative: str = "savgol", window_s: float = 0.25,
                  polyorder: int = 3, frame: str = "world", rate_hz: float = 100.0,
                  hover_thrust: float | None = None, cutoff_hz: float = 15.0, in_air: bool = True) -> Targets:
    """Acceleration disturbance a_d, thesis (4.64), from velocity or the accelerometer.

    Parameters
    ----------
    flight : needs odometry velocity (``source="velocity"``) or IMU accel (``"specific_force"``), and a
        thrust source (motors rpm + vehicle, thrust_n + vehicle, or thrust_norm)
    vehicle : the nominal vehicle (mass, thrust curve, lag); None only with ``thrust_norm``
    source : ``"velocity"``, ``"specific_force"`` or ``"auto"`` (velocity when it comes at >= 20 Hz or
        there is no accelerometer at >= 50 Hz, else the specific force)
    thrust : ``"rotors"``, ``"thrust_n"``, ``"thrust_norm"`` or ``"auto"`` (in that order of preference)
    derivative : ``"savgol"`` (Savitzky-Golay, ``window_s``, ``polyorder``), ``"rts"`` (constant-acceleration
        RTS smoother of the velocity, bandwidth matched to the window) or ``"difference"`` (the one-step
        difference of (4.64), no smoothing)
    frame : ``"world"`` (ENU) or ``"body"`` (FLU)
    rate_hz : grid rate of the specific-force target (the velocity target uses the odometry stamps)
    hover_thrust : normalised hover thrust for ``thrust_norm`` (None: estimated)
    cutoff_hz : zero-phase low-pass of the accelerometer and thrust for the specific-force target
    in_air : keep only samples inside the flight's take-off..landing segments (when it has any)

    Returns
    -------
    Targets with ``y`` (N, 3) m/s^2
    """
    if frame not in ("world", "body"):
        raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
    if derivative not in ("savgol", "rts", "difference"):
        raise ValueError(f"derivative must be 'savgol', 'rts' or 'difference', got {derivative!r}")
    if source not in ("auto", "velocity", "specific_force"):
        raise ValueError(f"source must be 'auto', 'velocity' or 'specific_force', got {source!r}")
    vel = find_stream(flight, "odometry", "vel_w_m_s") or find_stream(flight, "odometry", "pos_w_m")
    imu = find_stream(flight, "imu", "accel_b_m_s2")
    sf_ok = imu is not None and (frame == "body" or find_stream(flight, "odometry", "q_wb") is not None)
    if source == "auto":
        sf_fast = sf_ok and imu is not None and imu[1].rate_hz >= 50.0
        if vel is not None and (vel[1].rate_hz >= 20.0 or not sf_fast):
            source = "velocity"
        elif sf_ok:
            source = "specific_force"
        else:
            raise missing_data("accel target", "odometry velocity (vel_w_m_s) or position, or an "
                               "accelerometer (accel_b_m_s2) with an attitude (q_wb; frame='body' needs only "
                               "the accelerometer)", flight)
    if source == "velocity" and vel is None:
        raise missing_data("accel target from velocity", "odometry velocity (vel_w_m_s) or position", flight)
    if source == "specific_force" and imu is None:
        raise missing_data("accel target from the specific force", "IMU accelerometer data (accel_b_m_s2)",
                           flight)
    th = thrust_source(flight, vehicle, thrust, hover_thrust)
    method: dict[str, Any] = {"target": "accel", "equation": "thesis (4.64)", "source": source,
                              "frame": frame, **th.info}
    if source == "velocity":
        parts = _accel_from_velocity(flight, vel, th, derivative, window_s, polyorder, in_air, method)
    else:
        parts = _accel_from_specific_force(flight, imu, vel, th, rate_hz, cutoff_hz, frame, in_air, method)
    t, meas_w, nom_w, q, inputs, obs = parts
    method.update(th.info)  # the hover-thrust calibration, if any
    if frame == "body":
        if q is None:
            meas, nom = meas_w, nom_w  # the specific-force body target needs no attitude
        else:
            meas = rot.rotate_inverse(q, meas_w - GRAVITY_W_M_S2)
            nom = rot.rotate_inverse(q, nom_w - GRAVITY_W_M_S2)
    else:
        meas, nom = meas_w, nom_w
    return Targets("accel", t, meas - nom, meas, nom, frame, "m/s^2", inputs, obs, method, flight.meta.name,
                   float(method["correlation_s"]))


def _state_inputs(flight: Flight, t: np.ndarray, q: np.ndarray | None, vel_w: np.ndarray | None,
                  th: ThrustSource, u: np.ndarray | None) -> dict[str, np.ndarray]:
    """Model inputs resampled onto the grid ``t``."""
    out: dict[str, np.ndarray] = {}
    pos = find_stream(flight, "odometry", "pos_w_m")
    if pos is not None and isinstance(pos[1], Odometry) and pos[1].pos_w_m is not None:
        out["pos_w_m"] = resample(pos[1].t_s, pos[1].pos_w_m, t)
    if vel_w is not None:
        out["vel_w_m_s"] = vel_w
    if q is not None:
        out["q_wb"] = q
        out["yaw_rad"] = rot.to_euler_zyx(q)[:, 2]
        if vel_w is not None:
            out["vel_b_m_s"] = rot.rotate_inverse(q, vel_w)
        if u is not None:
            out["uz_w_m_s2"] = u[:, None] * rot.rotate(q, E3)
    if u is not None:
        out["thrust_accel_m_s2"] = u
    rate = _body_rates(flight)
    if rate is not None:
        out["rate_b_rad_s"] = to_grid(rate[1].t_s, rate[2], t)
    if th.rpm is not None:
        out["rpm"] = to_grid(th.rpm[0], th.rpm[1], t)
    return out


def _body_rates(flight: Flight) -> tuple[str, Stream, np.ndarray] | None:
    """Body rates (N, 3) rad/s FLU: the IMU gyro, else the odometry rates; with the stream and its name."""
    found = find_stream(flight, "imu", "gyro_b_rad_s") or find_stream(flight, "odometry", "rate_b_rad_s")
    if found is None:
        return None
    name, s = found
    if isinstance(s, Imu) and s.gyro_b_rad_s is not None:
        return name, s, s.gyro_b_rad_s
    if isinstance(s, Odometry) and s.rate_b_rad_s is not None:
        return name, s, s.rate_b_rad_s
    return None


def _accel_from_velocity(flight, vel, th: ThrustSource, derivative, window_s, polyorder, in_air, method):
    name, od = vel
    t = od.t_s
    if od.vel_w_m_s is not None:
        v = np.asarray(od.vel_w_m_s, dtype=float)
        vsrc = f"{name}.vel_w_m_s"
    else:
        v = savgol_derivative(t, od.pos_w_m, window_s, polyorder, deriv=1)
        vsrc = f"{name}.pos_w_m, Savitzky-Golay derivative"
    att = attitude_at(flight, t)
    if att is None:
        raise missing_data("accel target from velocity", "an attitude (q_wb) for the thrust direction z",
                           flight)
    q, att_name = att
    u_raw = to_grid(th.t_s, th.u, t)
    cover = (t >= th.t_s[0]) & (t <= th.t_s[-1])
    trim = savgol_window_s(t, window_s, polyorder) if derivative != "difference" else 0.0
    air, air_note = in_air_mask(flight, t, trim, in_air)
    mask = cover & air
    if derivative == "savgol":
        acc = savgol_derivative(t, v, window_s, polyorder, deriv=1)
        vs = savgol_derivative(t, v, window_s, polyorder, deriv=0)
        dnote = (f"Savitzky-Golay derivative of the velocity, window "
                 f"{savgol_window_s(t, window_s, polyorder):.3g} s, polyorder {polyorder}")
    elif derivative == "rts":
        std = white_noise_std(v)
        f_c = (polyorder + 1) / (3.2 * savgol_window_s(t, window_s, polyorder))
        psd = std**2 * (2 * math.pi * f_c) ** 6
        sm = rts_smooth(t, v, psd, std)
        acc, vs = sm.vel, sm.pos
        dnote = (f"RTS smoother (constant-acceleration model on the velocity), noise std {std:.3g} m/s "
                 f"estimated from third differences, jerk PSD {psd:.3g} for a {f_c:.3g} Hz bandwidth")
    else:
        acc = np.vstack([np.diff(v, axis=0) / np.diff(t)[:, None], np.full((1, 3), np.nan)])
        vs = v
        mask = mask & np.isfinite(acc[:, 0])
        dnote = "one-step difference (v_t+1 - v_t) / dT, thesis (4.64) literally, no smoothing"
    if th.calibrate:
        z = rot.rotate(q, E3)
        u_raw = u_raw * calibrate_hover(th, np.einsum("ij,ij->i", acc - GRAVITY_W_M_S2, z), u_raw, mask)
    mask &= thrust_floor(flight, u_raw, in_air)
    uz = u_raw[:, None] * rot.rotate(q, E3)
    if derivative == "difference":
        nom = uz + GRAVITY_W_M_S2
    else:
        # same smoothing on both sides of (4.64): equal bandwidths, no artificial residual
        nom = savgol_derivative(t, uz, window_s, polyorder, deriv=0) + GRAVITY_W_M_S2
    method.update({"correlation_s": 0.0 if derivative == "difference" else trim, "velocity": vsrc,
                   "attitude": att_name, "derivative": derivative, "derivative_detail": dnote,
                   "nominal_smoothing": "none" if derivative == "difference" else
                   "Savitzky-Golay smoothing with the same window", "grid": f"{name} stamps "
                   f"({od.rate_hz:.3g} Hz)", "samples": air_note})
    obs = ObserverInput(t, v, uz + GRAVITY_W_M_S2, "world")
    inputs = _state_inputs(flight, t, q, vs, th, u_raw)
    return (t[mask], acc[mask], nom[mask], q[mask], {k: a[mask] for k, a in inputs.items()}, obs)


def _accel_from_specific_force(flight, imu, vel, th: ThrustSource, rate_hz, cutoff_hz, frame, in_air, method):
    name, s = imu
    ti, f = s.t_s, np.asarray(s.accel_b_m_s2, dtype=float)
    fs = s.rate_hz
    notch_note = "none"
    if th.rpm is not None and fs >= 200.0:
        f, notch_note = notch_filter(ti, f, th.rpm, zero_phase=True, band_hz=cutoff_hz)
    aliased = fs < 2.5 * cutoff_hz
    f_lp = lowpass(ti, f, cutoff_hz)
    u_i = resample(th.t_s, th.u, ti)
    u_lp = lowpass(ti, u_i[:, None], cutoff_hz)[:, 0]
    t0, t1 = max(ti[0], th.t_s[0]), min(ti[-1], th.t_s[-1])
    qs = find_stream(flight, "odometry", "q_wb")
    if qs is None and frame == "world":
        raise missing_data("accel target in the world frame",
                           "an attitude (q_wb) to rotate the specific force", flight)
    if qs is not None:
        t0, t1 = max(t0, qs[1].t_s[0]), min(t1, qs[1].t_s[-1])
    q_src = qs[1].q_wb if qs is not None and isinstance(qs[1], Odometry) else None
    t = np.arange(math.ceil(t0 * rate_hz), math.floor(t1 * rate_hz) + 1) / rate_hz
    fg = to_grid(ti, f_lp, t)
    ug = resample(ti, u_lp, t)
    air, air_note = in_air_mask(flight, t, 2.0 / cutoff_hz, in_air)
    if th.calibrate:
        k = calibrate_hover(th, fg[:, 2], ug, air)
        ug, th_u = k * ug, k * th.u
    else:
        th_u = th.u
    air &= thrust_floor(flight, ug, in_air)
    q = None if qs is None or q_src is None else rot.slerp(t, qs[1].t_s, q_src)
    nom_b = ug[:, None] * E3
    if q is not None:
        meas, nom = rot.rotate(q, fg) + GRAVITY_W_M_S2, rot.rotate(q, nom_b) + GRAVITY_W_M_S2
    else:
        meas, nom = fg, nom_b
    method.update({"correlation_s": 1.0 / cutoff_hz, "accelerometer": f"{name} ({fs:.4g} Hz)",
                   "notch": notch_note,
                   "lowpass": f"zero-phase 4th-order Butterworth at {cutoff_hz:g} Hz on accel and thrust"
                   + ("; WARNING: the accelerometer rate is below 2.5x the cutoff, vibration may alias"
                      if aliased else ""),
                   "derivative": "none (specific force measured directly)", "grid": f"uniform {rate_hz:g} Hz",
                   "samples": air_note, "attitude": qs[0] if qs is not None else "none (body frame)"})
    vel_g, obs = None, None
    if vel is not None and vel[1].vel_w_m_s is not None:
        vn, vs = vel
        vel_g = resample(vs.t_s, vs.vel_w_m_s, t)
        qo = attitude_at(flight, vs.t_s)
        if qo is not None:
            uo = to_grid(th.t_s, th_u, vs.t_s)
            obs = ObserverInput(vs.t_s, np.asarray(vs.vel_w_m_s, float),
                                uo[:, None] * rot.rotate(qo[0], E3) + GRAVITY_W_M_S2, "world")
        method["velocity"] = f"{vn}.vel_w_m_s linearly interpolated to the grid (inputs only)"
    inputs = _state_inputs(flight, t, q, vel_g, th, ug)
    q_out = None if q is None else q[air]
    return t[air], meas[air], nom[air], q_out, {k: a[air] for k, a in inputs.items()}, obs


# -- angular-acceleration target ---------------------------------------------------------------------------

def angular_targets(flight: Flight, vehicle: Vehicle | None, *, window_s: float = 0.04, polyorder: int = 3,
                    rate_hz: float = 200.0, harmonics: int = 6, notch_q: float = 5.0,
                    in_air: bool = True) -> Targets:
    """Angular-acceleration disturbance alpha - I^-1 (tau - w x I w), thesis (5.11), body FLU.

    Parameters
    ----------
    flight : needs a gyro (IMU gyro_b_rad_s, else odometry rate_b_rad_s) and rotor speeds (motors rpm)
    vehicle : the nominal vehicle (inertia, mixer, thrust curve, lag)
    window_s, polyorder : Savitzky-Golay window of the gyro derivative (and of the nominal term)
    rate_hz : output grid rate
    harmonics, notch_q : rotor-harmonic notches applied (zero-phase) before differentiating

    Returns
    -------
    Targets with ``y`` (N, 3) rad/s^2, body frame
    """
    if vehicle is None:
        raise ValueError("the angular target needs a vehicle (inertia, mixer, thrust curve)")
    gyro = _body_rates(flight)
    rotors = rotor_rpm(flight, vehicle)
    if gyro is None or rotors is None:
        raise missing_data("angular target", "a gyro (imu gyro_b_rad_s or odometry rate_b_rad_s) and rotor "
                           "speeds (a motors stream with rpm)", flight)
    if rotors[1].shape[1] != vehicle.n_rotors:
        raise MissingDataError(f"motors stream {rotors[2]['stream']} has {rotors[1].shape[1]} rotors; the "
                               f"vehicle {vehicle.name} has {vehicle.n_rotors}")
    gname, g, w_gyro = gyro
    tg = g.t_s
    w_raw = np.asarray(w_gyro, dtype=float)
    rpm_g = resample(rotors[0], rotors[1], tg)
    fs = g.rate_hz
    if fs >= 4.0 * harmonics:
        band = (polyorder + 1) / (3.2 * savgol_window_s(tg, window_s, polyorder))  # the derivative's -3 dB
        # split at the band, not twice it: no sharp low-pass follows to remove what leaks below the split
        w_f, notch_note = notch_filter(tg, w_raw, (rotors[0], rotors[1]), True, harmonics, notch_q, band_hz=band,
                                       split_hz=band)
        w_c, _ = notch_filter(tg, w_raw, (rotors[0], rotors[1]), False, harmonics, notch_q, band_hz=band)
    else:
        w_f = w_c = w_raw
        notch_note = f"none (gyro at {fs:.3g} Hz)"
    alpha = savgol_derivative(tg, w_f, window_s, polyorder, deriv=1)
    w_s = savgol_derivative(tg, w_f, window_s, polyorder, deriv=0)
    # same smoothing on both sides of (5.11)
    nom = savgol_derivative(tg, nominal_ang_accel_b(vehicle, w_s, rpm_g), window_s, polyorder, deriv=0)
    t0, t1 = max(tg[0], rotors[0][0]), min(tg[-1], rotors[0][-1])
    t = np.arange(math.ceil(t0 * rate_hz), math.floor(t1 * rate_hz) + 1) / rate_hz
    a_g, n_g, w_g, r_g = (to_grid(tg, a, t) for a in (alpha, nom, w_s, rpm_g))
    air, air_note = in_air_mask(flight, t, savgol_window_s(tg, window_s, polyorder), in_air)
    air &= thrust_floor(flight, rotor_forces_n(vehicle, r_g).sum(axis=1) / vehicle.mass_kg, in_air)
    # the observer sees the causally filtered gyro sampled at the grid, as onboard
    w_obs = hold_last(tg, lowpass(tg, w_c, 0.4 * rate_hz, zero_phase=False), t)
    obs = ObserverInput(t, w_obs, nominal_ang_accel_b(vehicle, w_obs, hold_last(tg, rpm_g, t)), "body")
    att = attitude_at(flight, t)
    inputs: dict[str, np.ndarray] = {"rate_b_rad_s": w_g, "rpm": r_g}
    od = find_stream(flight, "odometry", "vel_w_m_s")
    if od is not None and isinstance(od[1], Odometry) and od[1].vel_w_m_s is not None:
        inputs["vel_w_m_s"] = resample(od[1].t_s, od[1].vel_w_m_s, t)
    if att is not None:
        inputs["q_wb"], inputs["yaw_rad"] = att[0], rot.to_euler_zyx(att[0])[:, 2]
        if "vel_w_m_s" in inputs:
            inputs["vel_b_m_s"] = rot.rotate_inverse(att[0], inputs["vel_w_m_s"])
    pos = find_stream(flight, "odometry", "pos_w_m")
    if pos is not None and isinstance(pos[1], Odometry) and pos[1].pos_w_m is not None:
        inputs["pos_w_m"] = resample(pos[1].t_s, pos[1].pos_w_m, t)
    corr = savgol_window_s(tg, window_s, polyorder)
    method = {"target": "angular", "equation": "thesis (5.11)", "correlation_s": corr, "frame": "body",
              "gyro": f"{gname} ({fs:.4g} Hz)", "notch": notch_note, **rotors[2],
              "derivative": f"Savitzky-Golay derivative of the notched gyro, window {corr:.3g} s, "
                            f"polyorder {polyorder}",
              "nominal": "I^-1 (tau - w x I w), tau through the mixer (2.9), Savitzky-Golay smoothed alike",
              "grid": f"uniform {rate_hz:g} Hz", "samples": air_note}
    return Targets("angular", t[air], a_g[air] - n_g[air], a_g[air], n_g[air], "body", "rad/s^2",
                   {k: v[air] for k, v in inputs.items()}, obs, method, flight.meta.name, corr)


def build_targets(flight: Flight, vehicle: Vehicle | None, target: str = "accel", **options: Any) -> Targets:
    """:func:`accel_targets` (``target="accel"``) or :func:`angular_targets` (``"angular"``)."""
    if target == "accel":
        return accel_targets(flight, vehicle, **options)
    if target == "angular":
        return angular_targets(flight, vehicle, **options)
    raise ValueError(f"target must be 'accel' or 'angular', got {target!r}")
