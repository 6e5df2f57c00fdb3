"""Short-time spectra: STFT spectrograms (scipy.signal.ShortTimeFFT) and Welch PSDs.

PSDs are one-sided, in unit^2/Hz, so that integrating over [0, fs/2] gives the
variance: white noise of density ``d`` unit/sqrt(Hz) reads ``d**2`` everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import ShortTimeFFT, get_window, welch

from qlog.timebase import contiguous_runs, estimate_rate

WINDOW = "hann"


@dataclass(frozen=True)
class Spectrogram:
    """A one-sided PSD over time.

    Attributes
    ----------
    f_hz : (F,) bin frequencies, 0 .. fs/2
    t_s : (T,) frame centre times, s (same clock as the input stamps)
    psd : (..., T, F) unit^2/Hz
    fs_hz : sample rate
    nperseg : window length in samples
    hop : frame step in samples
    window : scipy window name
    t_span_s : (T, 2) first and last sample time of each frame
    """

    f_hz: np.ndarray
    t_s: np.ndarray
    psd: np.ndarray
    fs_hz: float
    nperseg: int
    hop: int
    window: str = WINDOW
    t_span_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def df_hz(self) -> float:
        """Bin spacing, Hz."""
        return self.fs_hz / self.nperseg

    @property
    def window_s(self) -> float:
        return self.nperseg / self.fs_hz

    @property
    def overlap(self) -> float:
        return 1.0 - self.hop / self.nperseg


def frame_layout(fs_hz: float, window_s: float, overlap: float) -> tuple[int, int]:
    """(nperseg, hop) for a window length in seconds and a fractional overlap in [0, 1)."""
    if fs_hz <= 0:
        raise ValueError(f"fs_hz must be > 0, got {fs_hz}")
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f"overlap must be in [0, 1), got {overlap}")
    nperseg = round(window_s * fs_hz)
    if nperseg < 4:
        raise ValueError(f"window_s = {window_s} s is {nperseg} samples at {fs_hz} Hz; need >= 4")
    return nperseg, max(1, round(nperseg * (1.0 - overlap)))


def _stft(nperseg: int, hop: int, fs_hz: float) -> ShortTimeFFT:
    # onesided2X doubles the non-DC bins so the PSD is one-sided (integral = variance).
    return ShortTimeFFT(get_window(WINDOW, nperseg), hop, fs_hz, fft_mode="onesided2X", scale_to="psd")


def stft_spectrogram(x: np.ndarray, fs_hz: float, window_s: float = 0.5, overlap: float = 0.75,
                     axis: int = -1, t0_s: float = 0.0) -> Spectrogram:
    """Spectrogram of uniformly sampled data, frames lying wholly inside the signal.

    Parameters
    ----------
    x : (..., N, ...) samples; time along ``axis``
    fs_hz : sample rate, Hz
    window_s : Hann window length, s (resolution fs / nperseg)
    overlap : fraction of a window shared by consecutive frames, [0, 1)
    axis : time axis of ``x``
    t0_s : time of sample 0

    Returns
    -------
    Spectrogram with psd (..., T, F), the other axes of ``x`` first, each frame detrended
    (mean removed). T is 0 when the signal is shorter than one window.
    """
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    nperseg, hop = frame_layout(fs_hz, window_s, overlap)
    n = x.shape[-1]
    fft = _stft(nperseg, hop, fs_hz)
    f = fft.f
    if n < nperseg:
        return Spectrogram(f, np.zeros(0), np.zeros((*x.shape[:-1], 0, f.size)), float(fs_hz), nperseg, hop,
                           t_span_s=np.zeros((0, 2)))
    p0, p1 = fft.lower_border_end[1], fft.upper_border_begin(n)[1]
    psd = fft.spectrogram(x, detr="constant", p0=p0, p1=p1, axis=-1)  # (..., F, T)
    first = np.arange(p0, p1) * hop - fft.m_num_mid
    span = np.stack([first, first + nperseg - 1], axis=1) / fs_hz + t0_s
    return Spectrogram(f, span.mean(axis=1), np.swapaxes(psd, -1, -2), float(fs_hz), nperseg, hop,
                       t_span_s=span)


def stamped_spectrogram(t_s: np.ndarray, x: np.ndarray, fs_hz: float | None = None, window_s: float = 0.5,
                        overlap: float = 0.75, max_gap_periods: float = 2.0) -> Spectrogram:
    """Spectrogram of time-stamped samples with gaps (dropouts, logging pauses).

    The stamps are split where consecutive samples are more than ``max_gap_periods``
    periods apart; each run is treated as uniformly sampled at ``fs_hz`` (the
    firmware's sampling is uniform; log stamps only jitter), and frame times are the
    mean stamps of their samples. No frame straddles a gap.

    Parameters
    ----------
    t_s : (N,) strictly increasing stamps, s
    x : (N, ...) samples, time first
    fs_hz : sample rate; default 1 / median stamp difference
    window_s, overlap : as :func:`stft_spectrogram`
    max_gap_periods : a stamp difference above this many periods starts a new run

    Returns
    -------
    Spectrogram with psd (..., T, F) (the trailing axes of ``x`` first)
    """
    t_s = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape[0] != t_s.size:
        raise ValueError(f"x has {x.shape[0]} samples along axis 0, t_s has {t_s.size}")
    if fs_hz is None:
        if t_s.size < 2:
            raise ValueError("need >= 2 stamps to estimate fs_hz")
        fs_hz = estimate_rate(t_s)
    parts = []
    for run in contiguous_runs(t_s, max_gap_s=max_gap_periods / fs_hz):
        s = stft_spectrogram(x[run], fs_hz, window_s, overlap, axis=0)
        if s.t_s.size == 0:
            continue
        idx = np.arange(t_s[run].size, dtype=float)
        span = np.interp(s.t_span_s * fs_hz, idx, t_s[run])
        parts.append((span, s.psd))
    nperseg, hop = frame_layout(fs_hz, window_s, overlap)
    f = _stft(nperseg, hop, fs_hz).f
    if not parts:
        return Spectrogram(f, np.zeros(0), np.zeros((*x.shape[1:], 0, f.size)), float(fs_hz), nperseg, hop,
                           t_span_s=np.zeros((0, 2)))
    span = np.concatenate([p[0] for p in parts])
    psd = np.concatenate([p[1] for p in parts], axis=-2)
    return Spectrogram(f, span.mean(axis=1), psd, float(fs_hz), nperseg, hop, t_span_s=span)


def welch_psd(x: np.ndarray, fs_hz: float, window_s: float = 0.5, overlap: float = 0.5,
              axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (one-sided, unit^2/Hz, Hann, mean removed per segment).

    Returns
    -------
    f_hz : (F,)
    psd : x's shape with ``axis`` replaced by F
    """
    nperseg, hop = frame_layout(fs_hz, window_s, overlap)
    x = np.asarray(x, dtype=float)
    nperseg = min(nperseg, x.shape[axis])
    return welch(x, fs_hz, window=WINDOW, nperseg=nperseg, noverlap=nperseg - min(hop, nperseg),
                 detrend="constant", axis=axis)


def to_db(psd: np.ndarray, floor: float = 1e-30) -> np.ndarray:
    """10 log10(psd), with zeros clipped at ``floor``."""
    return 10.0 * np.log10(np.maximum(psd, floor))
