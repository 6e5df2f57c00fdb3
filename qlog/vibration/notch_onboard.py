"""Replay a flight's own gyro filter settings on its raw gyro and compare with the onboard output.

PX4 (``VehicleAngularVelocity::FilterAngularVelocity``, v1.14+): ESC-RPM dynamic notches
(IMU_GYRO_DNF_EN bit 0, _HMC, _BW, _MIN) -> [FFT notches, IMU_GYRO_DNF_EN bit 1: not replayable
without sensor_gyro_fft, reported] -> static notch 0 (IMU_GYRO_NF0_FRQ/_BW; old logs
IMU_GYRO_NF_FREQ/_BW) -> static notch 1 (IMU_GYRO_NF1_FRQ/_BW) -> 2nd-order Butterworth low-pass
IMU_GYRO_CUTOFF (LowPassFilter2p, bilinear, == scipy ``butter(2, fc, fs=fs)``). Every stage starts
from the DC steady state of the first sample, as the firmware's ``reset(sample)`` does.

The onboard stream (vehicle_angular_velocity) is bias-corrected, calibrated and published at a
lower rate: each onboard sample is compared with the replayed sample at or just before its
stamp, a per-axis offset and gain are fitted (reported), and the residual RMS and correlation
are given with the best lag within +-``max_lag_ms``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import signal

from qlog.flight import Imu, Motors
from qlog.signal.notch import design_notch
from qlog.signal.notch_firmware import px4_dnf_bank
from qlog.vibration.notch_replay import detect_stale, rpm_on

__all__ = ["px4_gyro_chain", "replay_onboard_gyro"]

_GYRO_AXES = ("gyro_x", "gyro_y", "gyro_z")


def _steady_sosfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    zi = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
    return signal.sosfilt(sos, x, axis=0, zi=zi)[0]


def px4_gyro_chain(params: Mapping[str, Any], fs_hz: float) -> list[dict[str, Any]]:
    """The static stages of PX4's gyro filter chain for ``params`` at the raw rate ``fs_hz``.

    Returns a list of ``{"stage", "params", "sos" (K, 6) or None}``; stages that the parameters
    disable (frequency 0, or at or above fs/2) are listed with ``sos=None`` and a reason.
    """
    out = []
    nf = [("notch0", "IMU_GYRO_NF0_FRQ", "IMU_GYRO_NF0_BW"), ("notch1", "IMU_GYRO_NF1_FRQ", "IMU_GYRO_NF1_BW")]
    if "IMU_GYRO_NF0_FRQ" not in params and "IMU_GYRO_NF_FREQ" in params:
        nf[0] = ("notch0", "IMU_GYRO_NF_FREQ", "IMU_GYRO_NF_BW")
    for stage, kf, kb in nf:
        f, bw = float(params.get(kf, 0.0) or 0.0), float(params.get(kb, 20.0) or 0.0)
        ok = f > 0 and bw > 0 and f < fs_hz / 2
        out.append({"stage": stage, "params": {kf: f, kb: bw},
                    "sos": design_notch(f, fs_hz, f / bw)[None] if ok else None,
                    "reason": None if ok else "disabled (frequency 0 or >= fs/2)"})
    fc = float(params.get("IMU_GYRO_CUTOFF", 0.0) or 0.0)
    ok = 0 < fc < fs_hz / 2
    out.append({"stage": "lowpass", "params": {"IMU_GYRO_CUTOFF": fc},
                "sos": signal.butter(2, fc, fs=fs_hz, output="sos") if ok else None,
                "reason": None if ok else "disabled (cutoff 0 or >= fs/2)"})
    return out


def replay_onboard_gyro(
    params: Mapping[str, Any],
    raw: Imu,
    filtered: Imu,
    motors: Motors | None = None,
    max_lag_ms: float = 10.0,
) -> dict[str, Any]:
    """Apply the flight's PX4 gyro filter settings to ``raw`` and compare with ``filtered``.

    Parameters
    ----------
    params : the flight's parameters (``flight.meta.params``).
    raw : Imu with gyro_b_rad_s (N, 3) at the sensor rate (sensor_gyro_fifo, else the best raw IMU).
    filtered : Imu with the onboard gyro_b_rad_s (L, 3) (vehicle_angular_velocity).
    motors : Motors with esc rpm, needed when IMU_GYRO_DNF_EN bit 0 is set.

    Returns
    -------
    dict with ``fs_hz``, ``stages`` (applied / skipped with reasons), ``not_replayed`` (list),
    ``lag_ms`` (best alignment), ``samples``, and ``axes`` {gyro_x: {rms_residual, rms_onboard,
    relative_residual, correlation, offset, gain}}.
    """
    if raw.gyro_b_rad_s is None or filtered.gyro_b_rad_s is None:
        raise ValueError("raw and filtered need gyro_b_rad_s")
    t = raw.t_s
    fs = float(1.0 / np.median(np.diff(t)))
    y = np.asarray(raw.gyro_b_rad_s, dtype=np.float64)
    stages: list[dict[str, Any]] = []
    not_replayed: list[str] = []
    dnf_en = int(params.get("IMU_GYRO_DNF_EN", 0) or 0)
    if dnf_en & 1:
        if motors is not None and motors.rpm is not None:
            hz = np.abs(rpm_on(t, motors, hold=True)) / 60.0
            lost = np.zeros_like(hz, dtype=bool)
            for r in detect_stale(motors):
                lost[:, r.channel - 1] |= (t >= r.t_start_s + 3.0) & (t <= r.t_end_s)
            hmc = int(params.get("IMU_GYRO_DNF_HMC", 3))
            bw = float(params.get("IMU_GYRO_DNF_BW", 15.0))
            fmin = float(params.get("IMU_GYRO_DNF_MIN", 25.0))
            y = px4_dnf_bank(y, hz, ~lost, fs, hmc, bw, fmin)[0]
            stages.append({"stage": "esc_rpm_notches", "params": {"IMU_GYRO_DNF_HMC": hmc, "IMU_GYRO_DNF_BW": bw,
                                                                  "IMU_GYRO_DNF_MIN": fmin}, "applied": True})
        else:
            not_replayed.append("ESC-RPM dynamic notches (IMU_GYRO_DNF_EN bit 0): no motor RPM in the flight")
    if dnf_en & 2:
        not_replayed.append("FFT dynamic notches (IMU_GYRO_DNF_EN bit 1): sensor_gyro_fft peaks are not replayed")
    for st in px4_gyro_chain(params, fs):
        if st["sos"] is not None:
            y = _steady_sosfilt(st["sos"], y)
        stages.append({"stage": st["stage"], "params": st["params"], "applied": st["sos"] is not None,
                       "reason": st["reason"]})

    tf = filtered.t_s
    inside = (tf >= t[0]) & (tf <= t[-1])
    tf, g_on = tf[inside], np.asarray(filtered.gyro_b_rad_s, dtype=np.float64)[inside]
    idx0 = np.searchsorted(t, tf + 1e-7, side="right") - 1
    max_lag = round(max_lag_ms * 1e-3 * fs)
    best_lag, best_c = 0, -np.inf
    for lag in range(-max_lag, max_lag + 1):
        idx = np.clip(idx0 - lag, 0, len(t) - 1)
        c = float(np.mean([_corr(y[idx, a], g_on[:, a]) for a in range(3)]))
        if c > best_c + 1e-12:
            best_lag, best_c = lag, c
    idx = np.clip(idx0 - best_lag, 0, len(t) - 1)
    axes = {}
    for a, name in enumerate(_GYRO_AXES):
        rep, on = y[idx, a], g_on[:, a]
        gain, offset = np.polyfit(rep, on, 1) if np.ptp(rep) > 0 else (1.0, float(np.mean(on - rep)))
        res = on - (gain * rep + offset)
        axes[name] = {"rms_residual": float(np.sqrt(np.mean(res ** 2))), "rms_onboard": float(np.std(on)),
                      "relative_residual": float(np.sqrt(np.mean(res ** 2)) / max(np.std(on), 1e-300)),
                      "correlation": _corr(rep, on), "offset": float(offset), "gain": float(gain)}
    return {"fs_hz": fs, "stages": stages, "not_replayed": not_replayed, "lag_ms": 1e3 * best_lag / fs,
            "samples": len(tf), "axes": axes}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = np.std(a), np.std(b)
    if sa == 0 or sb == 0:
        return 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))
