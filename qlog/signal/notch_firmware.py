"""Firmware-faithful RPM notch banks (numba): PX4, Betaflight and ArduPilot update rules.

Each kernel takes the IMU samples x (N, C) and the motor frequencies as the firmware would see
them at each IMU sample (N, M) in Hz (held between telemetry updates; stale handling is done by
the caller in :mod:`qlog.vibration.notch_replay`), and runs the firmware's notch bank with its own
update, clamping, fading, reset and pass-through rules, in the firmware's float32 arithmetic.

Versions followed (read from the projects' sources):

- PX4 main / v1.14-1.15 ``VehicleAngularVelocity::UpdateDynamicNotchEscRpm`` and
  ``NotchFilter.hpp``: per-ESC, per-harmonic notch at max(h f, fmin + (h - 1) BW / 2) with
  fmin = max(IMU_GYRO_DNF_MIN, IMU_GYRO_DNF_BW), fixed bandwidth BW in Hz; parameters updated when
  the frequency moves by more than 0.1 Hz; ``setParameters`` disables the notch at or above fs/2
  and forces a state reset (to the DC steady state of the next input) when the frequency jumps by
  more than BW or the notch was disabled; tanf/cosf.
- Betaflight 4.4-4.5 ``rpm_filter.c`` / ``filter.c``: PT1 (rpm_filter_lpf_hz) on each motor's
  frequency; centre clamped to [rpm_filter_min_hz, 0.48 fs]; weight fades linearly to 0 over
  rpm_filter_fade_range_hz above the minimum and is multiplied by rpm_filter_weights[h]; output
  is the wet/dry mix w y + (1 - w) x of the DF1 notch; coefficients refreshed round-robin so
  every notch is updated within 1 ms; sin_approx / cos_approx; harmonic-major order.
- ArduPilot master (4.5-4.6) ``HarmonicNotchFilter::set_center_frequency`` / ``NotchFilter``:
  per-motor centre max(INS_HNTCH_FREQ, f) (``AP_Vehicle::update_dynamic_notch``), constrained to
  [0, 0.48 fs]; harmonic h disabled at or above 0.48 fs; below FREQ * FM_RAT the depth fades
  (A -> 1) and below a quarter of it the notch is disabled (or clamped at h * minimum with OPTS bit 5
  TreatLowAsMin); double / triple notches at h f (1 -+ BW / (32 FREQ)); A and Q from
  (FREQ, BW / composite); each update may move a centre by at most 5 % (NOTCH_MAX_SLEW); a disabled
  notch passes its input and tracks it in its state; sinf / cosf; harmonic-major order.
"""

from __future__ import annotations

import numpy as np

from qlog._numba_cache import njit
from qlog.signal.fasttrig import cos_approx_core, sin_approx_core

__all__ = ["ardupilot_harmonic_bank", "betaflight_rpm_bank", "px4_dnf_bank"]


@njit(cache=True, inline="always")
def _df1(v, j, b0, b1, b2, a1, a2, xs1, xs2, ys1, ys2):  # pragma: no cover - compiled
    for a in range(v.shape[0]):
        xi = v[a]
        y = b0 * xi + b1 * xs1[j, a] + b2 * xs2[j, a] - a1 * ys1[j, a] - a2 * ys2[j, a]
        xs2[j, a] = xs1[j, a]
        xs1[j, a] = xi
        ys2[j, a] = ys1[j, a]
        ys1[j, a] = y
        v[a] = y


