"""Time-varying notch cascade, Direct Form I (thesis (A.1)), compiled with numba.

One biquad per motor per harmonic, applied in sequence (never multiplied out into one
high-order filter, thesis A.2.2), with coefficients recomputed every sample from that sample's
centre frequency. Each notch's coefficients are computed once per sample and applied to every
axis; when a notch's frequency equals the previous sample's the previous coefficients are
reused (bit-identical to recomputing, and what makes static notches cheap).

Operation order (the C emitter mirrors it for float32 agreement; all constants in the working
dtype), with w_per_hz = (2 pi) / fs and inv_two_q = 1 / (2 q) computed once:

    w = f * w_per_hz
    px4:                     beta = tan(w * inv_two_q)               thesis (A.2)
    betaflight, ardupilot:   beta = sin(w) * inv_two_q               thesis (A.4)
    g = 1 / (1 + beta);  c = cos(w)
    b0 = g, b2 = g  (ardupilot: b0 = (1 + beta A^2) g, b2 = (1 - beta A^2) g)
    b1 = a1 = (-2 c) g;  a2 = (1 - beta) g                            thesis (A.3) / (A.5)
    y = (b1 (x1 - y1) + b2 x2 - a2 y2) + b0 x                         thesis (A.1) with a1 = b1
                                                                    (left to right in the bracket)
"""

from __future__ import annotations

import math

import numpy as np

from qlog._numba_cache import njit
from qlog.signal.fasttrig import _CONSTS32, _CONSTS64, cos_approx_core, sin_approx_core, tan_approx_core
from qlog.signal.notch import design_notch

__all__ = ["notch_cascade", "notch_cascade_reference", "rpm_to_notch_freqs", "smooth_rpm"]

_FORM_CODES = {"px4": 0, "betaflight": 1, "ardupilot": 2}


@njit(cache=True)
def _cascade_kernel(x, f0, par, form, fast, tc):  # pragma: no cover - compiled
    # par = [fs, q, A^2, 1, 2, 0, 2 pi] in the working dtype; tc = fasttrig constant table
    n_samp, n_ax = x.shape
    n_notch = f0.shape[1]
    fs, q, a_sq, one, two, zero, two_pi = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    half_fs = fs / two
    w_per_hz = two_pi / fs
    inv_two_q = one / (two * q)
    out = np.empty_like(x)
    xs1 = np.zeros((n_notch, n_ax), dtype=x.dtype)
    xs2 = np.zeros((n_notch, n_ax), dtype=x.dtype)
    ys1 = np.zeros((n_notch, n_ax), dtype=x.dtype)
    ys2 = np.zeros((n_notch, n_ax), dtype=x.dtype)
    b0 = np.zeros(n_notch, dtype=x.dtype)
    b1 = np.zeros(n_notch, dtype=x.dtype)
    b2 = np.zeros(n_notch, dtype=x.dtype)
    a2 = np.zeros(n_notch, dtype=x.dtype)
    active = np.zeros(n_notch, dtype=np.bool_)
    f_last = np.full(n_notch, -one, dtype=x.dtype)
    v = np.empty(n_ax, dtype=x.dtype)
    for n in range(n_samp):
        # phase 1: coefficients of every notch (independent of each other)
        for j in range(n_notch):
            f = f0[n, j]
            active[j] = f > zero and f < half_fs
            if active[j] and f != f_last[j]:
                w = f * w_per_hz
                if form == 0:
                    t = w * inv_two_q
                    beta = tan_approx_core(t, tc) if fast else np.tan(t)
                else:
                    beta = (sin_approx_core(w, tc) if fast else np.sin(w)) * inv_two_q
                c = cos_approx_core(w, tc) if fast else np.cos(w)
                g = one / (one + beta)
                if form == 2:
                    b0[j] = (one + beta * a_sq) * g
                    b2[j] = (one - beta * a_sq) * g
                else:
                    b0[j] = g
                    b2[j] = g
                b1[j] = (-two * c) * g
                a2[j] = (one - beta) * g
                f_last[j] = f
        # phase 2: the cascade, thesis (A.1); a1 == b1 for every notch form
        for a in range(n_ax):
            v[a] = x[n, a]
        for j in range(n_notch):
            if not active[j]:
                continue
            c0, c1, c2, d2 = b0[j], b1[j], b2[j], a2[j]
            for a in range(n_ax):
                xi = v[a]
                # the input enters last so the stage-to-stage dependency is one multiply-add
                y = (c1 * (xs1[j, a] - ys1[j, a]) + c2 * xs2[j, a] - d2 * ys2[j, a]) + c0 * xi
                xs2[j, a] = xs1[j, a]
                xs1[j, a] = xi
                ys2[j, a] = ys1[j, a]
                ys1[j, a] = y
                v[a] = y
        for a in range(n_ax):
            out[n, a] = v[a]
    return out


