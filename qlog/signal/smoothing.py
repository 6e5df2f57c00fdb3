"""Noncausal smoothing and differentiation of measured signals without amplifying noise (thesis 6.8).

Differentiating a sampled signal multiplies its noise by ~1/dt per derivative; both tools
here trade bandwidth for noise explicitly:

savgol_derivative  local polynomial fit over a window (Savitzky-Golay): a zero-phase FIR
                   whose -3 dB point is ~ (polyorder + 1) / (3.2 window_s) for the smoothing case
rts_smooth         constant-acceleration Kalman filter + Rauch-Tung-Striebel smoother per axis:
                   the optimal noncausal estimate when the jerk is white with a known PSD
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from qlog.timebase import resample

__all__ = ["Smoothed", "rts_smooth", "savgol_derivative"]

_UNEVEN_TOL = 1e-3
"""Relative spread of the sample periods above which stamps count as uneven."""


def _window_samples(window_s: float, dt: float, polyorder: int, n: int) -> int:
    w = round(window_s / dt)
    w = max(w, polyorder + 2)
    w += 1 - w % 2
    if w > n:
        w = n - 1 + n % 2
    return w


def savgol_derivative(t_s: np.ndarray, x: np.ndarray, window_s: float, polyorder: int = 3,
                      deriv: int = 1) -> np.ndarray:
    """Savitzky-Golay smoothed derivative of a time-major signal on (possibly uneven) stamps.

    Even stamps are filtered directly; uneven ones are resampled to their median period,
    filtered and interpolated back.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing
    x : (N, ...) samples
    window_s : window length, s (rounded to an odd number of samples > polyorder)
    polyorder : local polynomial order
    deriv : 0 smooths, 1 differentiates (units of x per s), 2 twice ...

    Returns
    -------
    (N, ...) float, the ``deriv``-th time derivative of the local fit
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(x, dtype=float)
    if v.shape[0] != t.size:
        raise ValueError(f"x has {v.shape[0]} rows for {t.size} stamps")
    if deriv < 0 or polyorder < deriv:
        raise ValueError(f"need 0 <= deriv <= polyorder, got deriv={deriv}, polyorder={polyorder}")
    if not window_s > 0:
        raise ValueError(f"window_s must be > 0, got {window_s}")
    if t.size <= polyorder + 1:
        raise ValueError(f"savgol_derivative needs more than {polyorder + 1} samples, got {t.size}")
    dt_all = np.diff(t)
    dt = float(np.median(dt_all))
    even = float(np.max(np.abs(dt_all - dt))) <= _UNEVEN_TOL * dt
    if even:
        w = _window_samples(window_s, dt, polyorder, t.size)
        return savgol_filter(v, w, polyorder, deriv=deriv, delta=dt, axis=0, mode="interp")
    tg = t[0] + np.arange(int(np.floor((t[-1] - t[0]) / dt)) + 1) * dt
    vg = resample(t, v, tg, outside="hold")
    w = _window_samples(window_s, dt, polyorder, tg.size)
    dg = savgol_filter(vg, w, polyorder, deriv=deriv, delta=dt, axis=0, mode="interp")
    return resample(tg, dg, t, outside="hold")


@dataclass(frozen=True)
class Smoothed:
    """RTS-smoothed kinematics at the measurement stamps.

    t_s : (N,) s;  pos, vel, acc : (N, k) in the measurement's unit, per s, per s^2
    """

    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


def rts_smooth(t_s: np.ndarray, x: np.ndarray, accel_psd: float, meas_std: float) -> Smoothed:
    """Constant-acceleration Kalman filter and Rauch-Tung-Striebel smoother, per axis.

    State per axis s = [p, v, a]; the acceleration is driven by white jerk of power spectral
    density ``accel_psd`` (the PSD of d(a)/dt, unit^2/s^5), the discrete process noise being
    the exact integral Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]].
    Every axis shares the same covariance recursion (same stamps and noise), so the gains
    are computed once and applied to all columns.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing
    x : (N,) or (N, k) measured positions (any unit)
    accel_psd : q > 0, unit^2/s^5
    meas_std : measurement noise std > 0, unit

    Returns
    -------
    Smoothed with pos, vel, acc (N, k) (k = 1 for a 1-D input)
    """
    t = np.asarray(t_s, dtype=float)
    z = np.asarray(x, dtype=float)
    z = z[:, None] if z.ndim == 1 else z.reshape(z.shape[0], -1)
    if z.shape[0] != t.size:
        raise ValueError(f"x has {z.shape[0]} rows for {t.size} stamps")
    if not (accel_psd > 0 and meas_std > 0):
        raise ValueError(f"accel_psd and meas_std must be > 0, got {accel_psd}, {meas_std}")
    n = t.size
    r = float(meas_std) ** 2
    q = float(accel_psd)
    xf = np.zeros((n, 3, z.shape[1]))
    pf = np.zeros((n, 3, 3))
    pp = np.zeros((n, 3, 3))
    fs = np.zeros((n, 3, 3))
    x_ = np.zeros((3, z.shape[1]))
    x_[0] = z[0]
    p_ = np.diag([r, 1e4 * r + 1.0, 1e6 * r + 1.0])
    dts = np.diff(t, prepend=t[0])
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for k in range(n):
        if k:
            dt = float(dts[k])
            key = round(dt, 12)
            if key not in cache:
                f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
                qd = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                                   [dt**3 / 6, dt**2 / 2, dt]])
                cache[key] = (f, qd)
            f, qd = cache[key]
            x_ = f @ x_
            p_ = f @ p_ @ f.T + qd
            fs[k] = f
        pp[k] = p_
        s = p_[0, 0] + r
        gain = p_[:, 0] / s
        x_ = x_ + np.outer(gain, z[k] - x_[0])
        p_ = p_ - np.outer(gain, p_[0])
        xf[k], pf[k] = x_, p_
    xs = xf.copy()
    for k in range(n - 2, -1, -1):
        c = pf[k] @ fs[k + 1].T @ np.linalg.inv(pp[k + 1])
        xs[k] = xf[k] + c @ (xs[k + 1] - fs[k + 1] @ xf[k])
    return Smoothed(t, xs[:, 0], xs[:, 1], xs[:, 2])
