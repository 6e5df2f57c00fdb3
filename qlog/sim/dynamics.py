"""Truth dynamics: the rigid body (thesis 2.6) driven by the rotors, plus the injected effects.

The physics is written once, in :func:`rotor_wrench` and :func:`body_accelerations`,
with plain arithmetic so the same code runs on Python floats inside the
integration loop and on (N,) arrays afterwards (the IMU's true acceleration and
angular acceleration at every sample come from that second, vectorised call).

State ``x = (p_w (3), v_w (3), q_wb (4), w_b (3))`` in m, m/s, Hamilton (w, x, y, z), rad/s.
Rotor speeds are not states: between two commands they follow the exact
first-order solution ``r(t) = r_cmd + (r0 - r_cmd) exp(-t / tau)`` (or step, tau = 0).

Rotor angular momentum follows thesis (5.3)-(5.4) with W_r = sum_i dir_i w_i (rad/s,
dir +1 = CCW from above, i.e. along +z body): I dw/dt = tau - I_r dW_r/dt e3 - w x (I w + I_r W_r e3).
Eq. (5.5) as printed has "+ w x (...)"; the sign here is the one that follows from (5.4).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.units import G0_M_S2, RAD_S_PER_RPM
from qlog.vehicle import Vehicle


@dataclass(frozen=True)
class TruthModel:
    """The true vehicle: the nominal vehicle with the injected effects applied.

    Attributes (SI; body FLU, world ENU)
    ------------------------------------
    mass_kg : float
    inertia_kg_m2 : (3, 3) true inertia (inertia_error applied)
    thrust_curve_rpm : (3,) true curve = thrust_scale * nominal curve
    torque_arm_m : (n, 3) per-rotor torque per newton of rotor force, p_i x e3 - dir_i c_tau e3 (thesis 2.9)
    rotor_dir : (n,)
    motor_tau_s : float, true first-order motor lag
    rotor_inertia_kg_m2 : float, I_r of thesis (5.3)
    linear_drag_1_s, quadratic_drag_1_m, force_bias_w_m_s2, torque_bias_b_nm, imu_pos_b_m : (3,)
    odom_delay_s : float
    """

    mass_kg: float
    inertia_kg_m2: np.ndarray
    thrust_curve_rpm: np.ndarray
    torque_arm_m: np.ndarray
    rotor_dir: np.ndarray
    motor_tau_s: float = 0.0
    rotor_inertia_kg_m2: float = 0.0
    linear_drag_1_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quadratic_drag_1_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_bias_w_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    torque_bias_b_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    imu_pos_b_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    odom_delay_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (lists and floats)."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in self.__dict__.items()}


def truth_model(vehicle: Vehicle, effects: Mapping[str, Mapping[str, Any]]) -> TruthModel:
    """Apply validated catalog effects to the nominal ``vehicle``.

    ``motor_lag`` *replaces* the vehicle's time_constant: the true lag is ``tau``.
    ``inertia_error`` scales the inertia as S^(1/2) I S^(1/2), S = diag(scale): for a
    diagonal inertia that is the elementwise product, and it keeps I symmetric.
    """
    e = {k: dict(v) for k, v in effects.items()}

    def vec(name: str, key: str) -> np.ndarray:
        return np.asarray(e[name][key], dtype=float) if name in e else np.zeros(3)

    scale = float(e.get("thrust_scale", {}).get("scale", 1.0))
    inertia = np.array(vehicle.inertia_kg_m2, dtype=float)
    if "inertia_error" in e:
        s = np.sqrt(np.asarray(e["inertia_error"]["scale"], dtype=float))
        inertia = s[:, None] * inertia * s[None, :]
    e3 = np.array([0.0, 0.0, 1.0])
    arm = np.cross(vehicle.rotor_pos_b_m, e3) - np.outer(vehicle.rotor_dir, e3) * vehicle.torque_coefficient_m
    return TruthModel(
        mass_kg=float(vehicle.mass_kg), inertia_kg_m2=inertia,
        thrust_curve_rpm=scale * np.asarray(vehicle.thrust_curve_rpm, dtype=float),
        torque_arm_m=arm, rotor_dir=np.asarray(vehicle.rotor_dir, dtype=float),
        motor_tau_s=float(e["motor_lag"]["tau"]) if "motor_lag" in e else float(vehicle.time_constant_s),
        rotor_inertia_kg_m2=float(e.get("rotor_inertia", {}).get("inertia", 0.0)),
        linear_drag_1_s=vec("linear_drag", "d"), quadratic_drag_1_m=vec("quadratic_drag", "c"),
        force_bias_w_m_s2=vec("force_bias", "accel"), torque_bias_b_nm=vec("torque_bias", "torque"),
        imu_pos_b_m=vec("imu_offset", "position"),
        odom_delay_s=float(e.get("time_offset", {}).get("delay", 0.0)),
    )


class Plant:
    """The truth model compiled to Python floats, for the integration loop and vectorised replay.

    :meth:`wrench` and :meth:`accelerations` use only arithmetic, so their inputs may be
    floats or equally shaped arrays.
    """

    def __init__(self, m: TruthModel) -> None:
        self.model = m
        self.mass = float(m.mass_kg)
        self.a, self.b, self.c = (float(x) for x in m.thrust_curve_rpm)
        self.arms = [tuple(float(x) for x in row) for row in m.torque_arm_m]
        self.dirs = [float(d) * RAD_S_PER_RPM for d in m.rotor_dir]
        self.tau = float(m.motor_tau_s)
        self.ir = float(m.rotor_inertia_kg_m2)
        self.inertia = m.inertia_kg_m2.ravel().tolist()
        self.inertia_inv = np.linalg.inv(m.inertia_kg_m2).ravel().tolist()
        self.drag_d = m.linear_drag_1_s.tolist()
        self.drag_c = m.quadratic_drag_1_m.tolist()
        self.has_drag = bool(np.any(m.linear_drag_1_s) or np.any(m.quadratic_drag_1_m))
        self.force_bias = m.force_bias_w_m_s2.tolist()
        self.torque_bias = m.torque_bias_b_nm.tolist()

    def wrench(self, rpm, rpm_dot) -> tuple:
        """Thrust, body torque and rotor angular momentum from rotor speeds.

        Parameters
        ----------
        rpm, rpm_dot : sequence of n floats or of n (N,) arrays
            True rotor speeds (RPM) and their time derivatives (RPM/s).

        Returns
        -------
        (thrust_n, tx, ty, tz, w_r, w_r_dot)
            Collective thrust (N); rotor torque about body x, y, z (N m, thesis 2.9);
            W_r = sum_i dir_i w_i and its derivative (rad/s, rad/s^2; thesis 5.3).
        """
        a, b, c = self.a, self.b, self.c
        thrust = tx = ty = tz = w_r = w_r_dot = 0.0
        for r, rd, (px, py, pz), d in zip(rpm, rpm_dot, self.arms, self.dirs):
            f = (a * r + b) * r + c  # thesis (2.7)
            thrust = thrust + f
            tx, ty, tz = tx + px * f, ty + py * f, tz + pz * f
            w_r = w_r + d * r
            w_r_dot = w_r_dot + d * rd
        return thrust, tx, ty, tz, w_r, w_r_dot

    def accelerations(self, v, q, w, wrench, dist=None) -> tuple:
        """Linear acceleration (world) and angular acceleration (body) of the true vehicle.

        Parameters
        ----------
        v : (vx, vy, vz) m/s world;  q : (qw, qx, qy, qz) q_wb;  w : (wx, wy, wz) rad/s body
        wrench : the output of :meth:`wrench`
        dist : optional (ax, ay, az, alx, aly, alz) turbulence, m/s^2 world and rad/s^2 body

        Returns
        -------
        (ax, ay, az, alx, aly, alz) m/s^2 world, rad/s^2 body
        """
        vx, vy, vz = v
        qw, qx, qy, qz = q
        wx, wy, wz = w
        thrust, tx, ty, tz, w_r, w_r_dot = wrench
        r02, r12, r22 = 2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)
        u = thrust / self.mass
        fx, fy, fz = self.force_bias
        ax, ay, az = r02 * u + fx, r12 * u + fy, r22 * u - G0_M_S2 + fz  # thesis (2.6): a = u z + g
        if self.has_drag:
            r00, r01 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz)
            r10, r11 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz)
            r20, r21 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx)
            bx = r00 * vx + r10 * vy + r20 * vz
            by = r01 * vx + r11 * vy + r21 * vz
            bz = r02 * vx + r12 * vy + r22 * vz
            (d0, d1, d2), (c0, c1, c2) = self.drag_d, self.drag_c
            dx = -d0 * bx - c0 * abs(bx) * bx
            dy = -d1 * by - c1 * abs(by) * by
            dz = -d2 * bz - c2 * abs(bz) * bz
            ax = ax + r00 * dx + r01 * dy + r02 * dz
            ay = ay + r10 * dx + r11 * dy + r12 * dz
            az = az + r20 * dx + r21 * dy + r22 * dz
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self.inertia
        ir = self.ir
        hx = i00 * wx + i01 * wy + i02 * wz
        hy = i10 * wx + i11 * wy + i12 * wz
        hz = i20 * wx + i21 * wy + i22 * wz + ir * w_r  # thesis (5.3)
        bx, by, bz = self.torque_bias
        # thesis (5.4): I dw/dt = tau - I_r dW_r/dt e3 - w x (I w + I_r W_r e3)
        mx = tx + bx - (wy * hz - wz * hy)
        my = ty + by - (wz * hx - wx * hz)
        mz = tz + bz - ir * w_r_dot - (wx * hy - wy * hx)
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self.inertia_inv
        alx = j00 * mx + j01 * my + j02 * mz
        aly = j10 * mx + j11 * my + j12 * mz
        alz = j20 * mx + j21 * my + j22 * mz
        if dist is not None:
            ax, ay, az = ax + dist[0], ay + dist[1], az + dist[2]
            alx, aly, alz = alx + dist[3], aly + dist[4], alz + dist[5]
        return ax, ay, az, alx, aly, alz

    def rotor_at(self, rpm0: list[float], rpm_cmd: list[float], dt_s: float) -> tuple[list, list]:
        """Rotor speeds (RPM) and their derivatives (RPM/s) dt_s after rpm0 under a constant command.

        Exact first-order lag r = c + (r0 - c) exp(-t / tau); tau = 0 follows the command at once.
        """
        if self.tau == 0.0:
            return list(rpm_cmd), [0.0] * len(rpm_cmd)
        k = math.exp(-dt_s / self.tau)
        r = [c + (r0 - c) * k for r0, c in zip(rpm0, rpm_cmd)]
        return r, [(c - x) / self.tau for x, c in zip(r, rpm_cmd)]

    def step(self, x: list[float], rpm0: list[float], rpm_cmd: list[float], h: float,
             dist0=None, dist1=None) -> list[float]:
        """One RK4 step of length h from state x (13 floats) under a constant rotor command.

        Turbulence is linear between dist0 (at the start) and dist1 (at the end of the step).
        """
        w0 = self.wrench(*self.rotor_at(rpm0, rpm_cmd, 0.0))
        if self.tau == 0.0:
            wm = w1 = w0
        else:
            wm = self.wrench(*self.rotor_at(rpm0, rpm_cmd, 0.5 * h))
            w1 = self.wrench(*self.rotor_at(rpm0, rpm_cmd, h))
        dm = None if dist0 is None else [0.5 * (p + q) for p, q in zip(dist0, dist1)]
        f = self._derivative
        k1 = f(x, w0, dist0)
        k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], wm, dm)
        k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], wm, dm)
        k4 = f([a + h * b for a, b in zip(x, k3)], w1, dist1)
        h6 = h / 6.0
        out = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        n = 1.0 / math.sqrt(out[6] ** 2 + out[7] ** 2 + out[8] ** 2 + out[9] ** 2)
        out[6:10] = [out[6] * n, out[7] * n, out[8] * n, out[9] * n]
        return out

    def _derivative(self, x: list[float], wrench: tuple, dist) -> list[float]:
        qw, qx, qy, qz, wx, wy, wz = x[6:13]
        ax, ay, az, alx, aly, alz = self.accelerations(x[3:6], (qw, qx, qy, qz), (wx, wy, wz), wrench, dist)
        return [x[3], x[4], x[5], ax, ay, az,  # thesis (2.6); q_dot = q * (0, w) / 2
                -0.5 * (qx * wx + qy * wy + qz * wz), 0.5 * (qw * wx + qy * wz - qz * wy),
                0.5 * (qw * wy - qx * wz + qz * wx), 0.5 * (qw * wz + qx * wy - qy * wx), alx, aly, alz]