@njit(cache=True)
def _px4_kernel(x, esc_hz, valid, hmul, par):  # pragma: no cover - compiled
    # par = [fs, bw, fmin, 1, 2, 0, 2 pi, pi, 0.1, 0.5]
    fs, bw, fmin, one, two, zero, two_pi, pi, thr, half = (par[0], par[1], par[2], par[3], par[4],
                                                           par[5], par[6], par[7], par[8], par[9])
    n_samp, n_ax = x.shape
    n_esc = esc_hz.shape[1]
    n_harm = hmul.shape[0]
    k = n_esc * n_harm
    dt = x.dtype
    xs1, xs2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    ys1, ys2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    f_cur = np.zeros(k, dt)
    b1 = np.zeros(k, dt)
    enabled = np.zeros(k, np.bool_)
    need_reset = np.zeros(k, np.bool_)
    resets = np.zeros(k, np.int64)
    alpha = np.tan(pi * bw / fs)
    b0 = one / (alpha + one)
    a2 = (one - alpha) * b0
    out = np.empty_like(x)
    v = np.empty(n_ax, dt)
    for n in range(n_samp):
        for m in range(n_esc):
            for h in range(n_harm):
                j = m * n_harm + h
                if not valid[n, m]:
                    enabled[j] = False
                    f_cur[j] = zero
                    continue
                # parked at the minimum as RPM drops, harmonics kept BW/2 apart
                f = max(esc_hz[n, m] * hmul[h], fmin + (hmul[h] - one) * half * bw)
                if enabled[j] and not abs(f - f_cur[j]) > thr:
                    continue
                if not (f > zero and f < fs / two):
                    enabled[j] = False
                    f_cur[j] = zero
                    continue
                if (not enabled[j]) or abs(f - f_cur[j]) > bw:
                    need_reset[j] = True
                b1[j] = two * (-np.cos(two_pi * f / fs)) * b0
                f_cur[j] = f
                enabled[j] = True
        for a in range(n_ax):
            v[a] = x[n, a]
        for j in range(k):
            if not enabled[j]:
                continue
            if need_reset[j]:
                # NotchFilter::reset(sample): the DC steady state of the current input
                g = (b0 + b1[j] + b0) / (one + b1[j] + a2)
                for a in range(n_ax):
                    xs1[j, a] = v[a]
                    xs2[j, a] = v[a]
                    ys1[j, a] = v[a] * g
                    ys2[j, a] = v[a] * g
                need_reset[j] = False
                resets[j] += 1
            _df1(v, j, b0, b1[j], b0, b1[j], a2, xs1, xs2, ys1, ys2)
        for a in range(n_ax):
            out[n, a] = v[a]
    return out, resets


def px4_dnf_bank(
    x: np.ndarray,
    esc_hz: np.ndarray,
    valid: np.ndarray,
    fs_hz: float,
    harmonics: int = 3,
    bandwidth_hz: float = 15.0,
    min_hz: float = 25.0,
) -> tuple[np.ndarray, np.ndarray]:
    """PX4 ESC-RPM dynamic notch bank (IMU_GYRO_DNF_HMC / _BW / _MIN) in float32.

    Parameters
    ----------
    x : (N, C) samples at ``fs_hz``.
    esc_hz : (N, M) |esc_rpm| / 60 as last received, Hz.
    valid : (N, M) bool, False once an ESC's telemetry timed out (its notches are disabled).
    fs_hz, harmonics, bandwidth_hz, min_hz : the filter sample rate and DNF parameters.

    Returns
    -------
    y : (N, C) float64;  resets : (M * harmonics,) state resets per notch (ESC-major order).
    """
    par = np.array([fs_hz, bandwidth_hz, max(min_hz, bandwidth_hz), 1, 2, 0, 2 * np.pi, np.pi, 0.1, 0.5],
                   dtype=np.float32)
    y, resets = _px4_kernel(np.ascontiguousarray(x, np.float32), np.ascontiguousarray(esc_hz, np.float32),
                            np.ascontiguousarray(valid, np.bool_), np.arange(1, harmonics + 1, dtype=np.float32), par)
    return y.astype(np.float64), resets


@njit(cache=True)
def _bf_kernel(x, motor_hz, weights, hmul, per_iter, par, tc):  # pragma: no cover - compiled
    # par = [fs, q, min_hz, max_hz, fade_hz, lpf_k, 1, 2, 0, 2 pi]
    fs, q, min_hz, max_hz, fade, lpf_k = par[0], par[1], par[2], par[3], par[4], par[5]
    one, two, zero, two_pi = par[6], par[7], par[8], par[9]
    n_samp, n_ax = x.shape
    n_mot = motor_hz.shape[1]
    n_harm = weights.shape[0]
    k = n_mot * n_harm
    dt = x.dtype
    xs1, xs2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    ys1, ys2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    cb0, cb1, ca2 = np.ones(k, dt), np.zeros(k, dt), np.zeros(k, dt)
    wt = np.zeros(k, dt)  # rpmFilterInit: every notch starts with weight 0
    mf = np.empty(n_mot, dt)
    for m in range(n_mot):
        mf[m] = motor_hz[0, m]
    mi, hi = 0, 0
    out = np.empty_like(x)
    v = np.empty(n_ax, dt)
    for n in range(n_samp):
        for m in range(n_mot):
            mf[m] = mf[m] + lpf_k * (motor_hz[n, m] - mf[m])
        for _ in range(per_iter):
            j = mi * n_harm + hi
            f = hmul[hi] * mf[mi]
            f = min(max(f, min_hz), max_hz)
            margin = f - min_hz
            w = one
            if margin < fade:
                w = w * (margin / fade)
            w = w * weights[hi]
            omega = two_pi * f / fs
            sn = sin_approx_core(omega, tc)
            cs = cos_approx_core(omega, tc)
            alpha = sn / (two * q)
            a0 = one + alpha
            cb0[j] = one / a0
            cb1[j] = (-two * cs) / a0
            ca2[j] = (one - alpha) / a0
            wt[j] = w
            hi = (hi + 1) % n_harm
            if hi == 0:
                mi = (mi + 1) % n_mot
        for a in range(n_ax):
            v[a] = x[n, a]
        for h in range(n_harm):
            if weights[h] <= zero:
                continue
            for m in range(n_mot):
                j = m * n_harm + h
                w = wt[j]
                for a in range(n_ax):
                    xi = v[a]
                    y = cb0[j] * xi + cb1[j] * xs1[j, a] + cb0[j] * xs2[j, a] - cb1[j] * ys1[j, a] - ca2[j] * ys2[j, a]
                    xs2[j, a] = xs1[j, a]
                    xs1[j, a] = xi
                    ys2[j, a] = ys1[j, a]
                    ys1[j, a] = y
                    v[a] = w * y + (one - w) * xi
        for a in range(n_ax):
            out[n, a] = v[a]
    return out


