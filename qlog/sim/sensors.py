"""Sensor models: IMU white noise and rotor-harmonic vibration, motion-capture odometry, turbulence.

Everything here is vectorised over time and runs after the integration loop
on the true states sampled at the IMU times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

from qlog import rotations as rot

HARMONICS = 6
"""Vibration harmonics of each rotor's rotation frequency (thesis Appendix A.2.2, Fig. A.4)."""


@dataclass(frozen=True)
class NoiseLevels:
    """White-noise levels. IMU densities are typical MEMS (ICM-20602 class) values.

    gyro_density_rad_s_rthz : gyro noise density, rad/s/sqrt(Hz) (0.01 deg/s/sqrt(Hz))
    accel_density_m_s2_rthz : accelerometer noise density, m/s^2/sqrt(Hz) (~200 ug/sqrt(Hz))
    odom_pos_m, odom_att_rad, odom_vel_m_s, odom_rate_rad_s : per-axis std of motion-capture odometry
    """

    gyro_density_rad_s_rthz: float = 1.75e-4
    accel_density_m_s2_rthz: float = 2.0e-3
    odom_pos_m: float = 1.0e-3
    odom_att_rad: float = 2.0e-3
    odom_vel_m_s: float = 1.0e-2
    odom_rate_rad_s: float = 5.0e-3

    def imu_std(self, fs_hz: float) -> tuple[float, float]:
        """(gyro rad/s, accel m/s^2) per-sample std at sample rate fs_hz (noise bandwidth fs/2)."""
        k = math.sqrt(0.5 * fs_hz)
        return self.gyro_density_rad_s_rthz * k, self.accel_density_m_s2_rthz * k

    def to_dict(self, fs_hz: float) -> dict[str, float]:
        g, a = self.imu_std(fs_hz)
        return {**self.__dict__, "gyro_std_rad_s": g, "accel_std_m_s2": a}


