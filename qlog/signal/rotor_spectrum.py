"""The line spectrum the rotor-frequency estimate works on, and the comb score of candidate
fundamentals in it (alias-aware).

The line spectrum is the STFT PSD of every IMU axis divided by its own smooth background (a
running low percentile over frequency, rescaled to the mean of an exponentially distributed
periodogram bin), averaged over the axes that carry lines: about 1 in noise whatever the noise
colour, large on lines. Frames are zero-padded ``PAD`` times so that a line's position is read between bins.
Scores are in dB of that ratio, floored at 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import percentile_filter
from scipy.signal import ShortTimeFFT, get_window

from qlog.signal.harmonics import fold_frequency
from qlog.signal.spectrum import frame_layout
from qlog.timebase import contiguous_runs

__all__ = ["LineSpectrum", "comb_score", "line_db", "line_spectrum"]

PAD = 4
"""Zero-padding factor of each frame's FFT."""
BACKGROUND_HZ = 60.0
"""Width of the running background window."""
BACKGROUND_PERCENTILE = 30.0
LINE_RATIO = 10.0
"""Cells 10 dB over the background count as line content of an axis (noise: 5e-5 of the cells)."""
AXIS_KEEP = 0.1
"""Axes with less than this share of the best axis' line content are left out of the average."""
HALF_MULTIPLES = (0.5, 1.5, 2.5)
"""Where the lines of a rotor at half a candidate's frequency would stand, in units of the candidate."""
_EXP_PERCENTILE = -np.log(1.0 - BACKGROUND_PERCENTILE / 100.0)
"""The 30th percentile of an exponential variable is 0.357 of its mean."""


@dataclass(frozen=True)
class LineSpectrum:
    """Background-normalised PSD averaged over IMU axes.

    Attributes
    ----------
    t_s : (T,) frame centre times, s
    t_span_s : (T, 2) first and last sample time of each frame, s
    f_hz : (F,) padded bin frequencies, 0 .. fs/2
    ratio : (T, F) PSD / background, mean over axes (about 1 in noise)
    fs_hz : sample rate, Hz
    df_hz : true resolution fs / nperseg, Hz
    f_floor_hz : lines folding below this are not scored (the flight's own motion lives there)
    axes_used : input columns averaged (those with lines: at least ``AXIS_KEEP`` of the best
        axis' share of cells above ``LINE_RATIO``)
    """

    t_s: np.ndarray
    t_span_s: np.ndarray
    f_hz: np.ndarray
    ratio: np.ndarray
    fs_hz: float
    df_hz: float
    f_floor_hz: float
    axes_used: tuple[int, ...] = ()

    @property
    def step_hz(self) -> float:
        return float(self.f_hz[1] - self.f_hz[0])


def line_spectrum(t_s: np.ndarray, x: np.ndarray, fs_hz: float, window_s: float, overlap: float = 0.75,
                  max_gap_periods: float = 2.0, f_floor_hz: float | None = None) -> LineSpectrum:
    """Line spectrum of time-stamped samples ``x`` (N, C); frames never straddle a gap.

    Parameters
    ----------
    t_s : (N,) strictly increasing stamps, s
    x : (N, C) samples of C axes (any units; each axis is normalised by its own background)
    fs_hz : sample rate, Hz
    window_s, overlap : Hann window length, s, and fractional overlap
    f_floor_hz : default max(15 Hz, 3 resolution bins)
    """
    t_s = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    x = x.reshape(t_s.size, x.shape[1] if x.ndim == 2 else 1)
    nperseg, hop = frame_layout(fs_hz, window_s, overlap)
    fft = ShortTimeFFT(get_window("hann", nperseg), hop, fs_hz, mfft=PAD * nperseg, scale_to="psd")
    spans, psds = [], []
    for run in contiguous_runs(t_s, max_gap_s=max_gap_periods / fs_hz):
        n = run.stop - run.start
        if n < nperseg:
            continue
        p0, p1 = fft.lower_border_end[1], fft.upper_border_begin(n)[1]
        if p1 <= p0:
            continue
        psd = fft.spectrogram(x[run].T, detr="constant", p0=p0, p1=p1, axis=-1)  # (C, F, T)
        first = np.arange(p0, p1) * hop - fft.m_num_mid
        idx = np.stack([first, first + nperseg - 1], axis=1).astype(float)
        spans.append(np.interp(idx, np.arange(n, dtype=float), t_s[run]))
        psds.append(np.moveaxis(psd, -1, 1))  # (C, T, F)
    f = fft.f
    df = fs_hz / nperseg
    floor = max(15.0, 3.0 * df) if f_floor_hz is None else float(f_floor_hz)
    if not psds:
        return LineSpectrum(np.zeros(0), np.zeros((0, 2)), f, np.zeros((0, f.size)), float(fs_hz), df, floor,
                            tuple(range(x.shape[1])))
    span = np.concatenate(spans)
    psd = np.concatenate(psds, axis=1)
    # the background from the unpadded bins (every PAD-th padded bin is one) is as good and far cheaper
    width = max(5, round(BACKGROUND_HZ / df) | 1)
    coarse = psd[:, :, ::PAD]
    # the PSD is even about 0 and fs/2: mirror, never repeat one (chi2 with 1 dof) edge bin
    bg_c = percentile_filter(coarse, BACKGROUND_PERCENTILE, size=(1, 1, width), mode="mirror") / _EXP_PERCENTILE
    fc = f[::PAD]
    bg = np.stack([[np.interp(f, fc, row) for row in ax] for ax in bg_c]) if fc.size > 1 else bg_c
    ratio = psd / np.maximum(bg, np.finfo(float).tiny)
    band = (f >= floor) & (f <= fs_hz / 2 - df)
    content = np.mean(ratio[:, :, band] > LINE_RATIO, axis=(1, 2)) if band.any() else np.ones(ratio.shape[0])
    # an axis without lines (a low-passed accelerometer) would only dilute the others
    keep = content >= AXIS_KEEP * content.max() if content.max() > 0 else np.ones(content.size, bool)
    return LineSpectrum(span.mean(axis=1), span, f, ratio[keep].mean(axis=0), float(fs_hz), df, floor,
                        tuple(int(i) for i in np.flatnonzero(keep)))


