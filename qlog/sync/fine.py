"""Fine alignment: the continuous offset and drift that maximise the likelihood of the residuals.

The higher-rate side of each pair is interpolated at the lower-rate side's stamps mapped by
``t_primary = (1 + drift) t_other + offset``; the offset maximises the Gaussian log-likelihood of
the residuals ``J = sum_pairs B_p sum_axes -log(1 - rho^2)`` (B_p the pair's bandwidth: independent
samples per second / 2). ``J`` is summed over windows of :data:`WINDOW_S` (angles are detrended per
window, which removes a gyro bias).

Drift: ``J`` is maximised in each window; a line through the window offsets weighted by their
likelihood curvature gives the drift (:func:`window_offsets`).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from qlog.sync.observables import Observable, Pair
from qlog.timebase import map_time, unmap_time

FINE_REF_HZ = 250.0
"""The lower-rate side of a pair is used at most at this rate in the fine search, Hz."""
MAX_DRIFT_PPM = 1000.0
"""Largest clock drift the windowed search looks for, ppm."""
WINDOW_S = 6.0
"""Target length of the drift windows, s (4 to 12 windows)."""


Window = tuple[float, float]
"""A span of the other flight's clock, (start s, end s)."""


@dataclass(frozen=True)
class FinePair:
    """A pair for the continuous search: the lower-rate side's samples against the other side."""

    name: str
    ref_is_primary: bool
    t_ref: np.ndarray
    v_ref: np.ndarray
    other: Observable
    bandwidth_hz: float
    detrend: bool


def prepare(pairs: list[Pair]) -> list[FinePair]:
    """Pairs for the continuous search; the reference is the lower-rate side (at most :data:`FINE_REF_HZ`)."""
    out = []
    for p in pairs:
        ref_is_primary = p.primary.rate_hz <= p.other.rate_hz
        ref, other = (p.primary, p.other) if ref_is_primary else (p.other, p.primary)
        t, v = ref.samples(FINE_REF_HZ)
        out.append(FinePair(p.name, ref_is_primary, t, v, other, min(p.cutoff_hz, 0.5 * ref.rate_hz), p.detrend))
    return out


