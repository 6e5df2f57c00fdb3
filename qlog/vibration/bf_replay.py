"""Replay of a Betaflight log's own gyro filter chain on its pre-filter gyro, against the onboard output.

Betaflight 4.1-4.2 ``filterGyro`` (``gyro_filter_impl.c``) at the gyro loop rate 1e6 / looptime:
RPM notches (``rpm_filter``: harmonics, Q, min_hz, PT1 ``lpf_hz`` on the motor frequencies; no
fade before 4.3) -> static notches ``gyro_notch_hz`` / ``gyro_notch_cutoff`` (Q = f fc / (f^2 - fc^2))
-> lowpass 1 (``gyro_lowpass_type`` PT1 or biquad at ``gyro_lowpass_hz``; dynamic between
``gyro_lowpass_dyn_hz`` = [min, max] when min > 0: cutoff = max(min, max x 1.5 t (1 - t^2 / 3)) of
the mixer throttle t, quantised to 1 %) -> lowpass 2 (``gyro_lowpass2_type``, ``gyro_lowpass2_hz``)
-> dynamic notch (``dyn_notch_q``, ``dyn_notch_width_percent``, range ``dyn_notch_min_hz`` ..
``dyn_notch_max_hz``).

What is approximate, and said so in the report:

- The log holds every P-interval-th loop sample. The pre-filter gyro is upsampled back to the
  loop rate (band-limited, ``scipy.signal.resample_poly``), the chain runs at the loop rate and
  every P-interval-th output is compared. Vibration above the log's Nyquist frequency is folded
  in the log and cannot be filtered as the firmware did.
- The dynamic notch's FFT tracker is not replayed: its centre per axis is the strongest peak of
  the replayed signal in the notch's range (short STFT, smoothed; ``dyn_notch="spectrum"``), the
  mean estimated rotor fundamental (``"estimate"``), or the stage is left out (``"off"``).
- RPM comes from whatever motors stream is given (in these logs: estimated from the spectrum).
- Debug and gyroADC are integer deg/s in the log: 1 deg/s quantisation on both sides.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import signal

from qlog._numba_cache import njit
from qlog.flight import Imu, Motors, Thrust
from qlog.signal.notch_firmware import betaflight_rpm_bank

__all__ = ["dyn_lpf_cutoff_hz", "pt1_gain", "replay_betaflight_gyro"]

_AXES = ("gyro_x", "gyro_y", "gyro_z")
DYN_NOTCH_FRAME_S = 0.064
DYN_NOTCH_SMOOTH_HZ = 10.0
"""Smoothing of the approximated dynamic-notch centre (PT1 over frames)."""


def pt1_gain(cutoff_hz: np.ndarray | float, dt_s: float) -> np.ndarray:
    """Betaflight ``pt1FilterGain``: dt / (RC + dt), RC = 1 / (2 pi fc)."""
    rc = 1.0 / (2.0 * np.pi * np.asarray(cutoff_hz, dtype=float))
    return dt_s / (rc + dt_s)


def dyn_lpf_cutoff_hz(throttle: np.ndarray, f_min_hz: float, f_max_hz: float) -> np.ndarray:
    """Betaflight 4.1-4.2 dynamic gyro lowpass cutoff for mixer throttle in [0, 1] (1 % steps, whole Hz)."""
    t = np.round(np.clip(np.asarray(throttle, dtype=float), 0.0, 1.0) * 100.0) / 100.0
    return np.floor(np.maximum(t * (1.0 - t * t / 3.0) * 1.5 * f_max_hz, f_min_hz))


@njit(cache=True)
def _pt1_varying(x, k):  # pragma: no cover - compiled
    y = np.empty_like(x)
    s = x[0].copy()
    for n in range(x.shape[0]):
        s = s + k[n] * (x[n] - s)
        y[n] = s
    return y


@njit(cache=True)
def _biquad_varying(x, c):  # pragma: no cover - compiled
    # c (N, 5) = b0, b1, b2, a1, a2 per sample; direct form 1, state started at the first input's DC level
    y = np.empty_like(x)
    x1 = x[0].copy()
    x2 = x[0].copy()
    g = (c[0, 0] + c[0, 1] + c[0, 2]) / (1.0 + c[0, 3] + c[0, 4])
    y1 = x[0] * g
    y2 = y1.copy()
    for n in range(x.shape[0]):
        v = c[n, 0] * x[n] + c[n, 1] * x1 + c[n, 2] * x2 - c[n, 3] * y1 - c[n, 4] * y2
        x2 = x1
        x1 = x[n].copy()
        y2 = y1
        y1 = v
        y[n] = v
    return y


def _rbj(kind: str, f_hz: np.ndarray, fs_hz: float, q: float) -> np.ndarray:
    """Betaflight ``biquadFilterUpdate`` coefficients (N, 5) for notch or lowpass at centres f_hz (N,)."""
    w = 2.0 * np.pi * np.asarray(f_hz, dtype=float) / fs_hz
    sn, cs = np.sin(w), np.cos(w)
    alpha = sn / (2.0 * q)
    a0 = 1.0 + alpha
    if kind == "notch":
        b = np.stack([np.ones_like(w), -2.0 * cs, np.ones_like(w)], axis=-1)
    else:
        b = np.stack([(1.0 - cs) / 2.0, 1.0 - cs, (1.0 - cs) / 2.0], axis=-1)
    return np.concatenate([b, np.stack([-2.0 * cs, 1.0 - alpha], axis=-1)], axis=-1) / a0[..., None]


def _lowpass(y: np.ndarray, kind: int, cutoff_hz: np.ndarray, fs_hz: float) -> np.ndarray:
    if kind == 1:
        return _biquad_varying(y, np.ascontiguousarray(_rbj("lowpass", cutoff_hz, fs_hz, 1.0 / np.sqrt(2.0))))
    return _pt1_varying(y, np.ascontiguousarray(pt1_gain(cutoff_hz, 1.0 / fs_hz)))


def _pair(v: Any) -> list[float]:
    return [float(a) for a in (v if isinstance(v, (list, tuple)) else [v])]


def _dyn_centres_spectrum(t_s: np.ndarray, y: np.ndarray, fs_hz: float, lo: float, hi: float) -> np.ndarray:
    """Per-axis strongest peak in [lo, hi] Hz of short frames of y (N, 3), smoothed: (N, 3) Hz."""
    n = max(16, round(DYN_NOTCH_FRAME_S * fs_hz))
    hop = max(1, n // 8)
    fft = signal.ShortTimeFFT(signal.get_window("hann", n), hop, fs_hz, mfft=4 * n, scale_to="psd")
    p0, p1 = fft.lower_border_end[1], fft.upper_border_begin(len(y))[1]
    psd = fft.spectrogram(y.T, detr="constant", p0=p0, p1=p1, axis=-1)  # (3, F, T)
    tc = (np.arange(p0, p1) * hop) / fs_hz + t_s[0]
    band = (fft.f >= lo) & (fft.f <= hi)
    fb = fft.f[band]
    peak = fb[np.argmax(psd[:, band, :], axis=1)]  # (3, T)
    k = pt1_gain(DYN_NOTCH_SMOOTH_HZ, hop / fs_hz)
    sm = _pt1_varying(np.ascontiguousarray(peak.T), np.full(peak.shape[1], k))
    return np.stack([np.interp(t_s, tc, sm[:, a]) for a in range(3)], axis=1)


def replay_betaflight_gyro(
    params: Mapping[str, Any],
    raw: Imu,
    filtered: Imu,
    motors: Motors | None = None,
    throttle: Thrust | None = None,
    dyn_notch: str = "spectrum",
) -> dict[str, Any]:
    """Apply a Betaflight log's gyro filter settings to its pre-filter gyro and compare with gyroADC.

    Parameters
    ----------
    params : the flight's parameters (``flight.meta.params`` of a blackbox import: ``looptime``,
        ``P interval``, ``rpm_filter``, ``gyro_lowpass*``, ``gyro_notch_*``, ``dyn_notch_*``)
    raw : Imu, the pre-filter gyro (debug GYRO_SCALED), (N, 3) rad/s at the log rate
    filtered : Imu, the onboard filtered gyro (gyroADC), same stamps
    motors : Motors with rpm (measured or estimated); without it the RPM stage is skipped
    throttle : Thrust with thrust_norm (the mixer throttle) for the dynamic lowpass; without it
        the lowpass sits at its minimum
    dyn_notch : "spectrum", "estimate" or "off" (see the module notes)

    Returns
    -------
    dict: loop_hz, log_hz, upsample, stages [{stage, params, applied, reason}], approximations
    [str], samples, axes {gyro_x: {rms_residual, rms_onboard, relative_residual, correlation}},
    baseline (the same metrics of the unfiltered gyro against gyroADC), quantisation_floor_rms (the
    residual the logs' integer steps alone leave, rad/s), rms_residual, correlation (means over the
    axes) and baseline_rms_residual, baseline_correlation.
    """
    if dyn_notch not in ("spectrum", "estimate", "off"):
        raise ValueError(f"dyn_notch must be 'spectrum', 'estimate' or 'off', got {dyn_notch!r}")
    if raw.gyro_b_rad_s is None or filtered.gyro_b_rad_s is None:
        raise ValueError("raw and filtered need gyro_b_rad_s")
    t = raw.t_s
    log_hz = float(1.0 / np.median(np.diff(t)))
    loop_hz = 1e6 / float(params.get("looptime", 1e6 / log_hz) or 1e6 / log_hz)
    up = max(1, round(loop_hz / log_hz))
    fs = log_hz * up
    x = np.asarray(raw.gyro_b_rad_s, dtype=np.float64)
    x0 = x[:1]
    y = signal.resample_poly(x - x0, up, 1, axis=0) + x0 if up > 1 else x.copy()
    t8 = t[0] + np.arange(len(y)) / fs
    stages: list[dict[str, Any]] = []
    notes = [(f"replayed at the {fs:.0f} Hz loop rate on the {log_hz:.0f} Hz pre-filter gyro upsampled {up}x "
              "(band-limited): vibration above the log's Nyquist frequency cannot be replayed")]

    rpm = params.get("rpm_filter") or {}
    harm = int(rpm.get("harmonics", 0) or 0)
    if harm > 0 and motors is not None and motors.rpm is not None:
        hz = np.stack([np.interp(t8, motors.t_s, motors.rpm[:, m] / 60.0) for m in range(motors.rpm.shape[1])], 1)
        y = betaflight_rpm_bank(y, hz, fs, harm, int(rpm.get("q", 500)), float(rpm.get("min_hz", 100)),
                                float(rpm.get("fade_range_hz", 0) or 0), float(rpm.get("lpf_hz", 150)),
                                tuple(int(w) for w in rpm.get("weights", (100,) * harm)))
        stages.append({"stage": "rpm_filter", "params": dict(rpm), "applied": True, "reason": None,
                       "rpm_source": motors.attrs.get("rpm_source", "unknown")})
        if motors.attrs.get("rpm_source") == "estimated":
            notes.append("the RPM notches follow rotor frequencies estimated from the spectrum, not eRPM")
    else:
        why = "rpm_filter off" if harm == 0 else "no motor RPM in the flight"
        stages.append({"stage": "rpm_filter", "params": dict(rpm), "applied": False, "reason": why})

    for i, (f, fc) in enumerate(zip(_pair(params.get("gyro_notch_hz", 0)), _pair(params.get("gyro_notch_cutoff", 0)))):
        ok = 0 < fc < f < fs / 2
        if ok:
            c = _rbj("notch", np.full(len(y), f), fs, f * fc / (f * f - fc * fc))
            y = _biquad_varying(y, np.ascontiguousarray(c))
        stages.append({"stage": f"static_notch_{i + 1}", "params": {"hz": f, "cutoff_hz": fc}, "applied": ok,
                       "reason": None if ok else "disabled (0 or cutoff >= centre)"})

    dyn = _pair(params.get("gyro_lowpass_dyn_hz", 0))
    lp1_type = int(params.get("gyro_lowpass_type", 0) or 0)
    if len(dyn) == 2 and dyn[0] > 0:
        thr = np.zeros(len(t8)) if throttle is None or throttle.thrust_norm is None else \
            np.interp(t8, throttle.t_s, throttle.thrust_norm)
        cut = dyn_lpf_cutoff_hz(thr, dyn[0], dyn[1])
        y = _lowpass(y, lp1_type, np.minimum(cut, 0.45 * fs), fs)
        stages.append({"stage": "lowpass1_dynamic", "params": {"type": lp1_type, "min_hz": dyn[0], "max_hz": dyn[1]},
                       "applied": True, "reason": None, "cutoff_hz_median": float(np.median(cut))})
        if throttle is None:
            notes.append("no mixer throttle: the dynamic lowpass replayed at its minimum")
    else:
        f1 = float(params.get("gyro_lowpass_hz", 0) or 0)
        if 0 < f1 < fs / 2:
            y = _lowpass(y, lp1_type, np.full(len(y), f1), fs)
        stages.append({"stage": "lowpass1", "params": {"type": lp1_type, "hz": f1}, "applied": 0 < f1 < fs / 2,
                       "reason": None if 0 < f1 < fs / 2 else "disabled"})
    f2 = float(params.get("gyro_lowpass2_hz", 0) or 0)
    lp2_type = int(params.get("gyro_lowpass2_type", 0) or 0)
    if 0 < f2 < fs / 2:
        y = _lowpass(y, lp2_type, np.full(len(y), f2), fs)
    stages.append({"stage": "lowpass2", "params": {"type": lp2_type, "hz": f2}, "applied": 0 < f2 < fs / 2,
                   "reason": None if 0 < f2 < fs / 2 else "disabled"})

    lo, hi = float(params.get("dyn_notch_min_hz", 0) or 0), float(params.get("dyn_notch_max_hz", 0) or 0)
    q = float(params.get("dyn_notch_q", 0) or 0) / 100.0
    width = float(params.get("dyn_notch_width_percent", 0) or 0) / 100.0
    if dyn_notch != "off" and q > 0 and 0 < lo < hi:
        if dyn_notch == "spectrum":
            centres = _dyn_centres_spectrum(t, y[::up], log_hz, lo, min(hi, 0.5 * log_hz - 1.0))
            notes.append("dynamic notch: centre per axis = strongest peak of the replayed signal in its range "
                         f"({DYN_NOTCH_FRAME_S * 1e3:.0f} ms frames), not Betaflight's FFT tracker")
        else:
            if motors is not None and motors.rpm is not None:
                t_f0, f0 = motors.t_s, np.mean(motors.rpm, axis=1) / 60.0
            else:
                t_f0, f0 = t, np.full(len(t), lo)
            centres = np.repeat(np.interp(t, t_f0, f0)[:, None], 3, axis=1)
            notes.append("dynamic notch: centre = mean estimated rotor fundamental, not Betaflight's FFT tracker")
        centres = np.clip(centres, lo, hi)
        c8 = np.stack([np.interp(t8, t, centres[:, a]) for a in range(3)], 1)
        for mult in ((1.0,) if width == 0 else (1.0 - width, 1.0 + width)):
            y = np.stack([_biquad_varying(np.ascontiguousarray(y[:, a:a + 1]),
                                          np.ascontiguousarray(_rbj("notch", np.minimum(c8[:, a] * mult, 0.45 * fs),
                                                                    fs, q)))[:, 0] for a in range(3)], 1)
        stages.append({"stage": "dyn_notch", "params": {"q": q, "width": width, "min_hz": lo, "max_hz": hi},
                       "applied": True, "reason": None, "mode": dyn_notch,
                       "centre_hz_median": [float(np.median(centres[:, a])) for a in range(3)]})
    else:
        stages.append({"stage": "dyn_notch", "params": {"q": q, "min_hz": lo, "max_hz": hi}, "applied": False,
                       "reason": "left out (dyn_notch='off')" if dyn_notch == "off" else "disabled"})

    rep = y[::up][: len(t)]
    on = np.asarray(filtered.gyro_b_rad_s, dtype=np.float64)
    n = min(len(on), len(rep))
    axes = {name: _compare(rep[:n, a], on[:n, a]) for a, name in enumerate(_AXES)}
    base = {name: _compare(x[:n, a], on[:n, a]) for a, name in enumerate(_AXES)}
    return {"loop_hz": fs, "log_hz": log_hz, "upsample": up, "stages": stages, "approximations": notes,
            "samples": int(n), "axes": axes, "baseline": base, "quantisation_floor_rms": _quantisation_floor(x, on),
            "rms_residual": float(np.mean([v["rms_residual"] for v in axes.values()])),
            "correlation": float(np.mean([v["correlation"] for v in axes.values()])),
            "baseline_rms_residual": float(np.mean([v["rms_residual"] for v in base.values()])),
            "baseline_correlation": float(np.mean([v["correlation"] for v in base.values()]))}


def _quantisation_floor(a: np.ndarray, b: np.ndarray) -> float | None:
    """RMS difference two independent roundings to the logs' step would leave: step sqrt(2 / 12)."""
    diffs = [np.diff(np.unique(v.ravel())) for v in (a, b)]
    steps = [float(d[d > 0].min()) for d in diffs if np.any(d > 0)]
    return float(max(steps) * np.sqrt(2.0 / 12.0)) if steps else None


def _compare(rep: np.ndarray, on: np.ndarray) -> dict[str, float]:
    res = on - rep
    rms = float(np.sqrt(np.mean(res ** 2)))
    sd = float(np.std(on))
    c = float(np.corrcoef(rep, on)[0, 1]) if np.std(rep) > 0 and sd > 0 else 0.0
    return {"rms_residual": rms, "rms_onboard": sd, "relative_residual": rms / max(sd, 1e-300), "correlation": c}