def _level_db(spec: LineSpectrum, rows: np.ndarray, folded_hz: np.ndarray) -> np.ndarray:
    """dB of the line spectrum at folded frequencies (linear interpolation; mirrored at 0 and fs/2)."""
    nyq = spec.fs_hz / 2
    f = np.abs(folded_hz)
    f = np.where(f > nyq, 2 * nyq - f, f)
    pos = f / spec.step_hz
    i0 = np.clip(np.floor(pos).astype(int), 0, spec.f_hz.size - 2)
    w = pos - i0
    r = spec.ratio[rows, i0] * (1.0 - w) + spec.ratio[rows, i0 + 1] * w
    return 10.0 * np.log10(np.maximum(r, 1e-30))


def line_db(spec: LineSpectrum, rows: np.ndarray, f_hz: np.ndarray, prominence: bool = False) -> np.ndarray:
    """dB of the line spectrum at (unfolded) frequencies, floored at 0; NaN where the folded
    frequency is unusable.

    With ``prominence`` the level is taken relative to the mean level 1.5 resolution bins either
    side, so that a point between two close lines (a valley) scores nothing while a line
    still does.

    Parameters
    ----------
    rows : frame indices broadcastable to ``f_hz``
    f_hz : true frequencies, Hz (any shape; NaN allowed)
    """
    f = np.asarray(f_hz, dtype=float)
    folded, _ = fold_frequency(np.nan_to_num(f), spec.fs_hz)
    d = _level_db(spec, rows, folded)
    if prominence:
        side = 1.5 * spec.df_hz
        d = d - 0.5 * (_level_db(spec, rows, folded - side) + _level_db(spec, rows, folded + side))
    usable = np.isfinite(f) & (f > 0) & (folded >= spec.f_floor_hz) & (folded <= spec.fs_hz / 2 - spec.df_hz)
    return np.where(usable, np.maximum(d, 0.0), np.nan)


def comb_score(spec: LineSpectrum, rows: np.ndarray, f0_hz: np.ndarray, harmonics: tuple[int, ...] = (1, 2, 3),
               cap_db: float | None = 20.0, subharmonic_weight: float = 0.5, prominence: bool = True) -> np.ndarray:
    """Evidence that ``f0_hz`` is a fundamental: mean dB at its harmonics minus half the mean dB at
    0.5, 1.5 and 2.5 f0.

    Lines there mean f0 is more likely the second harmonic of a rotor at f0 / 2, hence the
    penalty. Harmonics folding into the unusable band count as 0 dB, so that a candidate is not
    favoured for having fewer lines to show. ``cap_db`` clips single strong lines so that no
    one line decides (None: no cap); ``prominence`` scores line shapes (see :func:`line_db`)
    rather than levels, which matters where folded harmonics crowd together.
    """
    f0 = np.asarray(f0_hz, dtype=float)
    tot = np.zeros(np.broadcast_shapes(np.shape(rows), f0.shape))
    cnt = np.zeros_like(tot)
    for k in harmonics:
        d = line_db(spec, rows, k * f0, prominence)
        if cap_db is not None:
            d = np.minimum(d, cap_db)
        ok = np.isfinite(d)
        tot += np.where(ok, d, 0.0)
        cnt += ok
    score = tot / len(harmonics)
    if subharmonic_weight:
        sub = np.zeros_like(score)
        for mult in HALF_MULTIPLES:
            d = line_db(spec, rows, mult * f0, prominence)
            sub += np.nan_to_num(np.minimum(d, cap_db) if cap_db is not None else d)
        score = score - subharmonic_weight * sub / len(HALF_MULTIPLES)
    return np.where(cnt > 0, score, 0.0)
