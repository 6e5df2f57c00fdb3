"""simulate(): a closed-loop flight of the nominal controller on the true vehicle, with sensors.

Timing: the truth is integrated with RK4 on the IMU sample grid (h = 1 / imu_rate_hz);
the controller runs every ``imu_rate_hz / control_rate_hz`` samples and its command takes
effect at once and is held until the next update. Every recorded quantity at a sample
is the value just after any command update at that instant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.effects import validate_effect
from qlog.flight import Flight, FlightMeta, Imu, Motors, Odometry, Reference
from qlog.sim.control import Controller, Gains
from qlog.sim.dynamics import Plant, truth_model
from qlog.sim.result import SimResult, SimStates, default_vehicle
from qlog.sim.sensors import (
    NoiseLevels,
    add_odometry_noise,
    draw_vibration,
    interpolate_states,
    ou_process,
    rotor_angle,
)
from qlog.sim.trajectories import SCENARIOS, Trajectory
from qlog.units import G0_M_S2
from qlog.vehicle import Vehicle, load_vehicle

T0_NS = 4_200_000_000
"""Time since boot at t_s = 0 (the logger starts 4.2 s after power-up)."""

TURBULENCE_DEFAULTS = {"accel_std_m_s2": 0.0, "ang_accel_std_rad_s2": 0.0, "tau_s": 0.3}


def simulate(scenario: str | Trajectory, vehicle: Vehicle | str | Path | None = None,
             effects: Mapping[str, Mapping[str, Any]] | None = None, duration_s: float | None = None,
             seed: int = 0, imu_rate_hz: float = 2000.0, odom_rate_hz: float = 100.0, vibration: bool = True,
             noise: bool = True, turbulence: Mapping[str, float] | None = None,
             control_rate_hz: float | None = None, max_rpm: float | None = None,
             gains: Gains | None = None) -> SimResult:
    """Fly ``scenario`` in closed loop and record IMU, commanded RPM, odometry and reference.

    Parameters
    ----------
    scenario : a name in :data:`SCENARIOS` or a :class:`Trajectory`
    vehicle : nominal vehicle (default :func:`default_vehicle`) or a vehicle.toml path
    effects : hidden effects, catalog name -> parameters (:mod:`qlog.effects`); they act on
        the truth only and override same-named effects of the vehicle file
    duration_s : flight length (default: the scenario's)
    seed : seeds every random draw (noise, vibration gains and phases, turbulence)
    imu_rate_hz, odom_rate_hz : sensor rates
    vibration, noise : rotor-harmonic IMU vibration (:class:`~qlog.sim.sensors.Vibration`);
        white IMU and odometry noise (:class:`~qlog.sim.sensors.NoiseLevels`). Odometry is
        motion capture: true pose, velocity and body rate plus white noise (no differentiation)
    turbulence : None or {"accel_std_m_s2", "ang_accel_std_rad_s2", "tau_s"}: zero-mean
        Ornstein-Uhlenbeck world acceleration and body angular acceleration
    control_rate_hz : default the largest rate <= 1 kHz dividing imu_rate_hz
    max_rpm : rotor command saturation (default: thrust-to-weight 3)
    gains : controller gains

    Returns
    -------
    SimResult
    """
    traj = scenario if isinstance(scenario, Trajectory) else _scenario(scenario, duration_s)
    if isinstance(scenario, Trajectory) and duration_s is not None:
        traj = Trajectory(traj.name, float(duration_s), traj.position, traj.yaw)
    nominal = default_vehicle() if vehicle is None else vehicle
    nominal = load_vehicle(nominal) if isinstance(nominal, (str, Path)) else nominal
    if nominal.gyro_scale is None or nominal.accel_scale is None:
        d = default_vehicle()
        nominal = replace(nominal, gyro_scale=nominal.gyro_scale or d.gyro_scale,
                          accel_scale=nominal.accel_scale or d.accel_scale)
    injected = {name: validate_effect(name, p) for name, p in (effects or {}).items()}
    true_effects = {**nominal.effects, **injected}
    every, control_rate_hz = _control_divider(imu_rate_hz, control_rate_hz)
    h = 1.0 / imu_rate_hz
    n = round(traj.duration_s * imu_rate_hz) + 1
    model = truth_model(nominal, true_effects)
    if 0.0 < model.motor_tau_s < 2.0 * h:
        raise ValueError(f"motor lag {model.motor_tau_s} s must be 0 or at least two IMU periods ({2 * h} s)")
    if model.rotor_inertia_kg_m2 > 0.0 and model.motor_tau_s == 0.0:
        raise ValueError("rotor_inertia needs a motor lag (rotor speeds that jump make dW_r/dt impulsive): "
                         "inject motor_lag too, or give the vehicle a time_constant")
    plant = Plant(model)
    hover_x3_n = np.asarray(3.0 * nominal.mass_kg * G0_M_S2 / nominal.n_rotors)
    max_rpm = float(max_rpm or nominal.rpm_for_force(hover_x3_n))
    ctrl = Controller(nominal, gains or Gains(), max_rpm)
    rng_turb, rng_vib, rng_imu, rng_odom = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))

    t = np.arange(n) * h
    ref = traj.sample(t[::every])
    turb = _turbulence(turbulence, rng_turb, n, h)
    x, rpm_true, rpm_cmd = _fly(plant, ctrl, ref, turb, n, every, h)
    bad = ~np.all(np.isfinite(x), axis=1)
    if bad.any():
        raise ValueError(f"the simulation diverged at t = {t[np.argmax(bad)]:.3f} s: the controller cannot fly "
                         f"{traj.name} with effects {sorted(true_effects)}")
    states = _replay(plant, t, x, rpm_true, rpm_cmd, turb)

    levels = NoiseLevels()
    vib = draw_vibration(rng_vib, nominal.n_rotors, nominal.hover_rpm)
    phi0 = rng_vib.uniform(0, 2 * np.pi, nominal.n_rotors)
    gyro, accel = states.rate_b_rad_s.copy(), states.specific_force_imu_b_m_s2.copy()
    if vibration:
        va, vg = vib.signals(rotor_angle(rpm_true, rpm_cmd, plant.tau, h, phi0), rpm_true)
        accel += va
        gyro += vg
    if noise:
        sg, sa = levels.imu_std(imu_rate_hz)
        gyro += rng_imu.standard_normal(gyro.shape) * sg
        accel += rng_imu.standard_normal(accel.shape) * sa
    odom = _odometry(states, odom_rate_hz, model.odom_delay_s, levels if noise else None, rng_odom)
    streams = {
        "imu": Imu(t, gyro_b_rad_s=gyro, accel_b_m_s2=accel, attrs={"role": "raw"}),
        "motors": Motors(t, rpm=rpm_cmd, attrs={"rpm_source": "commanded"}),
        "odometry": odom,
        "reference": Reference(ref.t_s, pos_w_m=ref.pos_w_m, vel_w_m_s=ref.vel_w_m_s,
                               accel_w_m_s2=ref.accel_w_m_s2, yaw_rad=ref.yaw_rad),
        "motors_true": Motors(t, rpm=rpm_true, attrs={"rpm_source": "measured"}),
    }
    settings = {"simulator": "qlog.sim", "scenario": traj.name, "seed": int(seed), "imu_rate_hz": float(imu_rate_hz),
                "control_rate_hz": control_rate_hz, "odom_rate_hz": float(odom_rate_hz)}
    flight = Flight(FlightMeta(t0_ns=T0_NS, clock="simulated time since boot", name=f"sim_{traj.name}",
                               params=settings), streams)
    err = np.linalg.norm(states.pos_w_m[::every] - ref.pos_w_m, axis=1)
    truth = {
        "scenario": traj.name, "seed": int(seed), "duration_s": float(t[-1]), "t0_ns": T0_NS,
        "rates_hz": {"imu": float(imu_rate_hz), "control": control_rate_hz, "odometry": float(odom_rate_hz)},
        "effects": injected, "vehicle_effects": {k: dict(v) for k, v in nominal.effects.items()},
        "turbulence": None if turbulence is None else _turbulence_params(turbulence),
        "noise": {"enabled": bool(noise), **levels.to_dict(imu_rate_hz)},
        "vibration": {"enabled": bool(vibration), "rotor_angle0_rad": phi0.tolist(), **vib.to_dict()},
        "true_vehicle": model.to_dict(),
        "controller": {**{k: list(v) for k, v in ctrl.gains.__dict__.items()}, "max_rpm": max_rpm,
                       "saturated_commands": ctrl.saturated},
        "tracking": {"pos_rms_m": float(np.sqrt(np.mean(err**2))), "pos_max_m": float(err.max())},
    }
    return SimResult(flight=flight, vehicle=nominal, truth=truth, states=states)


def _scenario(name: str, duration_s: float | None) -> Trajectory:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    return SCENARIOS[name](duration_s)


def _control_divider(imu_rate_hz: float, control_rate_hz: float | None) -> tuple[int, float]:
    if imu_rate_hz <= 0:
        raise ValueError(f"imu_rate_hz must be > 0, got {imu_rate_hz}")
    every = math.ceil(imu_rate_hz / 1000.0 - 1e-9) if control_rate_hz is None else imu_rate_hz / control_rate_hz
    if abs(every - round(every)) > 1e-9 or round(every) < 1:
        raise ValueError(f"control_rate_hz {control_rate_hz} must divide imu_rate_hz {imu_rate_hz}")
    return round(every), float(imu_rate_hz / round(every))


def _turbulence_params(turbulence: Mapping[str, float]) -> dict[str, float]:
    unknown = set(turbulence) - set(TURBULENCE_DEFAULTS)
    if unknown:
        raise ValueError(f"turbulence has no option {min(unknown)!r}; expected {', '.join(TURBULENCE_DEFAULTS)}")
    p = {k: float(turbulence.get(k, v)) for k, v in TURBULENCE_DEFAULTS.items()}
    if p["tau_s"] <= 0 or p["accel_std_m_s2"] < 0 or p["ang_accel_std_rad_s2"] < 0:
        raise ValueError(f"turbulence needs tau_s > 0 and non-negative stds, got {p}")
    return p


def _turbulence(turbulence: Mapping[str, float] | None, rng: np.random.Generator, n: int, h: float):
    if turbulence is None:
        return None
    p = _turbulence_params(turbulence)
    return np.hstack([ou_process(rng, n, h, p["tau_s"], p["accel_std_m_s2"]),
                      ou_process(rng, n, h, p["tau_s"], p["ang_accel_std_rad_s2"])])


def _fly(plant: Plant, ctrl: Controller, ref, turb: np.ndarray | None, n: int, every: int, h: float):
    """The closed loop: states (n, 13), true rotor speeds and held commands (n, n_rotors)."""
    rows = np.column_stack([ref.pos_w_m, ref.vel_w_m_s, ref.accel_w_m_s2, ref.jerk_w_m_s3,
                            ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_accel_rad_s2]).tolist()
    dist = turb.tolist() if turb is not None else [None] * n
    y0 = 0.5 * ref.yaw_rad[0]
    x = [*ref.pos_w_m[0].tolist(), *ref.vel_w_m_s[0].tolist(), math.cos(y0), 0.0, 0.0, math.sin(y0), 0.0, 0.0, 0.0]
    xs, rs, cs = [], [], []
    r: list[float] = []
    cmd: list[float] = []
    for i in range(n):
        if i % every == 0:  # true at i = 0, so r and cmd are set before their first use
            cmd = ctrl.command(x, rows[i // every])
            r = list(cmd) if (i == 0 or plant.tau == 0.0) else r
        xs.append(x)
        rs.append(r)
        cs.append(cmd)
        if i + 1 < n:
            x = plant.step(x, r, cmd, h, dist[i], dist[i + 1])
            r = plant.rotor_at(r, cmd, h)[0]
    return np.array(xs), np.array(rs), np.array(cs)


def _replay(plant: Plant, t: np.ndarray, x: np.ndarray, rpm_true: np.ndarray, rpm_cmd: np.ndarray,
            turb: np.ndarray | None) -> SimStates:
    """True accelerations at every sample, from the same physics the loop integrated."""
    rpm_dot = (rpm_cmd - rpm_true) / plant.tau if plant.tau > 0 else np.zeros_like(rpm_true)
    wrench = plant.wrench(list(rpm_true.T), list(rpm_dot.T))
    v, q, w = x[:, 3:6], x[:, 6:10], x[:, 10:13]
    acc = np.column_stack(plant.accelerations(v.T, q.T, w.T, wrench, None if turb is None else turb.T))
    a_w, alpha_b = acc[:, :3], acc[:, 3:]
    f_b = rot.rotate_inverse(q, a_w + np.array([0.0, 0.0, G0_M_S2]))  # R^T (a - g)
    r = plant.model.imu_pos_b_m
    f_imu = f_b + np.cross(alpha_b, r) + np.cross(w, np.cross(w, r))
    return SimStates(t_s=t, pos_w_m=x[:, :3], vel_w_m_s=v, accel_w_m_s2=a_w, q_wb=q, rate_b_rad_s=w,
                     ang_accel_b_rad_s2=alpha_b, specific_force_b_m_s2=f_b, specific_force_imu_b_m_s2=f_imu,
                     rotor_rpm=rpm_true, rotor_rpm_cmd=rpm_cmd,
                     disturbance=np.zeros((len(t), 6)) if turb is None else turb)


def _odometry(s: SimStates, rate_hz: float, delay_s: float, levels: NoiseLevels | None,
              rng: np.random.Generator) -> Odometry:
    """Motion capture at rate_hz; the sample stamped t holds the true state at t - delay_s."""
    t_end = float(s.t_s[-1])
    k0 = math.ceil(max(delay_s, 0.0) * rate_hz - 1e-9)
    k1 = math.floor((t_end + delay_s) * rate_hz + 1e-9)
    stamps = np.arange(k0, k1 + 1) / rate_hz
    stamps = stamps[(stamps - delay_s >= -1e-12) & (stamps - delay_s <= t_end + 1e-12)]
    tq = np.clip(stamps - delay_s, 0.0, t_end)
    p, v, q, w = interpolate_states(s.t_s, s.pos_w_m, s.vel_w_m_s, s.q_wb, s.rate_b_rad_s, tq)
    if levels is not None:
        p, v, q, w = add_odometry_noise(rng, levels, p, v, q, w)
    return Odometry(stamps, pos_w_m=p, vel_w_m_s=v, q_wb=q, rate_b_rad_s=w,
                    attrs={"vel_derived": False, "rate_derived": False})