def _parse_form(form: str, trig: str) -> tuple[str, bool]:
    if form.endswith("_fast"):
        form, trig = form[: -len("_fast")], "fast"
    if form not in _FORM_CODES:
        raise ValueError(f"form must be one of {tuple(_FORM_CODES)}, got {form!r}")
    if trig not in ("exact", "fast"):
        raise ValueError(f"trig must be 'exact' or 'fast', got {trig!r}")
    return form, trig == "fast"


def notch_cascade(
    x: np.ndarray,
    f0_hz: np.ndarray,
    fs_hz: float,
    q: float,
    form: str = "px4",
    trig: str = "exact",
    dtype: type = np.float64,
    depth_db: float | None = None,
) -> np.ndarray:
    """Apply K time-varying notches in sequence to C axes, Direct Form I (thesis (A.1)).

    Parameters
    ----------
    x : ndarray (N, C) or (N,)
        Samples of C axes at ``fs_hz`` (any unit; the output has the same unit).
    f0_hz : ndarray (N, K)
        Centre frequency of each notch at each sample, Hz, applied in order k = 0..K-1 to every
        axis. A notch with f0 <= 0, NaN, or f0 >= fs/2 passes its input through unchanged for
        that sample and keeps its state.
    fs_hz : float
        Sample rate, Hz.
    q : float
        Quality factor (for ``"ardupilot"`` the nominal FREQ/BW, see :func:`qlog.signal.notch.ardupilot_q`).
    form : {"px4", "betaflight", "ardupilot"}
        Coefficient formula (see module docstring); a ``"_fast"`` suffix means ``trig="fast"``.
    trig : {"exact", "fast"}
        ``"fast"`` uses ``qlog.signal.fasttrig`` (Betaflight's polynomials) for sin/cos/tan.
    dtype : {np.float64, np.float32}
        float32 runs the whole kernel (coefficients included) in float32, as the C does.
    depth_db : float, optional
        ArduPilot's ATT (default 40 dB); ``"ardupilot"`` only.

    Returns
    -------
    y : ndarray, same shape as ``x``, of ``dtype``.
    """
    form, fast = _parse_form(form, trig)
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise ValueError(f"dtype must be float64 or float32, got {dt}")
    if not fs_hz > 0 or not q > 0:
        raise ValueError(f"fs_hz and q must be > 0, got fs_hz={fs_hz}, q={q}")
    if depth_db is not None and form != "ardupilot":
        raise ValueError("depth_db applies to form='ardupilot' only")
    xa = np.asarray(x)
    x2 = np.ascontiguousarray(xa.reshape(len(xa), -1), dtype=dt)
    f0 = np.ascontiguousarray(np.asarray(f0_hz).reshape(len(np.asarray(f0_hz)), -1), dtype=dt)
    if f0.shape[0] != x2.shape[0]:
        raise ValueError(f"f0_hz has {f0.shape[0]} samples, x has {x2.shape[0]}")
    q_eff = q
    if form == "ardupilot":
        if q <= 0.5:
            raise ValueError("form='ardupilot' needs q = FREQ/BW > 0.5")
        q_eff = 2 * q * (2 * q - 1) / (4 * q - 1)
    a_sq = 10.0 ** (-(40.0 if depth_db is None else depth_db) / 20.0)
    par = np.array([fs_hz, q_eff, a_sq, 1.0, 2.0, 0.0, 2.0 * math.pi], dtype=dt)
    tc = _CONSTS32 if dt == np.float32 else _CONSTS64
    y = _cascade_kernel(x2, f0, par, _FORM_CODES[form], fast, tc)
    return y.reshape(xa.shape)


