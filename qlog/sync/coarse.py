"""Coarse alignment: the full-range correlation of the observables on a common grid.

On a common grid (``COARSE_HZ`` in :mod:`qlog.sync.align`), the Pearson correlation of every axis
of every pair at every lag leaving ``min_overlap_s`` of overlap (FFT, over the overlapping samples
only, :func:`masked_ncc`), averaged over the axes weighted by the signal-to-noise ratio of their own
peak; parabolic refinement of the peak. The lobe, the best rival peak and the chance level
(Bartlett, :func:`chance_std`) decide refusals (:class:`Peak`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from qlog.sync.observables import Pair
from qlog.timebase import uniform_grid


def _xcorr(fa: np.ndarray, fb: np.ndarray, nfft: int, na: int, nb: int) -> np.ndarray:
    """sum_n a[n + k] b[n] for k = -(nb - 1) .. na - 1, from the rFFTs of zero-padded a and b."""
    c = sfft.irfft(fa * np.conj(fb), nfft)
    return np.concatenate([c[nfft - (nb - 1):], c[:na]])


def masked_ncc(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of x[i] and y[i - k], per axis, over the samples both have, at every lag k.

    Parameters
    ----------
    x : (Nx, m), y : (Ny, m); rows with a NaN are missing samples

    Returns
    -------
    rho : (Nx + Ny - 1, m) for lags k = -(Ny - 1) .. Nx - 1 (NaN where undefined)
    n : (Nx + Ny - 1,) overlapping sample counts
    """
    mx, my = np.all(np.isfinite(x), axis=1), np.all(np.isfinite(y), axis=1)
    nx, ny = len(x), len(y)
    rho = np.full((nx + ny - 1, x.shape[1]), np.nan)
    if not mx.any() or not my.any():
        return rho, np.zeros(nx + ny - 1)
    x = np.where(mx[:, None], x - np.mean(x[mx], axis=0), 0.0)
    y = np.where(my[:, None], y - np.mean(y[my], axis=0), 0.0)
    nfft = sfft.next_fast_len(nx + ny - 1, real=True)
    fmx, fmy = sfft.rfft(mx.astype(float), nfft), sfft.rfft(my.astype(float), nfft)
    fx, fy = sfft.rfft(x, nfft, axis=0), sfft.rfft(y, nfft, axis=0)
    fxx, fyy = sfft.rfft(x * x, nfft, axis=0), sfft.rfft(y * y, nfft, axis=0)
    n = np.rint(_xcorr(fmx, fmy, nfft, nx, ny))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(x.shape[1]):
            sx, sy = _xcorr(fx[:, j], fmy, nfft, nx, ny), _xcorr(fmx, fy[:, j], nfft, nx, ny)
            cov = _xcorr(fx[:, j], fy[:, j], nfft, nx, ny) - sx * sy / n
            vx = _xcorr(fxx[:, j], fmy, nfft, nx, ny) - sx * sx / n
            vy = _xcorr(fmx, fyy[:, j], nfft, nx, ny) - sy * sy / n
            # FFT round-off leaves ~1e-15 of the energies where the overlap has no variance
            floor = 1e-10 * float(np.sum(x[:, j] ** 2)) * float(np.sum(y[:, j] ** 2))
            ok = (n >= 3) & (vx > 0) & (vy > 0) & (vx * vy > floor)
            rho[ok, j] = cov[ok] / np.sqrt(vx[ok] * vy[ok])
    return np.clip(rho, -1.0, 1.0), n


def chance_std(x: np.ndarray, y: np.ndarray, n: float, max_lag: int) -> float:
    """Standard deviation of the correlation of two independent series over n samples (Bartlett).

    ``var = (1 + 2 sum_{m=1..max_lag} r_x(m) r_y(m)) / n``, r the autocorrelations; x (Nx,), y (Ny,)
    with NaN entries missing.
    """
    def acf(a: np.ndarray) -> np.ndarray:
        m = np.isfinite(a)
        a = np.where(m, a - np.mean(a[m]), 0.0)
        nfft = sfft.next_fast_len(2 * len(a), real=True)
        g = sfft.irfft(np.abs(sfft.rfft(a, nfft)) ** 2, nfft)[: max_lag + 1]
        return g / g[0] if g[0] > 0 else np.zeros_like(g)

    rx, ry = acf(x), acf(y)
    k = min(len(rx), len(ry))
    return math.sqrt(max(1.0 + 2.0 * float(np.sum(rx[1:k] * ry[1:k])), 1.0) / max(n, 1.0))