@dataclass(frozen=True)
class Vibration:
    """Rotor vibration seen by the IMU.

    For rotor i with rotation angle phi_i(t) = 2 pi int rpm_i / 60 dt (from the TRUE rotor
    speed), harmonic k = 1..6 and sensor axis j::

        s_j(t) = sum_i sum_k amp_k gain[i, k, j] (rpm_i / reference_rpm)^2 sin(k phi_i + phase[i, k, j])

    amp_k decreases as 1/k; the (rpm)^2 growth is that of an imbalance force.

    Attributes
    ----------
    reference_rpm : float (nominal hover)
    accel_amp_m_s2, gyro_amp_rad_s : (6,)
    accel_gain, gyro_gain, accel_phase_rad, gyro_phase_rad : (n, 6, 3)
    """

    reference_rpm: float
    accel_amp_m_s2: np.ndarray
    gyro_amp_rad_s: np.ndarray
    accel_gain: np.ndarray
    gyro_gain: np.ndarray
    accel_phase_rad: np.ndarray
    gyro_phase_rad: np.ndarray

    def signals(self, phi_rad: np.ndarray, rpm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(accel (N, 3) m/s^2, gyro (N, 3) rad/s) from rotor angles and speeds (N, n)."""
        k = np.arange(1, HARMONICS + 1)
        arg = phi_rad[:, :, None] * k  # (N, n, 6)
        s, c = np.sin(arg), np.cos(arg)
        w = (rpm / self.reference_rpm) ** 2
        s, c = s * w[:, :, None], c * w[:, :, None]
        out = []
        for amp, gain, phase in ((self.accel_amp_m_s2, self.accel_gain, self.accel_phase_rad),
                                 (self.gyro_amp_rad_s, self.gyro_gain, self.gyro_phase_rad)):
            g = amp[None, :, None] * gain  # sin(k phi + p) = sin(k phi) cos p + cos(k phi) sin p
            out.append(np.einsum("tik,ikj->tj", s, g * np.cos(phase)) + np.einsum("tik,ikj->tj", c, g * np.sin(phase)))
        return out[0], out[1]

    def to_dict(self) -> dict[str, Any]:
        return {"harmonics": HARMONICS, "model": "amp_k gain[i,k,j] (rpm_i/reference_rpm)^2 sin(k phi_i + phase[i,k,j])",
                **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}}


def draw_vibration(rng: np.random.Generator, n_rotors: int, reference_rpm: float,
                   accel_amp_m_s2: float = 3.5, gyro_amp_rad_s: float = 0.08) -> Vibration:
    """Random per-rotor, per-harmonic, per-axis gains in [0.5, 1.5] and phases; amplitudes amp / k.

    With the defaults the accelerometer shows ~2 g peak to peak at hover (thesis Fig. A.2).
    """
    k = np.arange(1, HARMONICS + 1)
    shape = (n_rotors, HARMONICS, 3)
    return Vibration(float(reference_rpm), accel_amp_m_s2 / k, gyro_amp_rad_s / k,
                     rng.uniform(0.5, 1.5, shape), rng.uniform(0.5, 1.5, shape),
                     rng.uniform(0, 2 * np.pi, shape), rng.uniform(0, 2 * np.pi, shape))


def rotor_angle(rpm_true: np.ndarray, rpm_cmd: np.ndarray, tau_s: float, dt_s: float,
                phi0_rad: np.ndarray) -> np.ndarray:
    """Rotor angles (N, n) rad at the samples, integrating the exact lag response between samples.

    rpm_true[m] is the speed just after sample m and rpm_cmd[m] the command held until m + 1.
    """
    if tau_s == 0.0:
        rev = rpm_true * dt_s
    else:
        rev = rpm_cmd * dt_s + (rpm_true - rpm_cmd) * tau_s * (1.0 - math.exp(-dt_s / tau_s))
    cum = np.concatenate([np.zeros((1, rpm_true.shape[1])), np.cumsum(rev[:-1], axis=0)])
    return phi0_rad + 2.0 * np.pi / 60.0 * cum


def ou_process(rng: np.random.Generator, n: int, dt_s: float, tau_s: float, std: float, dims: int = 3) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples (n, dims): zero mean, std, correlation time tau_s (exact steps)."""
    phi = math.exp(-dt_s / tau_s)
    e = rng.standard_normal((n, dims)) * std
    e[1:] *= math.sqrt(1.0 - phi * phi)
    zi = (phi * e[0])[None, :]  # start in the stationary distribution: out[0] = e[0]
    out, _ = lfilter([1.0], [1.0, -phi], e[1:], axis=0, zi=zi)
    return np.concatenate([e[:1], out])


def interpolate_states(t_grid: np.ndarray, pos: np.ndarray, vel: np.ndarray, q: np.ndarray, rate: np.ndarray,
                       t_query: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """True states at arbitrary times inside the grid.

    Position is cubic Hermite (with the velocity), velocity and body rate linear,
    attitude slerp: errors are far below the odometry noise at a 2 kHz grid.
    """
    i = np.clip(np.searchsorted(t_grid, t_query, side="right") - 1, 0, len(t_grid) - 2)
    h = t_grid[i + 1] - t_grid[i]
    s = ((t_query - t_grid[i]) / h)[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    p = h00 * pos[i] + h10 * h[:, None] * vel[i] + h01 * pos[i + 1] + h11 * h[:, None] * vel[i + 1]
    v = (1 - s) * vel[i] + s * vel[i + 1]
    w = (1 - s) * rate[i] + s * rate[i + 1]
    return p, v, rot.slerp(t_query, t_grid, q), w


def add_odometry_noise(rng: np.random.Generator, levels: NoiseLevels, pos: np.ndarray, vel: np.ndarray,
                       q: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Motion-capture noise: white on position, velocity, rate; attitude q * exp(d), d white (body)."""
    n = len(pos)
    d = rng.standard_normal((n, 3)) * levels.odom_att_rad
    return (pos + rng.standard_normal((n, 3)) * levels.odom_pos_m,
            vel + rng.standard_normal((n, 3)) * levels.odom_vel_m_s,
            rot.normalize(rot.multiply(q, rot.exp(d))),
            rate + rng.standard_normal((n, 3)) * levels.odom_rate_rad_s)
