"""Rotor-harmonic notch cascade for measured IMU axes, alias-aware.

Every rotor contributes ``harmonics`` lines at k x its rotation frequency. A line above fs/2
appears in the samples at its folded frequency |f - n fs|; it is notched there when that
frequency lies at or above ``2 band_hz`` (a folded notch inside the channel's band would
remove body motion), else left alone.

Zero-phase, only the part of the signal above ``2 band_hz`` passes through the notches: a notch
whose centre moves with the rotors modulates whatever passes it, and the large slow body motion
must not pass it (a 1 Hz swing through a cascade whose folded lines sweep with the rotors comes
out 30 % off without the split, 1e-8 with it). The causal pass, as onboard, notches everything.
"""

from __future__ import annotations

import numpy as np

from qlog.measure.filters import butter_lowpass, filtfilt_sos
from qlog.signal.notch_bands import notch_centres
from qlog.signal.notch_kernel import notch_cascade
from qlog.timebase import resample
from qlog.units import rpm_to_hz

__all__ = ["notch_rotor_harmonics", "rotor_line_centres"]

NYQUIST_MARGIN = 0.49
"""Centres at or above this fraction of fs are dropped (the biquad is ill-conditioned there)."""


def rotor_line_centres(rpm: np.ndarray, fs_hz: float, harmonics: int, fold_min_hz: float) -> np.ndarray:
    """Notch centres of the rotor lines, aliased lines at their folded frequency.

    Parameters
    ----------
    rpm : (N, n) rotor speeds at the signal's stamps, RPM (negative values count as 0)
    fs_hz : sample rate of the signal, Hz
    harmonics : lines per rotor (1 x .. harmonics x the rotation frequency)
    fold_min_hz : folded lines below this get no notch

    Returns
    -------
    (N, n * harmonics) Hz, rotor-major; 0 where no notch applies
    """
    k = np.arange(1, harmonics + 1)
    lines = (rpm_to_hz(np.clip(rpm, 0.0, None))[:, :, None] * k).reshape(len(rpm), -1)
    f0 = notch_centres(lines, fs_hz, fold=True, fold_min_hz=fold_min_hz)
    return np.where(f0 < NYQUIST_MARGIN * fs_hz, f0, 0.0)


def notch_rotor_harmonics(x: np.ndarray, fs_hz: float, t_s: np.ndarray, rotor_t_s: np.ndarray,
                          rotor_rpm: np.ndarray, *, harmonics: int, q: float, band_hz: float,
                          zero_phase: bool = True, split_hz: float | None = None) -> np.ndarray:
    """Rotor-harmonic notch cascade (PX4 form = scipy iirnotch) on a time-major signal.

    Parameters
    ----------
    x : (N,) or (N, C) samples at stamps ``t_s`` (uniform at ``fs_hz``)
    fs_hz : sample rate of ``x``, Hz
    t_s : (N,) s;  rotor_t_s : (M,) s;  rotor_rpm : (M, n) RPM, linearly interpolated to ``t_s``
    harmonics, q : lines per rotor and the notches' quality factor
    band_hz : the channel's pass band: folded lines below ``2 band_hz`` are not notched
    zero_phase : forward then backward through the cascade, on the split; else one causal pass
        over the whole signal, as onboard
    split_hz : notches act on the part of ``x`` above this (zero-phase 4th-order Butterworth
        split; default ``2 band_hz``). About ``(f / split_hz)^-8`` of a line at ``f`` stays in the
        part below, unnotched: a channel without a sharp low-pass after the notch (a
        Savitzky-Golay derivative) splits lower

    Returns
    -------
    (N, ...) float, same shape as ``x``
    """
    f0 = rotor_line_centres(resample(rotor_t_s, rotor_rpm, t_s, outside="hold"), fs_hz, harmonics,
                            2.0 * band_hz)
    a = np.asarray(x, dtype=float)
    if not zero_phase:
        return np.ascontiguousarray(notch_cascade(a, f0, fs_hz, q))
    low = filtfilt_sos(a, butter_lowpass(2.0 * band_hz if split_hz is None else split_hz, fs_hz))
    y = notch_cascade(a - low, f0, fs_hz, q)
    return np.ascontiguousarray(low + notch_cascade(y[::-1], f0[::-1], fs_hz, q)[::-1])