def betaflight_rpm_bank(
    x: np.ndarray,
    motor_hz: np.ndarray,
    fs_hz: float,
    harmonics: int = 3,
    q_hundredths: int = 500,
    min_hz: float = 100.0,
    fade_range_hz: float = 50.0,
    lpf_hz: float = 150.0,
    weights_pct: tuple[int, ...] = (100, 100, 100),
) -> np.ndarray:
    """Betaflight RPM filter (rpm_filter_* settings) at loop rate ``fs_hz``, float32, fast trig.

    ``motor_hz`` (N, M): each motor's mechanical rotation frequency, Hz, as received (eRPM /
    pole pairs / 60). The PT1 on it starts at the first sample (the firmware's has long settled).
    Returns y (N, C) float64.
    """
    from qlog.signal.fasttrig import _CONSTS32
    w = np.zeros(harmonics, np.float32)
    for i in range(harmonics):
        w[i] = min(max((weights_pct[i] if i < len(weights_pct) else 100) / 100.0, 0.0), 1.0)
    dt = 1.0 / fs_hz
    rc = 1.0 / (2 * np.pi * lpf_hz) if lpf_hz > 0 else 0.0
    lpf_k = dt / (rc + dt)
    loops_per_update = 0.001 / dt  # RPM_FILTER_DURATION_S
    per_iter = int(np.ceil(motor_hz.shape[1] * harmonics / loops_per_update))
    par = np.array([fs_hz, q_hundredths / 100.0, min_hz, 0.48 * fs_hz, fade_range_hz, lpf_k, 1, 2, 0, 2 * np.pi],
                   dtype=np.float32)
    y = _bf_kernel(np.ascontiguousarray(x, np.float32), np.ascontiguousarray(motor_hz, np.float32), w,
                   np.arange(1, harmonics + 1, dtype=np.float32), max(per_iter, 1), par, _CONSTS32)
    return y.astype(np.float64)


