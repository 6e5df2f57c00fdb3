"""Short-horizon open-loop simulation: the gap as drift in position and attitude.

Windows of ``window_s`` (0.5 s) start from the measured state (odometry position, velocity,
attitude; gyro rate) and integrate the model's translational and rotational dynamics
(Heun's method on the work grid) driven only by the measured rotor inputs. The drift at
the end of a window is the distance to the measured position and the angle to the measured
attitude (odometry; without odometry, the attitude integrated from the gyro).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.effects.drag import drag_accel_b
from qlog.effects.inertia import scaled_inertia
from qlog.effects.rotor import rotor_momentum_basis_b
from qlog.gap.model import GapModel
from qlog.gap.residuals import lowpass
from qlog.signal.smoothing import savgol_derivative
from qlog.units import DEG_PER_RAD, GRAVITY_W_M_S2

__all__ = ["open_loop_drift"]

E3 = np.array([0.0, 0.0, 1.0])


def _window_starts(model: GapModel, rows: np.ndarray, n: int) -> np.ndarray:
    """Work-grid indices of windows whose whole span lies in ``rows`` (analysis-grid mask)."""
    p = model.prep
    ok_w = np.repeat(rows, p.step)[: p.t_w.size]
    if ok_w.size < p.t_w.size:
        ok_w = np.concatenate([ok_w, np.zeros(p.t_w.size - ok_w.size, dtype=bool)])
    starts = []
    i = 0
    while i + n < p.t_w.size:
        if ok_w[i] and ok_w[i + n] and ok_w[i:i + n + 1].all():
            starts.append(i)
            i += n
            continue
        i += 1
    return np.array(starts, dtype=int)


def open_loop_drift(model: GapModel, effects: Mapping[str, Mapping[str, Any]], tau0_s: float,
                    rows: np.ndarray, window_s: float = 0.5) -> dict[str, Any] | None:
    """Drift of the open-loop model over windows inside ``rows``.

    Parameters
    ----------
    model : the gap model (measured states and rotor inputs)
    effects : complete model effects (base included)
    tau0_s : rotor lag without a motor_lag effect
    rows : (Na,) analysis-grid rows the windows must lie in (the held-out blocks)
    window_s : window length, s

    Returns
    -------
    dict with per-window arrays ``pos_m`` (K,) or None and ``att_deg`` (K,), their medians and
    RMS, or None when no window fits
    """
    p = model.prep
    h = 1.0 / p.work_hz
    n = max(2, round(window_s * p.work_hz))
    starts = _window_starts(model, rows, n)
    if starts.size == 0:
        return None
    e = effects
    tau = float(e["motor_lag"]["tau"]) if "motor_lag" in e else tau0_s
    delay = float(e["time_offset"]["delay"]) if "time_offset" in e else 0.0
    s = float(e["thrust_scale"]["scale"]) if "thrust_scale" in e else 1.0
    f_w, w_r = model.rotor_means(tau, delay)
    thrust = s * f_w.sum(axis=1) / model.mass
    torque = s * (f_w @ model.mixer_tau)
    w_r_dot = savgol_derivative(p.t_w, w_r, 4.5 / p.work_hz, 2)
    inertia = model.inertia if "inertia_error" not in e else scaled_inertia(model.inertia, e["inertia_error"]["scale"])
    inv_i = np.linalg.inv(inertia)
    tb = np.asarray(e["torque_bias"]["torque"], dtype=float) if "torque_bias" in e else np.zeros(3)
    ir = float(e["rotor_inertia"]["inertia"]) if "rotor_inertia" in e else 0.0
    d = np.asarray(e["linear_drag"]["d"], dtype=float) if "linear_drag" in e else None
    c = np.asarray(e["quadratic_drag"]["c"], dtype=float) if "quadratic_drag" in e else None
    fb = np.asarray(e["force_bias"]["accel"], dtype=float) if "force_bias" in e else np.zeros(3)
    rate_f = lowpass(p.rate_w, p.sos["rotational"]) if "rotational" in p.sos else p.rate_w
    od = p.odometry
    has_odo = od is not None
    pos_m: np.ndarray | None = None
    if od is not None:
        q_m, v_m = p.odometry_at(p.t_w)
        if od.pos_w_m is not None:
            pos_m = np.column_stack([np.interp(p.t_w, od.t_s, od.pos_w_m[:, j]) for j in range(3)])
    else:  # never read: without odometry the drift starts from level attitude at rest
        q_m = np.tile([1.0, 0.0, 0.0, 0.0], (p.t_w.size, 1))
        v_m = np.zeros((p.t_w.size, 3))

    def alpha(k: np.ndarray, w: np.ndarray) -> np.ndarray:
        m = torque[k] + tb - np.cross(w, w @ inertia.T)
        if ir:
            m = m + ir * rotor_momentum_basis_b(w, w_r[k], w_r_dot[k])
        return m @ inv_i.T

    def accel(k: np.ndarray, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = rot.rotate(q, thrust[k][:, None] * E3) + GRAVITY_W_M_S2 + fb
        if d is not None or c is not None:
            a = a + rot.rotate(q, drag_accel_b(rot.rotate_inverse(q, v), d, c))
        return a

    k = starts.copy()
    w = rate_f[k].copy()
    q = q_m[k].copy() if has_odo else np.tile([1.0, 0.0, 0.0, 0.0], (k.size, 1))
    q_gyro = q.copy()
    v = v_m[k].copy() if has_odo else np.zeros((k.size, 3))
    x = pos_m[k].copy() if pos_m is not None else np.zeros((k.size, 3))
    for _ in range(n):
        k1 = k + 1
        al0 = alpha(k, w)
        a0 = accel(k, q, v)
        w_p = w + h * al0
        q_p = rot.normalize(rot.multiply(q, rot.exp(w * h)))
        v_p = v + h * a0
        al1 = alpha(k1, w_p)
        a1 = accel(k1, q_p, v_p)
        w_new = w + 0.5 * h * (al0 + al1)
        q = rot.normalize(rot.multiply(q, rot.exp(0.5 * h * (w + w_new))))
        x = x + 0.5 * h * (v + v_p)
        v = v + 0.5 * h * (a0 + a1)
        w = w_new
        q_gyro = rot.normalize(rot.multiply(q_gyro, rot.exp(0.5 * h * (rate_f[k] + rate_f[k1]))))
        k = k1
    q_ref = q_m[k] if has_odo else q_gyro
    att = np.linalg.norm(rot.log(rot.multiply(rot.conjugate(q_ref), q)), axis=1) * DEG_PER_RAD
    out: dict[str, Any] = {"windows": int(starts.size), "window_s": n * h,
                           "att_deg": att, "att_deg_median": float(np.median(att)),
                           "att_deg_rms": float(np.sqrt(np.mean(att ** 2))),
                           "attitude_reference": "odometry" if has_odo else "gyro integration"}
    if pos_m is not None:
        dp = np.linalg.norm(x - pos_m[k], axis=1)
        out.update({"pos_m": dp, "pos_m_median": float(np.median(dp)), "pos_m_rms": float(np.sqrt(np.mean(dp ** 2)))})
    else:
        out.update({"pos_m": None, "pos_m_median": None, "pos_m_rms": None})
    out["t_start_s"] = p.t_w[starts]
    return out
