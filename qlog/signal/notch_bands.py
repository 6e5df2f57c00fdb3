"""Noise measures for notch evaluation: in-band line energy and complementary-filter weights.

In-band energy: an STFT (Hann, about 0.25 s, abutting frames) of each axis; per frame, the power in the bins
within ``band_hz`` of the line's frequency range over that frame, summed over frames and over
axes (each axis divided by its raw variance, so gyro and accelerometer weigh the same).

Complementary filter (thesis A.2.2.3, one decoupled axis, no bias, constant |a|):
sigma1^2 = Var[a] / |a|^2, sigma2^2 = dt^2 Var[w];
Var[g] = (w^2 sigma1^2 + (1 - w)^2 sigma2^2) / (w (2 - w))              thesis (A.17)
w* = (sqrt(sigma2^2 (4 sigma1^2 + sigma2^2)) - sigma2^2) / (2 sigma1^2)  thesis (A.18)
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from qlog.signal.harmonics import fold_frequency

__all__ = ["BandPower", "complementary_table", "complementary_variance", "complementary_weight", "notch_centres"]


def notch_centres(line_hz: np.ndarray, fs_hz: float, fold: bool = True, fold_min_hz: float = 0.0) -> np.ndarray:
    """Notch centres for lines at ``line_hz``: the line itself below fs/2; an aliased line at its
    folded frequency if ``fold`` and that is >= ``fold_min_hz`` (a folded notch inside the control
    band would remove body motion), else 0 (no notch: the kernels pass it through)."""
    f = np.asarray(line_hz, dtype=np.float64)
    if not fold or (f.size and np.all(f < fs_hz / 2)):
        return f.copy()
    folded, _ = fold_frequency(f, fs_hz)
    return np.where(f < fs_hz / 2, f, np.where(folded >= fold_min_hz, folded, 0.0))


class BandPower:
    """Per-frame cumulative power spectra of one multi-axis signal, for fast band sums.

    Parameters
    ----------
    x : (N, C) samples at ``fs_hz``.
    norm : (C,) per-axis divisor (e.g. the raw variance).
    window_s : STFT window length, s (rounded to a power of two samples).
    """

    def __init__(self, x: np.ndarray, fs_hz: float, norm: np.ndarray, window_s: float = 0.25) -> None:
        if len(x) < 24:
            raise ValueError(f"x has {len(x)} samples; band powers need >= 24")
        n = int(2 ** round(math.log2(max(window_s * fs_hz, 16))))
        # frame k spans [k n - n/2, k n + n/2): one frame fully inside the signal needs len >= 1.5 n
        n = min(n, int(2 ** math.floor(math.log2(max(len(x) / 1.5, 16)))))
        self.fs_hz = fs_hz
        self.nwin = n
        self.hop = n  # abutting Hann frames: enough for band energies, half the cost of 50 % overlap
        sft = signal.ShortTimeFFT(signal.windows.hann(n, sym=False), hop=self.hop, fs=fs_hz, scale_to="psd")
        spec = sft.stft(np.asarray(x, dtype=np.float64), axis=0)  # (bins, C, frames)
        p = np.abs(spec) ** 2 / np.asarray(norm, dtype=np.float64)[None, :, None]
        p = p.sum(axis=1).T  # (frames, bins), axes summed
        self.df_hz = fs_hz / n
        self.n_bins = p.shape[1]
        k0, k1 = sft.lower_border_end[1], sft.upper_border_begin(len(x))[1]
        self.frames = np.arange(k0, max(k1, k0 + 1))  # frames fully inside the signal
        self.frame_start = self.frames * self.hop - sft.m_num_mid
        self.cum = np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(p, axis=1)], axis=1)[self.frames]

    def bins(self, f_line_hz: np.ndarray, band_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-frame bin ranges [lo, hi) covering each line +- ``band_hz`` over the frame.

        ``f_line_hz`` is (N,) or (N, L) Hz; returns lo, hi (F,) or (F, L) and ``ok`` (the line is
        finite and above 0 Hz throughout the frame). The same for every ``BandPower`` of equal
        length, so compute once and pass to :meth:`energy`.
        """
        f = np.asarray(f_line_hz, dtype=np.float64)
        one = f.ndim == 1
        f = f.reshape(len(f), -1)
        n_fr = len(self.frame_start)
        s0 = int(self.frame_start[0])  # abutting frames: starts are s0 + r * nwin, all inside the signal
        seg = f[s0:s0 + n_fr * self.nwin].reshape(n_fr, self.nwin, -1)
        with np.errstate(invalid="ignore"):
            ok = np.all(seg > 0, axis=1)  # False for NaN too
            lo_f, hi_f = np.where(ok, seg.min(axis=1), 1.0), np.where(ok, seg.max(axis=1), 1.0)
        lo = np.clip(np.floor((lo_f - band_hz) / self.df_hz), 0, self.n_bins).astype(np.int64)
        hi = np.clip(np.ceil((hi_f + band_hz) / self.df_hz) + 1, 0, self.n_bins).astype(np.int64)
        ok &= hi > lo
        return (lo[:, 0], hi[:, 0], ok[:, 0]) if one else (lo, hi, ok)

    def energy(self, bins: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray | float:
        """Sum over frames of the power in the bin ranges from :meth:`bins` (per line)."""
        lo, hi, ok = bins
        rows = np.arange(lo.shape[0]).reshape((-1,) + (1,) * (lo.ndim - 1))
        e = np.sum(np.where(ok, self.cum[rows, hi] - self.cum[rows, lo], 0.0), axis=0)
        return float(e) if np.ndim(e) == 0 else e

    def line_energy(self, f_line_hz: np.ndarray, band_hz: float) -> float:
        """Power within ``band_hz`` of the line (N,) Hz, summed over frames (see :meth:`bins`)."""
        return float(np.sum(self.energy(self.bins(f_line_hz, band_hz))))


def complementary_variance(w: float, sigma1_sq: float, sigma2_sq: float) -> float:
    """Predicted steady-state variance of the complementary filter at weight w, thesis (A.17).

    At w = 0 (gyro only) the integrated gyro noise grows without bound unless the gyro is noiseless.
    """
    if w <= 0:
        return 0.0 if sigma2_sq <= 0 else math.inf
    return (w * w * sigma1_sq + (1 - w) ** 2 * sigma2_sq) / (w * (2 - w))


def complementary_weight(sigma1_sq: float, sigma2_sq: float) -> float:
    """Optimal complementary-filter weight, thesis (A.18)."""
    if sigma1_sq <= 0:
        return 1.0
    return (math.sqrt(sigma2_sq * (4 * sigma1_sq + sigma2_sq)) - sigma2_sq) / (2 * sigma1_sq)


def complementary_table(stages: dict[str, tuple[np.ndarray, np.ndarray]], fs_hz: float) -> dict:
    """Optimal weight and predicted variance per stage from (accel (N, 3), gyro (N, 3)) data.

    Variances are the mean over the three axes (the thesis analyses one decoupled axis);
    |a| is the mean accelerometer norm of the first stage. Also gives each stage's predicted
    variance at every other stage's optimal weight (the thesis's 6.02e-7 comparison).
    Empty when the accelerometer reads zero throughout (no gravity direction to fuse).
    """
    dt = 1.0 / fs_hz
    first = next(iter(stages.values()))
    a_norm_sq = float(np.mean(np.linalg.norm(first[0], axis=1))) ** 2
    if not a_norm_sq > 0 or not math.isfinite(a_norm_sq):
        return {}
    sig = {k: (float(np.mean(np.var(a, axis=0))) / a_norm_sq, dt * dt * float(np.mean(np.var(g, axis=0))))
           for k, (a, g) in stages.items()}
    w = {k: complementary_weight(*s) for k, s in sig.items()}
    out = {}
    for k, (s1, s2) in sig.items():
        out[k] = {"sigma1_sq": s1, "sigma2_sq": s2, "weight": w[k],
                  "predicted_variance": complementary_variance(w[k], s1, s2),
                  "predicted_variance_at_weight_of": {o: complementary_variance(w[o], s1, s2) for o in sig}}
    return out