@njit(cache=True)
def _ap_kernel(x, centre_hz, update, harm, composite, par):  # pragma: no cover - compiled
    # par = [fs, Q, A, spread, min_freq, treat_low_as_min, 1, 2, 0, 2 pi, 0.48, 0.25, 0.95]
    fs, qq, a_base, spread, min_freq, treat_low = par[0], par[1], par[2], par[3], par[4], par[5]
    one, two, zero, two_pi, nyq_frac, cutoff, slew_lo = par[6], par[7], par[8], par[9], par[10], par[11], par[12]
    n_samp, n_ax = x.shape
    n_c = centre_hz.shape[1]
    n_h = harm.shape[0]
    k = n_h * n_c * composite
    dt = x.dtype
    xs1, xs2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    ys1, ys2 = np.zeros((k, n_ax), dt), np.zeros((k, n_ax), dt)
    cb0, cb1, cb2, ca2 = np.zeros(k, dt), np.zeros(k, dt), np.zeros(k, dt), np.zeros(k, dt)
    cur_f = np.zeros(k, dt)
    cur_a = np.zeros(k, dt)
    init = np.zeros(k, np.bool_)
    nyq = fs * nyq_frac
    mults = np.empty(3, dt)
    if composite == 1:
        mults[0] = one
    elif composite == 2:
        mults[0], mults[1] = one - spread, one + spread
    else:
        mults[0], mults[1], mults[2] = one, one - spread, one + spread
    out = np.empty_like(x)
    v = np.empty(n_ax, dt)
    for n in range(n_samp):
        if update[n]:
            j = 0
            for ih in range(n_h):
                hm = harm[ih]
                for c in range(n_c):
                    base = min(max(centre_hz[n, c], zero), nyq)
                    for s in range(composite):
                        centre = base * hm
                        if centre >= nyq:
                            init[j] = False
                            j += 1
                            continue
                        hmin = min_freq
                        amp = a_base
                        if treat_low > zero:
                            hmin = hmin * hm
                        else:
                            off = hmin * cutoff
                            if centre < off:
                                init[j] = False
                                j += 1
                                continue
                            if centre < hmin:
                                amp = a_base + (one - a_base) * (centre - hmin) / (off - hmin)
                        centre = max(centre, hmin) * mults[s]
                        if not (init[j] and centre == cur_f[j] and amp == cur_a[j]):
                            new = centre
                            if init[j] and cur_f[j] != zero:
                                new = min(max(new, cur_f[j] * slew_lo), cur_f[j] / slew_lo)
                            if new > zero and new < fs / two and qq > zero:
                                omega = two_pi * new / fs
                                alpha = np.sin(omega) / (two * qq)
                                a0_inv = one / (one + alpha)
                                cb0[j] = (one + alpha * amp * amp) * a0_inv
                                cb1[j] = (-two * np.cos(omega)) * a0_inv
                                cb2[j] = (one - alpha * amp * amp) * a0_inv
                                ca2[j] = (one - alpha) * a0_inv
                                cur_f[j] = new
                                cur_a[j] = amp
                                init[j] = True
                            else:
                                init[j] = False
                        j += 1
        for a in range(n_ax):
            v[a] = x[n, a]
        for j in range(k):
            if not init[j]:
                # NotchFilter::apply when not initialised: pass through, state tracks the input
                for a in range(n_ax):
                    xs1[j, a] = v[a]
                    xs2[j, a] = v[a]
                    ys1[j, a] = v[a]
                    ys2[j, a] = v[a]
                continue
            _df1(v, j, cb0[j], cb1[j], cb2[j], cb1[j], ca2[j], xs1, xs2, ys1, ys2)
        for a in range(n_ax):
            out[n, a] = v[a]
    return out


def ardupilot_harmonic_bank(
    x: np.ndarray,
    centre_hz: np.ndarray,
    fs_hz: float,
    freq_hz: float = 80.0,
    bandwidth_hz: float = 40.0,
    attenuation_db: float = 40.0,
    harmonics: tuple[int, ...] = (1, 2, 3),
    composite: int = 1,
    freq_min_ratio: float = 1.0,
    treat_low_as_min: bool = False,
    update_hz: float | None = 200.0,
) -> np.ndarray:
    """ArduPilot harmonic notch (INS_HNTCH_*) at backend rate ``fs_hz``, float32.

    Parameters
    ----------
    centre_hz : (N, S) centre frequency per source (S motors with OPTS bit 1, else S = 1), Hz,
        already floored at FREQ by the caller as ``AP_Vehicle::update_dynamic_notch`` does.
    harmonics : harmonic multipliers (bits of INS_HNTCH_HMNCS).
    composite : 1 single, 2 double (OPTS bit 0), 3 triple (OPTS bit 4).
    update_hz : notch update rate (200 Hz default; None = every sample, OPTS bit 2).

    Returns
    -------
    y : (N, C) float64.
    """
    from qlog.signal.notch import ardupilot_q
    if composite not in (1, 2, 3):
        raise ValueError(f"composite must be 1, 2 or 3, got {composite}")
    base = min(max(freq_hz, 0.52 * bandwidth_hz), 0.48 * fs_hz)
    qq = float(ardupilot_q(base, bandwidth_hz / composite))
    a = 10.0 ** (-attenuation_db / 40.0)
    n = len(x)
    upd = np.zeros(n, np.bool_)
    step = 1 if update_hz is None else max(round(fs_hz / update_hz), 1)
    upd[::step] = True
    par = np.array([fs_hz, qq, a, bandwidth_hz / (32.0 * base), freq_hz * freq_min_ratio,
                    1.0 if treat_low_as_min else 0.0, 1, 2, 0, 2 * np.pi, 0.48, 0.25, 0.95], dtype=np.float32)
    y = _ap_kernel(np.ascontiguousarray(x, np.float32), np.ascontiguousarray(centre_hz, np.float32), upd,
                   np.asarray(harmonics, np.float32), int(composite), par)
    return y.astype(np.float64)