@njit(cache=True)
def _smooth_kernel(rpm, a):  # pragma: no cover - compiled
    s = np.empty_like(rpm)
    s[0] = rpm[0]
    for n in range(1, rpm.shape[0]):
        for m in range(rpm.shape[1]):
            s[n, m] = s[n - 1, m] + a * (rpm[n, m] - s[n - 1, m])
    return s


def smooth_rpm(rpm: np.ndarray, fs_hz: float, tau_s: float) -> np.ndarray:
    """Exponential smoothing s += a (r - s), a = 1 - exp(-1 / (fs tau)); s[0] = r[0] (A.2.2.2).

    ``rpm`` (N, M) sampled at ``fs_hz``; tau_s = 0 returns a float64 copy.
    """
    r = np.ascontiguousarray(rpm, dtype=np.float64)
    if tau_s < 0:
        raise ValueError(f"smoothing tau must be >= 0, got {tau_s}")
    if tau_s == 0 or len(r) == 0:
        return r.copy()
    return _smooth_kernel(r.reshape(len(r), -1), 1.0 - math.exp(-1.0 / (fs_hz * tau_s))).reshape(r.shape)


def rpm_to_notch_freqs(
    rpm: np.ndarray, fs_hz: float, harmonics: int = 6, smoothing_tau_s: float = 0.0
) -> np.ndarray:
    """Notch centre frequencies from rotor speeds.

    Parameters
    ----------
    rpm : ndarray (N, M)
        Rotor speeds, RPM, sampled at ``fs_hz`` (the IMU rate).
    fs_hz : float
        Sample rate of ``rpm``, Hz (sets the smoothing step dt = 1 / fs).
    harmonics : int
        H harmonics per motor.
    smoothing_tau_s : float
        Exponential smoothing time constant, s (0 = none); see :func:`smooth_rpm`.

    Returns
    -------
    f0_hz : ndarray (N, M * H), motor-major: [m1h1, m1h2, ..., m1hH, m2h1, ...].
    """
    if harmonics < 1:
        raise ValueError(f"harmonics must be >= 1, got {harmonics}")
    s = smooth_rpm(np.atleast_2d(np.asarray(rpm, dtype=np.float64).T).T, fs_hz, smoothing_tau_s)
    k = np.arange(1, harmonics + 1, dtype=np.float64)
    return (s[:, :, None] * (k / 60.0)).reshape(len(s), -1)


def notch_cascade_reference(
    x: np.ndarray,
    f0_hz: np.ndarray,
    fs_hz: float,
    q: float,
    form: str = "px4",
    trig: str = "exact",
    depth_db: float | None = None,
) -> np.ndarray:
    """Pure numpy/python sample-by-sample reference of :func:`notch_cascade` (float64; slow).

    Coefficients come from :func:`qlog.signal.notch.design_notch`; meant for tests on short data.
    """
    form, fast = _parse_form(form, trig)
    if form == "px4" and fast:
        design_form = "px4_fast"
    elif form == "betaflight" and fast:
        design_form = "betaflight_fast"
    elif fast:
        raise ValueError("the reference has no fast-trig ArduPilot form")
    else:
        design_form = form
    xa = np.asarray(x, dtype=np.float64)
    y = xa.reshape(len(xa), -1).copy()
    f0 = np.asarray(f0_hz, dtype=np.float64).reshape(len(y), -1)
    ok = (f0 > 0) & (f0 < fs_hz / 2)
    sos = np.zeros(f0.shape + (6,))
    sos[ok] = design_notch(f0[ok], fs_hz, q, form=design_form, depth_db=depth_db)
    xs = np.zeros((f0.shape[1], y.shape[1], 2))
    ys = np.zeros_like(xs)
    for n in range(len(y)):
        v = y[n].copy()
        for j in range(f0.shape[1]):
            if not ok[n, j]:
                continue
            b0, b1, b2, _, a1, a2 = sos[n, j]
            out = b0 * v + b1 * xs[j, :, 0] + b2 * xs[j, :, 1] - a1 * ys[j, :, 0] - a2 * ys[j, :, 1]
            xs[j, :, 1], xs[j, :, 0] = xs[j, :, 0], v
            ys[j, :, 1], ys[j, :, 0] = ys[j, :, 0], out
            v = out
        y[n] = v
    return y.reshape(xa.shape)
