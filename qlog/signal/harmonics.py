"""Rotor-harmonic lines in a spectrogram: where they are (alias-aware) and how much noise they carry.

Harmonic k of rotor i sits at f = k rpm_i / 60 (thesis Appendix A.2.2, Fig. A.4). Sampled
at fs, a line above fs/2 shows up folded at |f - n fs|, n = round(f / fs); it is drawn
and scored there and flagged as aliased (firmware notches drop such lines).

Scoring, per frame and line: the mean PSD in the line's band |f_bin - f| <= w against the
local background, the median PSD of the bins within ``NEIGHBOURHOOD_HZ`` of the band that
lie outside every predicted band (divided by ln 2: the median of an exponentially
distributed periodogram bin is ln 2 times its mean). Band half-width
w = max(2 bins, REL_WIDTH f_true) + k * (rotor-speed spread within the frame) / 2, capped
at max(2 bins, MAX_REL_WIDTH f_true).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qlog.units import rpm_to_hz

REL_WIDTH = 0.02
"""Band half-width as a fraction of the (unfolded) line frequency."""
MAX_REL_WIDTH = 0.08
"""Cap on the half-width when the rotor speed changes fast within a frame (the line smears)."""
NEIGHBOURHOOD_HZ = 25.0
"""Background bins are taken up to this far outside a line's band (at least 10 bins)."""
MIN_BACKGROUND_BINS = 5


@dataclass(frozen=True)
class HarmonicLines:
    """Predicted rotor-harmonic lines at the frames of a spectrogram.

    Attributes
    ----------
    t_s : (T,) frame times, s
    rotor_hz : (T, M) rotation frequency of each rotor averaged over each frame (NaN: no data)
    harmonics : (K,) harmonic numbers, 1..K
    f_true_hz : (T, M, K) k * rotor_hz
    f_hz : (T, M, K) where the line appears after sampling: folded into [0, fs/2]
    aliased : (T, M, K) bool, f_true_hz > fs/2
    half_width_hz : (T, M, K) band half-width used for scoring
    spinning : (T, M) bool, the rotor turns fast enough to score (and the data covers the frame)
    fs_hz : sample rate of the spectrum
    source : where rotor_hz came from ("motors:commanded", "estimated", ...)
    """

    t_s: np.ndarray
    rotor_hz: np.ndarray
    harmonics: np.ndarray
    f_true_hz: np.ndarray
    f_hz: np.ndarray
    aliased: np.ndarray
    half_width_hz: np.ndarray
    spinning: np.ndarray
    fs_hz: float
    source: str = ""

    @property
    def n_motors(self) -> int:
        return int(self.rotor_hz.shape[1])


def fold_frequency(f_hz: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Apparent frequency of a tone at ``f_hz`` sampled at ``fs_hz``.

    Returns
    -------
    folded : |f - n fs| with n = round(f / fs), in [0, fs/2]
    aliased : bool, f > fs / 2
    """
    f = np.abs(np.asarray(f_hz, dtype=float))
    return np.abs(f - np.round(f / fs_hz) * fs_hz), f > 0.5 * fs_hz


def frame_average(t_s: np.ndarray, values: np.ndarray, t_span_s: np.ndarray,
                  n_sub: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Average a sampled signal over each frame's window, weighted like the frame's energy.

    The signal (piecewise linear between samples) is averaged exactly over ``n_sub``
    sub-intervals of each frame; the sub-averages are combined with the squared Hann
    window, the weight each instant has in the frame's PSD.

    Parameters
    ----------
    t_s : (N,) sample times, s
    values : (N, M) samples
    t_span_s : (T, 2) first and last time of each frame

    Returns
    -------
    mean : (T, M) weighted frame averages (NaN where the samples do not cover the frame)
    spread : (T, M) max - min of the sub-averages carrying > 10 % of the peak weight
    covered : (T,) bool
    """
    t_s = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float).reshape(t_s.size, -1)
    span = np.asarray(t_span_s, dtype=float).reshape(-1, 2)
    n_t, n_m = span.shape[0], v.shape[1]
    if t_s.size < 2 or n_t == 0:
        nan = np.full((n_t, n_m), np.nan)
        return nan, nan.copy(), np.zeros(n_t, bool)
    period = float(np.median(np.diff(t_s)))
    covered = (span[:, 0] >= t_s[0] - period) & (span[:, 1] <= t_s[-1] + period)
    steps = 0.5 * (v[1:] + v[:-1]) * np.diff(t_s)[:, None]
    integral = np.concatenate([np.zeros((1, n_m)), np.cumsum(steps, axis=0)])
    edges = span[:, :1] + (span[:, 1:] - span[:, :1]) * np.linspace(0.0, 1.0, n_sub + 1)  # (T, S+1)
    at = _integral_at(t_s, v, integral, edges)  # (T, S+1, M)
    sub = np.diff(at, axis=1) / np.diff(edges, axis=1)[:, :, None]
    centre = (np.arange(n_sub) + 0.5) / n_sub
    w = np.sin(np.pi * centre) ** 4  # Hann^2
    mean = np.einsum("tsm,s->tm", sub, w / w.sum())
    heavy = w > 0.1 * w.max()
    spread = sub[:, heavy].max(axis=1) - sub[:, heavy].min(axis=1)
    mean[~covered] = np.nan
    spread[~covered] = np.nan
    return mean, spread, covered