@dataclass(frozen=True)
class Peak:
    """The combined correlation peak of the full-range search and what decides refusals.

    offset_s : s (t_primary = t_other + offset_s);  ncc : combined correlation at the peak
    second_ncc, second_offset_s : the best peak outside the main lobe (None: no other lag)
    lobe_width_ms : -3 dB width of the main lobe;  significance : atanh(ncc) in chance deviations
    overlap_s : overlap at the peak, s
    """

    offset_s: float
    ncc: float
    second_ncc: float | None
    second_offset_s: float | None
    lobe_width_ms: float | None
    significance: float
    overlap_s: float


def coarse_peak(pairs: list[Pair], fs: float, min_overlap_s: float) -> Peak | None:
    """Full-range correlation on a common grid: the peak, its lobe, the best rival and the chance level.

    Axes are averaged weighted by ``rho^2 / (1 - rho^2)`` of their own best peak, so an axis that
    sees no motion adds nothing. None if no lag leaves ``min_overlap_s`` with variance on both sides.
    """
    a0, b0 = min(p.primary.span_s[0] for p in pairs), min(p.other.span_s[0] for p in pairs)
    ga = uniform_grid(a0, max(p.primary.span_s[1] for p in pairs), fs)
    gb = uniform_grid(b0, max(p.other.span_s[1] for p in pairs), fs)
    curves, weights, series, counts = [], [], [], []
    for p in pairs:
        x, y = p.primary.at(ga), p.other.at(gb)
        rho, n = masked_ncc(x, y)
        rho[n < min_overlap_s * fs] = np.nan
        for j in range(rho.shape[1]):
            peak = float(np.nanmax(rho[:, j])) if np.isfinite(rho[:, j]).any() else 0.0
            peak = min(max(peak, 0.0), 1.0 - 1e-9)
            curves.append(rho[:, j])
            weights.append(peak * peak / (1.0 - peak * peak) + 1e-12)
            series.append((x[:, j], y[:, j]))
            counts.append(n)
    w = np.array(weights) / np.sum(weights)
    c = np.sum([wi * r for wi, r in zip(w, curves)], axis=0)
    if not np.isfinite(c).any():
        return None
    lags = np.arange(-(len(gb) - 1), len(ga))
    k1 = int(np.nanargmax(c))
    c1 = float(c[k1])
    shift = 0.0
    if 0 < k1 < len(c) - 1 and np.isfinite(c[k1 - 1]) and np.isfinite(c[k1 + 1]):
        den = c[k1 - 1] - 2.0 * c1 + c[k1 + 1]
        shift = float(0.5 * (c[k1 - 1] - c[k1 + 1]) / den) if den < 0 else 0.0
    lo, hi, width = _lobe(c, k1, fs)
    outside = np.isfinite(c)
    outside[lo:hi + 1] = False
    k2 = int(np.argmax(np.where(outside, c, -np.inf))) if outside.any() else None
    n1 = float(min(n[k1] for n in counts))
    max_lag = max(1, int(min(20.0 * fs, 0.25 * n1)))
    sigma = [chance_std(x, y, n1, max_lag) if wi > 1e-6 else 0.0 for (x, y), wi in zip(series, w)]
    sigma_c = math.sqrt(float(np.sum((w * np.array(sigma)) ** 2)))
    return Peak(offset_s=float(a0 - b0 + (lags[k1] + shift) / fs), ncc=c1,
                 second_ncc=None if k2 is None else float(c[k2]),
                 second_offset_s=None if k2 is None else float(a0 - b0 + lags[k2] / fs), lobe_width_ms=width,
                 significance=math.atanh(min(max(c1, 0.0), 1.0 - 1e-12)) / max(sigma_c, 1e-12), overlap_s=n1 / fs)


def _lobe(c: np.ndarray, k1: int, fs: float) -> tuple[int, int, float | None]:
    """Main lobe [lo, hi] (down to half the peak, then on to the next minimum) and its -3 dB width, ms."""
    half = 0.5 * c[k1]
    bounds: list[int] = []
    cross: list[float | None] = []
    for step in (-1, 1):
        k = k1
        while 0 <= k + step < len(c) and np.isfinite(c[k + step]) and c[k + step] > half:
            k += step
        j = k + step
        ok = 0 <= j < len(c) and np.isfinite(c[j])
        cross.append(k + step * (c[k] - half) / (c[k] - c[j]) if ok else None)
        while 0 <= k + step < len(c) and np.isfinite(c[k + step]) and c[k + step] <= c[k]:
            k += step
        bounds.append(k)
    lo_x, hi_x = cross
    width = None if lo_x is None or hi_x is None else float((hi_x - lo_x) / fs * 1e3)
    return bounds[0], bounds[1], width
