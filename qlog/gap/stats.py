"""Statistics for autocorrelated residuals: effective sample size, HAC covariance, tests.

Residuals of flight data are coloured (the channel low-pass, turbulence, unmodelled
effects), so every test and interval here counts *independent* samples, not rows:
the integrated autocorrelation time tau_int = 1 + 2 sum_k rho_k (Sokal's adaptive window:
the sum stops at the first lag M >= 5 tau_int(M)) turns N rows into N / tau_int.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as sst

__all__ = ["autocorrelation", "hac_covariance", "heldout_gain", "integrated_time", "ljung_box"]


def autocorrelation(x: np.ndarray, max_lag: int | None = None) -> np.ndarray:
    """Sample autocorrelation rho_0..rho_max_lag of a 1-D series (FFT, biased estimator)."""
    v = np.asarray(x, dtype=float)
    v = v - v.mean()
    n = v.size
    if n < 2:
        return np.array([1.0])
    m = n - 1 if max_lag is None else min(int(max_lag), n - 1)
    if not np.any(v):  # a constant series: no correlation between lags (rho_k = 0, k > 0)
        return np.concatenate([[1.0], np.zeros(max(m, 0))])
    nfft = 1 << math.ceil(math.log2(2 * n))
    f = np.fft.rfft(v, nfft)
    ac = np.fft.irfft(f * np.conj(f), nfft)[: m + 1]
    return ac / ac[0]


def integrated_time(x: np.ndarray, c: float = 5.0) -> float:
    """Integrated autocorrelation time (>= 1) of a series, or the mean over the columns of (N, k)."""
    v = np.asarray(x, dtype=float)
    if v.ndim == 2:
        return float(np.mean([integrated_time(v[:, j], c) for j in range(v.shape[1])]))
    rho = autocorrelation(v, max(1, v.size // 3))
    tau = 1.0 + 2.0 * np.cumsum(rho[1:])
    for m in range(1, rho.size):
        if m >= c * tau[m - 1]:
            return float(max(1.0, tau[m - 1]))
    return float(max(1.0, tau[-1] if tau.size else 1.0))


def heldout_gain(e0: np.ndarray, e1: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    """Does model 1 predict held-out data better than model 0? A score test robust to colour.

    With Delta = e0 - e1 (what model 1 changes), the held-out gain is
    D = sum w (e0^2 - e1^2) = sum w (Delta^2 + 2 e1 Delta). Given Delta, its randomness is the
    noise term 2 sum_t u_t, u_t = sum_c w_c e1_tc Delta_tc, whose variance is
    4 tau_int(u) sum u_t^2 (tau_int: integrated autocorrelation time). If model 1 only fits
    noise, E[D] = -sum w Delta^2 < 0; z = D / sd is the evidence for model 1.

    Parameters
    ----------
    e0, e1 : (T, C) held-out errors of both models;  weights : (C,)

    Returns
    -------
    (z, gain) : the statistic and D
    """
    d = np.asarray(e0, dtype=float) - np.asarray(e1, dtype=float)
    gain = float(np.sum(weights * (e0 ** 2 - e1 ** 2)))
    u = (weights * e1 * d).sum(axis=1)
    s2 = float(np.sum(u * u))
    if s2 <= 0.0 or u.size < 4:
        return (math.inf if gain > 0 else 0.0), gain
    return gain / (2.0 * math.sqrt(integrated_time(u) * s2)), gain


def hac_covariance(jac: np.ndarray, resid: np.ndarray, bandwidth: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares parameter covariance robust to autocorrelation (Newey-West, Bartlett kernel).

    Parameters
    ----------
    jac : (T, C, p) weighted Jacobian rows (C stacked channel axes per time sample)
    resid : (T, C) weighted residuals at the solution
    bandwidth : Bartlett lag window L (>= 0)

    Returns
    -------
    cov : (p, p) sandwich H^-1 S H^-1, H = sum J^T J, S = sum_l k(l) Gamma_l of the scores
    hinv : (p, p) H^-1 (the white-noise covariance up to sigma^2)
    """
    p = jac.shape[2]
    j2 = jac.reshape(-1, p)
    h = j2.T @ j2
    hinv = np.linalg.pinv(h)
    g = np.einsum("tcp,tc->tp", jac, resid)
    s = g.T @ g
    for lag in range(1, min(int(bandwidth), g.shape[0] - 1) + 1):
        gam = g[lag:].T @ g[:-lag]
        s += (1.0 - lag / (bandwidth + 1.0)) * (gam + gam.T)
    return hinv @ s @ hinv, hinv


def ljung_box(x: np.ndarray, lags: int = 10) -> tuple[float, float]:
    """Ljung-Box portmanteau statistic Q and its chi-square p-value (small p: not white)."""
    v = np.asarray(x, dtype=float)
    n = v.size
    lags = min(lags, n // 4)
    if lags < 1:
        return 0.0, 1.0
    rho = autocorrelation(v, lags)[1:]
    q = float(n * (n + 2) * np.sum(rho ** 2 / (n - np.arange(1, lags + 1))))
    return q, float(sst.chi2.sf(q, lags))
