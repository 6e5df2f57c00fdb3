"""Choose the notch Q and the number of harmonics under a phase-lag budget (``qlog notch --optimize``).

On a representative window (the ``window_s`` block of the flight with the most raw variance)
every grid point runs the dynamic cascade with the numba kernel; the residual noise is the mean
over axes of Var[filtered] / Var[raw], and the latency price is the phase lag the cascade adds at
``budget_freq_hz`` with every motor at its median RPM.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from qlog.signal.notch import bank_metrics, design_notch
from qlog.signal.notch_bands import notch_centres
from qlog.signal.notch_kernel import notch_cascade

__all__ = ["Q_GRID", "GridPoint", "NotchOptimization", "optimize_notch"]

Q_GRID = (2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0)


@dataclass(frozen=True)
class GridPoint:
    """One (Q, harmonics) of the search: residual variance ratio (and in dB) and phase lag at the budget
    frequency, degrees."""

    q: float
    harmonics: int
    residual_ratio: float
    residual_db: float
    phase_lag_deg: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class NotchOptimization:
    """Result of :func:`optimize_notch`; :meth:`to_dict` is ``report["optimize"]``."""

    grid: tuple[GridPoint, ...]
    choice: GridPoint | None
    phase_budget_deg: float
    budget_freq_hz: float
    window_s: float
    q_grid: tuple[float, ...]
    harmonics_grid: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"grid": [g.to_dict() for g in self.grid],
                "choice": None if self.choice is None else self.choice.to_dict(),
                "budget": {"phase_lag_deg": self.phase_budget_deg, "at_hz": self.budget_freq_hz},
                "window_s": self.window_s, "q_grid": list(self.q_grid), "harmonics_grid": list(self.harmonics_grid)}


def _representative(x: np.ndarray, n: int) -> slice:
    if len(x) <= n:
        return slice(0, len(x))
    norm = np.var(x, axis=0) + 1e-300
    hop = max(n // 2, 1)
    starts = range(0, len(x) - n + 1, hop)
    best = max(starts, key=lambda s: float(np.sum(np.var(x[s:s + n], axis=0) / norm)))
    return slice(best, best + n)


def optimize_notch(
    x: np.ndarray,
    line_hz: np.ndarray,
    median_rpm: np.ndarray,
    fs_hz: float,
    formula: str = "px4",
    phase_budget_deg: float = 30.0,
    budget_freq_hz: float = 30.0,
    q_grid: Sequence[float] = Q_GRID,
    max_harmonics: int | None = None,
    window_s: float = 8.0,
    settle_s: float = 0.2,
    fold_aliased: bool = True,
    fold_min_hz: float = 0.0,
) -> NotchOptimization:
    """Grid search over Q x harmonics; returns the trade-off curve and the choice.

    Parameters
    ----------
    x : (N, C) samples (offset removed), at ``fs_hz``.
    line_hz : (N, M*H) line frequencies, motor-major (from ``rpm_to_notch_freqs``).
    median_rpm : (M,) median RPM per motor (for the phase-lag design).
    max_harmonics : largest harmonic count tried (default H).

    Returns
    -------
    NotchOptimization: ``grid`` (every point), ``choice`` (the grid point with the least residual whose
    |phase| is within budget, or None), the budget and the analysed ``window_s``.
    """
    n_mot = len(median_rpm)
    h_all = line_hz.shape[1] // n_mot
    h_max = h_all if max_harmonics is None else min(max_harmonics, h_all)
    win = _representative(x, int(window_s * fs_hz))
    xw, lw = x[win], line_hz[win]
    keep = slice(min(int(settle_s * fs_hz), len(xw) // 4), None)
    var_raw = np.var(xw[keep], axis=0) + 1e-300
    grid: list[GridPoint] = []
    for h in range(1, h_max + 1):
        cols = [m * h_all + k for m in range(n_mot) for k in range(h)]
        f0 = notch_centres(lw[:, cols], fs_hz, fold_aliased, fold_min_hz)
        f_med = (np.asarray(median_rpm)[:, None] / 60.0 * np.arange(1, h + 1)).ravel()
        f_med = notch_centres(f_med, fs_hz, fold_aliased, fold_min_hz)
        f_med = f_med[(f_med > 0) & (f_med < fs_hz / 2)]
        for q in q_grid:
            y = notch_cascade(xw, f0, fs_hz, q, formula)
            ratio = float(np.mean(np.var(y[keep], axis=0) / var_raw))
            sos = design_notch(f_med, fs_hz, q, form=formula) if len(f_med) else np.zeros((0, 6))
            lag = bank_metrics(sos, fs_hz, [budget_freq_hz])["phase_lag_deg"][f"{budget_freq_hz:g}"]
            grid.append(GridPoint(q=float(q), harmonics=h, residual_ratio=ratio,
                                  residual_db=float(10 * np.log10(max(ratio, 1e-300))), phase_lag_deg=float(lag)))
    # a notch below the budget frequency leads rather than lags there: the budget bounds |phase|
    ok = [g for g in grid if abs(g.phase_lag_deg) <= phase_budget_deg]
    choice = min(ok, key=lambda g: g.residual_ratio) if ok else None
    return NotchOptimization(grid=tuple(grid), choice=choice, phase_budget_deg=phase_budget_deg,
                             budget_freq_hz=budget_freq_hz, window_s=float((win.stop - win.start) / fs_hz),
                             q_grid=tuple(float(q) for q in q_grid), harmonics_grid=tuple(range(1, h_max + 1)))