def pair_rho(fp: FinePair, offset_s: float, drift: float, window: Window | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis correlations (m,) of a pair at (offset, drift) within an other-clock window, and the stamps used."""
    t_ref, v_ref = fp.t_ref, fp.v_ref
    if window is not None:
        lo, hi = map_time(np.array(window), offset_s, drift) if fp.ref_is_primary else window
        i0, i1 = np.searchsorted(t_ref, [lo, hi])
        t_ref, v_ref = t_ref[i0:i1], v_ref[i0:i1]
    t_other = unmap_time(t_ref, offset_s, drift) if fp.ref_is_primary else t_ref
    v = fp.other.at(t_other if fp.ref_is_primary else map_time(t_ref, offset_s, drift))
    sel = np.all(np.isfinite(v), axis=1)
    if np.count_nonzero(sel) < 10:
        return np.full(v.shape[1], np.nan), t_other[sel]
    a = v_ref[sel] - v_ref[sel].mean(axis=0)
    b = v[sel] - v[sel].mean(axis=0)
    if fp.detrend:
        u = t_other[sel] - t_other[sel].mean()
        u = (u / np.sqrt(np.sum(u * u)))[:, None]
        a, b = a - u * np.sum(u * a, axis=0), b - u * np.sum(u * b, axis=0)
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, np.sum(a * b, axis=0) / den, np.nan), t_other[sel]


def _objective(fps: list[FinePair], offset_s: float, drift: float, windows: list[Window]) -> float:
    """J = sum_windows sum_pairs B_p sum_axes -log(1 - rho^2), rho clipped to [0, 1).

    Per window, J is the log-likelihood of the residuals per second of data. Pairs compared
    without detrending are evaluated once over the windows' span (weighted by their count).
    """
    j = 0.0
    span = (windows[0][0], windows[-1][1])
    for fp in fps:
        for w in windows if fp.detrend else [span]:
            r, _ = pair_rho(fp, offset_s, drift, w)
            r = np.clip(r[np.isfinite(r)], 0.0, 1.0 - 1e-12)
            j -= fp.bandwidth_hz * float(np.sum(np.log1p(-r * r))) * (1 if fp.detrend else len(windows))
    return j


def maximise(fps: list[FinePair], center_s: float, half_range_s: float, drift: float, windows: list[Window],
             step_s: float = 1e-3) -> tuple[float, float, float]:
    """Offset maximising J within center +- half_range: a grid scan, then bounded Brent.

    Returns (offset s, J, curvature -d2J/do2 at the maximum, 1/s^3).
    """
    f = functools.partial(_objective, fps, drift=drift, windows=windows)
    n = max(2, math.ceil(half_range_s / step_s))
    grid = center_s + np.linspace(-half_range_s, half_range_s, 2 * n + 1)
    vals = np.array([f(o) for o in grid])
    k = int(np.argmax(vals))
    res = minimize_scalar(lambda o: -f(o), method="bounded", options={"xatol": 1e-7},
                          bounds=(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]))
    o = float(res.x) if -res.fun >= vals[k] else float(grid[k])
    jo = f(o)
    h = min(float(grid[1] - grid[0]), 1e-3)
    return o, jo, float((2.0 * jo - f(o - h) - f(o + h)) / h**2)


def _fit_line(c: np.ndarray, o: np.ndarray, sigma: np.ndarray, slope: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Weighted line ``o = p0 + p1 c`` (or a weighted mean, p1 = 0), one pass of outlier rejection (5 sigma).

    Returns (params (2,), covariance (2, 2) from sigma, used mask, chi^2 per degree of freedom).
    """
    npar = 2 if slope else 1
    x = np.column_stack([np.ones(len(c)), c])[:, :npar]
    used = np.ones(len(c), dtype=bool)
    for _ in range(2):
        p = np.linalg.lstsq(x[used] / sigma[used, None], o[used] / sigma[used], rcond=None)[0]
        bad = used & (np.abs(o - x @ p) / sigma > 5.0)
        if not bad.any() or used.sum() - bad.sum() < max(npar + 1, math.ceil(0.75 * len(c))):
            break
        used &= ~bad
    cov = np.linalg.inv((x[used] / sigma[used, None] ** 2).T @ x[used])
    chi2 = float(np.sum(((o - x @ p) / sigma)[used] ** 2)) / max(int(used.sum()) - npar, 1)
    if not slope:
        p, cov = np.array([p[0], 0.0]), np.array([[cov[0, 0], 0.0], [0.0, 0.0]])
    return p, cov, used, chi2


def split_windows(span: Window) -> list[Window]:
    """4 to 12 equal windows of about :data:`WINDOW_S` across an other-clock span."""
    k = int(min(12, max(4, round((span[1] - span[0]) / WINDOW_S))))
    edges = np.linspace(span[0], span[1], k + 1)
    return [(float(a), float(b)) for a, b in itertools.pairwise(edges)]


def window_offsets(fps: list[FinePair], offset_s: float, windows: list[Window], slope: bool, drift: float = 0.0,
                   half_range_s: float | None = None) -> tuple[float, float, dict[str, Any]]:
    """Offsets in each window (under a prior ``drift``), and a line (drift) or a mean through them.

    A window's offset deviation is ``1 / sqrt(T_window J'')`` (J is a log-likelihood per second).
    Returns (offset at other-clock t = 0 s, drift, diagnostics).
    """
    s0, s1 = windows[0][0], windows[-1][1]
    if half_range_s is None:
        half_range_s = max(10e-3, MAX_DRIFT_PPM * 1e-6 * 0.5 * (s1 - s0)) if slope else 10e-3
    rows = []
    for w in windows:
        centre = 0.5 * (w[0] + w[1])
        o, j, curv = maximise(fps, offset_s, half_range_s, drift, [w], step_s=max(1e-3, half_range_s / 15))
        if j > 0 and curv > 0:
            # the prior drift's contribution at the window centre belongs to the line, not the intercept
            rows.append((centre, o + drift * centre, 1.0 / math.sqrt((w[1] - w[0]) * curv)))
    info: dict[str, Any] = {"windows": [{"t_s": t, "offset_s": o, "std_ms": 1e3 * sd} for t, o, sd in rows],
                            "drift_estimated": False, "drift_fit_ppm": None, "drift_std_ppm": None,
                            "offset_std_ms": None, "window_chi2": None}
    if len(rows) < 3:
        return offset_s, 0.0, info
    centres, offsets, sds = (np.array(v) for v in zip(*rows))
    mid = 0.5 * (s0 + s1)
    p, cov, used, chi2 = _fit_line(centres - mid, offsets, sds, slope)
    inflate = math.sqrt(max(1.0, chi2))
    for row, u in zip(info["windows"], used):
        row["used"] = bool(u)
    info.update(drift_estimated=slope, window_chi2=chi2, offset_std_ms=1e3 * inflate * math.sqrt(cov[0, 0]))
    if slope:
        info.update(drift_fit_ppm=1e6 * float(p[1]), drift_std_ppm=1e6 * inflate * math.sqrt(cov[1, 1]))
    return (float(p[0] - p[1] * mid) if slope else offset_s), float(p[1]), info