def _integral_at(t_s: np.ndarray, v: np.ndarray, integral: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Running integral (N, M) of the linear interpolant at times tq (...,) -> (..., M); held flat outside."""
    i = np.clip(np.searchsorted(t_s, tq, side="right") - 1, 0, t_s.size - 2)
    dt = (tq - t_s[i])[..., None]
    y0, y1 = v[i], v[i + 1]
    slope = (y1 - y0) / (t_s[i + 1] - t_s[i])[..., None]
    inside = integral[i] + y0 * dt + 0.5 * slope * dt * dt
    before = integral[0] + v[0] * (tq - t_s[0])[..., None]
    after = integral[-1] + v[-1] * (tq - t_s[-1])[..., None]
    tq = tq[..., None]
    return np.where(tq < t_s[0], before, np.where(tq > t_s[-1], after, inside))


def harmonic_lines(t_s: np.ndarray, rotor_hz: np.ndarray, fs_hz: float, df_hz: float, harmonics: int = 6,
                   spread_hz: np.ndarray | None = None, min_rotor_hz: float | None = None,
                   source: str = "") -> HarmonicLines:
    """Harmonic lines k * rotor_hz, k = 1..harmonics, folded into [0, fs/2].

    This is the entry point for rotor frequencies from any source (RPM telemetry,
    commands, an estimate from the spectrum itself).

    Parameters
    ----------
    t_s : (T,) frame times, s
    rotor_hz : (T, M) rotation frequency of each rotor, Hz (NaN: unknown)
    fs_hz : sample rate of the analysed signal, Hz
    df_hz : bin spacing of the spectrum, Hz
    harmonics : number of harmonics K
    spread_hz : (T, M) variation of rotor_hz within each frame (default 0)
    min_rotor_hz : rotors slower than this do not count as spinning (default max(5 Hz, 2 bins))
    source : provenance label
    """
    rotor = np.asarray(rotor_hz, dtype=float)
    if rotor.ndim != 2 or rotor.shape[0] != np.size(t_s):
        raise ValueError(f"rotor_hz must be (T, M) with T = {np.size(t_s)}, got {rotor.shape}")
    if harmonics < 1:
        raise ValueError(f"harmonics must be >= 1, got {harmonics}")
    spread = np.zeros_like(rotor) if spread_hz is None else np.nan_to_num(np.asarray(spread_hz, dtype=float))
    k = np.arange(1, harmonics + 1)
    f_true = rotor[:, :, None] * k
    folded, aliased = fold_frequency(np.nan_to_num(f_true), fs_hz)
    f_abs = np.nan_to_num(f_true)
    half = np.minimum(np.maximum(2.0 * df_hz, REL_WIDTH * f_abs) + 0.5 * k * spread[:, :, None],
                      np.maximum(2.0 * df_hz, MAX_REL_WIDTH * f_abs))
    floor = max(5.0, 2.0 * df_hz) if min_rotor_hz is None else min_rotor_hz
    spinning = np.isfinite(rotor) & (np.nan_to_num(rotor) >= floor)
    return HarmonicLines(np.asarray(t_s, dtype=float), rotor, k, f_true, folded,
                         aliased & spinning[:, :, None],
                         half, spinning, float(fs_hz), source)


def rotor_hz_of_frames(t_s: np.ndarray, rpm: np.ndarray,
                       t_span_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotor_hz (T, M), spread_hz (T, M)) from an RPM stream (N, M), averaged over each frame."""
    mean, spread, _ = frame_average(t_s, rpm_to_hz(rpm), t_span_s)
    return mean, spread
