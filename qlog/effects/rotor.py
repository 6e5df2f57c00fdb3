"""Rotor family: thrust_scale, motor_lag and rotor_inertia.

thrust_scale multiplies every rotor force, so the thrust and all three rotor torques
(thesis 2.9). motor_lag is the true first-order lag of the rotors behind their commands;
it replaces the vehicle's time_constant, and the rotor speeds (hence every force and
torque) are recomputed from the commands for each candidate tau. rotor_inertia adds the
rotors' angular momentum I_r W_r e3, W_r = sum_i dir_i w_i (thesis 5.3), to the body's:
I dw/dt = tau - I_r dW_r/dt e3 - w x (I w + I_r W_r e3)  (thesis 5.4, the sign that follows
from it; (5.5) as printed has + w x (...)).
"""

from __future__ import annotations

import numpy as np

from qlog.measure.rotors import lag_rotor_rpm, rotor_speeds_rpm
from qlog.units import RAD_S_PER_RPM
from qlog.vehicle import Vehicle

__all__ = ["lagged_bin_means", "net_rotor_spin_rad_s", "rotor_momentum_basis_b", "rotor_speeds_rpm"]


def net_rotor_spin_rad_s(vehicle: Vehicle, rpm: np.ndarray) -> np.ndarray:
    """W_r = sum_i dir_i w_i, rad/s along body +z (thesis 5.3). (N, n) RPM -> (N,)."""
    return (np.asarray(rpm, dtype=float) * vehicle.rotor_dir).sum(axis=1) * RAD_S_PER_RPM


def rotor_momentum_basis_b(rate_b_rad_s: np.ndarray, w_r_rad_s: np.ndarray, w_r_dot_rad_s2: np.ndarray) -> np.ndarray:
    """Torque per unit rotor inertia with the sign it enters the body: -(dW_r/dt e3 + w x W_r e3).

    Parameters
    ----------
    rate_b_rad_s : (N, 3);  w_r_rad_s, w_r_dot_rad_s2 : (N,)

    Returns
    -------
    (N, 3) N m per kg m^2 (rad/s^2)
    """
    w = np.asarray(rate_b_rad_s, dtype=float)
    wr = np.asarray(w_r_rad_s, dtype=float)
    out = np.zeros_like(w)
    out[:, 0] = -w[:, 1] * wr  # -(w x W_r e3) = -W_r (w_y, -w_x, 0)
    out[:, 1] = w[:, 0] * wr
    out[:, 2] = -np.asarray(w_r_dot_rad_s2, dtype=float)
    return out


def lagged_bin_means(t_s: np.ndarray, rpm_cmd: np.ndarray, tau_s: float, vehicle: Vehicle,
                     t_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact averages over the bins [g - h/2, g + h/2) of a uniform grid of the rotor forces and W_r.

    Each command c_k is held on [t_k, t_k+1) and the rotor follows it exactly,
    r(t) = c_k + (r_k - c_k) exp(-(t - t_k) / tau), so with u = r_k - c_k and d = t - t_k::

        int r  = c d + u tau (1 - exp(-d / tau))
        int r^2 = c^2 d + 2 c u tau (1 - exp(-d / tau)) + u^2 tau / 2 (1 - exp(-2 d / tau))

    and the thrust curve a r^2 + b r + c0 (thesis 2.7) integrates term by term; tau = 0 is the
    zero-order hold. Outside the stamps the first / last rotor speed is held.

    Parameters
    ----------
    t_s : (N,) command stamps, s;  rpm_cmd : (N, n) RPM;  tau_s : lag >= 0, s
    vehicle : gives the thrust curve and spin directions
    t_grid : (M,) uniform grid, s

    Returns
    -------
    forces_n : (M, n) mean rotor forces, N;  w_r_rad_s : (M,) mean net rotor spin (thesis 5.3)
    """
    t = np.asarray(t_s, dtype=float)
    c = np.asarray(rpm_cmd, dtype=float)
    r = lag_rotor_rpm(t, c, float(tau_s))
    u = r - c
    a, b, c0 = (float(x) for x in vehicle.thrust_curve_rpm)
    dt = np.append(np.diff(t), 0.0)[:, None]

    def parts(d: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """int_0^d r and int_0^d r^2 on interval k (d (M,) >= 0)."""
        ck, uk, dd = c[k], u[k], d[:, None]
        if tau_s > 0.0:
            x = np.exp(-dd / tau_s)
            e1 = tau_s * (1.0 - x)
            e2 = 0.5 * tau_s * (1.0 - x * x)
        else:
            e1 = e2 = np.zeros_like(dd)
        return ck * dd + uk * e1, ck * ck * dd + 2.0 * ck * uk * e1 + uk * uk * e2

    all_k = np.arange(t.size)
    i1, i2 = parts(dt[:, 0], all_k)
    cum1 = np.vstack([np.zeros((1, c.shape[1])), np.cumsum(i1[:-1], axis=0)])
    cum2 = np.vstack([np.zeros((1, c.shape[1])), np.cumsum(i2[:-1], axis=0)])
    g = np.asarray(t_grid, dtype=float)
    h = float(g[1] - g[0]) if g.size > 1 else 1.0
    edges = np.concatenate([g - 0.5 * h, [g[-1] + 0.5 * h]])
    ec = np.clip(edges, t[0], t[-1])
    k = np.clip(np.searchsorted(t, ec, side="right") - 1, 0, t.size - 1)
    p1, p2 = parts(ec - t[k], k)
    j1, j2 = cum1[k] + p1, cum2[k] + p2
    before = np.minimum(edges - t[0], 0.0)[:, None]
    after = np.maximum(edges - t[-1], 0.0)[:, None]
    j1 = j1 + r[0] * before + r[-1] * after
    j2 = j2 + r[0] ** 2 * before + r[-1] ** 2 * after
    m1, m2 = np.diff(j1, axis=0) / h, np.diff(j2, axis=0) / h
    forces = a * m2 + b * m1 + c0
    return forces, (m1 * vehicle.rotor_dir).sum(axis=1) * RAD_S_PER_RPM
