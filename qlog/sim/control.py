"""The flight controller: cascaded PD position control and thrust-vector attitude control.

It knows only the NOMINAL vehicle (mass, inertia, mixer, thrust curve); the
truth it flies may differ by the injected effects. It reads the true state
(a perfect estimator) and its output takes effect at once (no computation delay).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qlog.units import G0_M_S2
from qlog.vehicle import Vehicle


@dataclass(frozen=True)
class Gains:
    """Controller gains, per axis (x, y, z).

    kp (1/s^2), kv (1/s): position loop (thesis 2.62);
    kr (1/s^2), kw (1/s): attitude loop on the angular acceleration (thesis 2.68).
    """

    kp: tuple[float, float, float] = (10.0, 10.0, 12.0)
    kv: tuple[float, float, float] = (6.0, 6.0, 7.0)
    kr: tuple[float, float, float] = (250.0, 250.0, 60.0)
    kw: tuple[float, float, float] = (30.0, 30.0, 14.0)


class Controller:
    """Reference + true state -> commanded rotor speeds (RPM), thesis (2.62)-(2.72).

    Parameters
    ----------
    vehicle : the nominal vehicle
    gains : controller gains
    max_rpm : commands are saturated to [0, max_rpm]
    """

    def __init__(self, vehicle: Vehicle, gains: Gains, max_rpm: float) -> None:
        self.gains = gains
        self.max_rpm = float(max_rpm)
        self.mass = float(vehicle.mass_kg)
        self.inertia = np.asarray(vehicle.inertia_kg_m2, dtype=float).ravel().tolist()
        self.mixer_pinv = np.linalg.pinv(vehicle.mixer).tolist()  # (n, 4), thesis (2.71)
        self.curve = tuple(float(c) for c in vehicle.thrust_curve_rpm)
        self.saturated = 0

    def command(self, x: list[float], ref: list[float]) -> list[float]:
        """Rotor speed commands (RPM) for state x and one reference row.

        Parameters
        ----------
        x : [p_w (3), v_w (3), q_wb (4), w_b (3)]
        ref : [p (3), v (3), a (3), jerk (3), yaw, yaw_rate, yaw_accel] world ENU, SI
        """
        g = self.gains
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = x
        rpx, rpy, rpz, rvx, rvy, rvz, rax, ray, raz, jx, jy, jz, yaw, yaw_rate, yaw_acc = ref
        # thesis (2.62)
        ax = -g.kp[0] * (px - rpx) - g.kv[0] * (vx - rvx) + rax
        ay = -g.kp[1] * (py - rpy) - g.kv[1] * (vy - rvy) + ray
        az = -g.kp[2] * (pz - rpz) - g.kv[2] * (vz - rvz) + raz
        fx, fy, fz = ax, ay, az + G0_M_S2  # a_des - g
        r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
        r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
        r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        u = fx * r02 + fy * r12 + fz * r22  # thesis (2.64)
        nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        zx, zy, zz = fx / nf, fy / nf, fz / nf  # z_des
        zbx = r00 * zx + r10 * zy + r20 * zz  # z_des in body
        zby = r01 * zx + r11 * zy + r21 * zz
        # thesis (2.78) in the body frame: e_R = z_des x e3
        ex, ey = zby, -zbx
        # yaw: heading of x_des (thesis 2.65 with x_c = [cos yaw, sin yaw, 0]) seen from the body
        cx, cy = math.cos(yaw), math.sin(yaw)
        yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # z_des x x_c
        ny = math.sqrt(yx * yx + yy * yy + yz * yz)
        yx, yy, yz = yx / ny, yy / ny, yz / ny
        xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
        xbx = r00 * xx + r10 * xy + r20 * xz
        xby = r01 * xx + r11 * xy + r21 * xz
        ez = math.atan2(-xby, xbx)
        # feedforward body rates from the reference jerk (thesis 2.66): z_dot = (j - (j.z) z) / |a - g|
        jz_ = jx * zx + jy * zy + jz * zz
        dzx, dzy, dzz = (jx - jz_ * zx) / nf, (jy - jz_ * zy) / nf, (jz - jz_ * zz) / nf
        wdx = -(r01 * dzx + r11 * dzy + r21 * dzz)
        wdy = r00 * dzx + r10 * dzy + r20 * dzz
        wdz = yaw_rate * r22
        # thesis (2.68)
        alx = -g.kr[0] * ex - g.kw[0] * (wx - wdx)
        aly = -g.kr[1] * ey - g.kw[1] * (wy - wdy)
        alz = -g.kr[2] * ez - g.kw[2] * (wz - wdz) + yaw_acc * r22
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self.inertia
        hx, hy, hz = i00 * wx + i01 * wy + i02 * wz, i10 * wx + i11 * wy + i12 * wz, i20 * wx + i21 * wy + i22 * wz
        # thesis (2.70): tau = I alpha + w x I w
        tx = i00 * alx + i01 * aly + i02 * alz + (wy * hz - wz * hy)
        ty = i10 * alx + i11 * aly + i12 * alz + (wz * hx - wx * hz)
        tz = i20 * alx + i21 * aly + i22 * alz + (wx * hy - wy * hx)
        thrust = self.mass * u
        a, b, c = self.curve
        out = []
        for m0, m1, m2, m3 in self.mixer_pinv:
            f = m0 * thrust + m1 * tx + m2 * ty + m3 * tz  # thesis (2.71)
            if f <= c:
                r = 0.0
            elif a == 0.0:
                r = (f - c) / b
            else:  # thesis (2.72): inverse of (2.7)
                r = (-b + math.sqrt(max(b * b - 4.0 * a * (c - f), 0.0))) / (2.0 * a)
            if r <= 0.0 or r > self.max_rpm:
                self.saturated += 1
                r = min(max(r, 0.0), self.max_rpm)
            out.append(r)
        return out
