"""Command-guided search and tracking of rotor fundamentals in a line spectrum
(:mod:`qlog.signal.rotor_spectrum`): the power-law map search, its off-grid refinement, the
group-track dynamic programme and the per-motor gains.
"""

from __future__ import annotations

import numpy as np

from qlog.signal.rotor_spectrum import LineSpectrum, comb_score

__all__ = ["GAMMAS", "refine_motor_gains", "refine_power_map", "search_power_map", "track_group_scale"]

GAMMAS = np.arange(0.0, 1.51, 0.05)
"""Exponents of the command -> frequency power law searched (0: a fixed line; 0.5: thrust-linear commands)."""


def search_power_map(spec: LineSpectrum, rows: np.ndarray, command: np.ndarray, scale: np.ndarray,
                     f_range_hz: tuple[float, float], harmonics: tuple[int, ...],
                     gammas: np.ndarray = GAMMAS, rel_step: float = 0.01) -> dict[str, np.ndarray | float]:
    """Grid search of f_i(t) = f_ref (c_i(t) / c_ref)^gamma scale(t) maximising the comb score.

    On a log-spaced grid of f_ref every (frame, motor) is a shift by gamma ln(c / c_ref) + ln scale,
    so each gamma costs one gather of the precomputed comb scores.

    Parameters
    ----------
    rows : (R,) frames used
    command : (R, M) frame-averaged commands (NaN: motor not spinning)
    scale : (R,) voltage factor V / V_ref (ones without voltage)
    f_range_hz : search range of f_ref, Hz
    harmonics : harmonics of the comb

    Returns
    -------
    dict: f_grid (G,), gammas (Γ,), J (Γ, G) mean comb score per spinning (frame, motor), J_comb
    (Γ, G) the same without the sub-harmonic penalty, c_ref, best (f_ref, gamma, J_best)
    """
    lo, hi = f_range_hz
    grid = np.exp(np.arange(np.log(lo), np.log(hi) + 1e-12, np.log1p(rel_step)))
    h = comb_score(spec, rows[:, None], grid[None, :], harmonics)  # (R, G)
    h0 = comb_score(spec, rows[:, None], grid[None, :], harmonics, subharmonic_weight=0.0)
    c = np.asarray(command, dtype=float)
    spinning = np.isfinite(c) & (c > 0)
    c_ref = float(np.median(c[spinning]))
    lc = np.log(np.where(spinning, c, c_ref) / c_ref)
    ls = np.log(scale)[:, None]
    step = np.log1p(rel_step)
    j = np.arange(grid.size, dtype=float)
    r_idx = np.arange(rows.size)[:, None, None]
    n = max(int(spinning.sum()), 1)
    out = np.zeros((gammas.size, grid.size))
    out0 = np.zeros_like(out)
    for gi, gam in enumerate(gammas):
        pos = j[None, None, :] + ((gam * lc + ls) / step)[:, :, None]  # (R, M, G)
        i0 = np.floor(pos).astype(int)
        ok = (i0 >= 0) & (i0 < grid.size - 1) & spinning[:, :, None]
        i0 = np.clip(i0, 0, grid.size - 2)
        w = pos - i0
        for table, acc in ((h, out), (h0, out0)):
            v = table[r_idx, i0] * (1.0 - w) + table[r_idx, i0 + 1] * w
            acc[gi] = np.where(ok, v, 0.0).sum(axis=(0, 1)) / n
    g_best, f_best = np.unravel_index(int(np.argmax(out)), out.shape)
    return {"f_grid": grid, "gammas": gammas, "J": out, "J_comb": out0, "c_ref": c_ref,
            "f_ref": float(grid[f_best]), "gamma": float(gammas[g_best]), "J_best": float(out[g_best, f_best])}


def track_group_scale(spec: LineSpectrum, f_pred_hz: np.ndarray, harmonics: tuple[int, ...],
                      delta: float = 0.1, rel_step: float = 0.0025, jump_db_per_pct: float = 0.5,
                      prior_db_per_pct: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """One common factor rho(t) on every motor's predicted fundamental, by dynamic programming.

    Frame score: the mean line level (uncapped dB, not prominence: its peak is smooth enough to
    locate) at the harmonics of rho f_i(t), averaged over the spinning motors; a change of rho
    between frames costs ``jump_db_per_pct`` per percent, and |rho - 1| a small prior cost.

    Parameters
    ----------
    f_pred_hz : (T, M) predicted fundamentals (NaN: not spinning)
    delta : rho in [1 - delta, 1 + delta]

    Returns
    -------
    rho : (T,) the track
    score : (T,) its frame score, dB (mean over spinning motors)
    """
    rho = np.arange(1.0 - delta, 1.0 + delta + 1e-12, rel_step)
    t_n = f_pred_hz.shape[0]
    rows = np.arange(t_n)[:, None, None]
    f = f_pred_hz[:, None, :] * rho[None, :, None]  # (T, R, M)
    s = comb_score(spec, rows, f, harmonics, cap_db=None, subharmonic_weight=0.0, prominence=False)
    spin = np.isfinite(f_pred_hz)
    q = np.where(spin[:, None, :], s, 0.0).sum(-1) / np.maximum(spin.sum(-1), 1)[:, None]  # (T, R)
    pct = 100.0 * rel_step
    cost_jump = jump_db_per_pct * pct * np.abs(np.arange(rho.size)[:, None] - np.arange(rho.size)[None, :])
    gain = q - prior_db_per_pct * 100.0 * np.abs(rho - 1.0)[None, :]
    acc = gain[0].copy()
    back = np.zeros((t_n, rho.size), dtype=int)
    for t in range(1, t_n):
        tot = acc[:, None] - cost_jump  # previous state x current state
        back[t] = np.argmax(tot, axis=0)
        acc = tot[back[t], np.arange(rho.size)] + gain[t]
    path = np.zeros(t_n, dtype=int)
    path[-1] = int(np.argmax(acc))
    for t in range(t_n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return rho[path], q[np.arange(t_n), path]


def refine_motor_gains(spec: LineSpectrum, f_hz: np.ndarray, harmonics: tuple[int, ...], span: float = 0.08,
                       rel_step: float = 0.0025, prior_db_per_pct: float = 0.02) -> np.ndarray:
    """Per-motor constant factor kappa_i on a track, each maximising its own comb over the flight.

    Motors of one craft differ (propeller, bearing, CW vs CCW pair under yaw trim) by more than
    their commands say; a constant factor per motor, found from the whole flight, follows the
    motor's own line wherever its command wiggles apart from the others'.

    Parameters
    ----------
    f_hz : (T, M) tracked fundamentals (NaN: stopped)
    span : kappa in [1 - span, 1 + span]

    Returns
    -------
    kappa : (M,), geometric mean 1 (the common level stays with the map)
    """
    kappa = np.arange(1.0 - span, 1.0 + span + 1e-12, rel_step)
    rows = np.arange(f_hz.shape[0])[:, None]
    out = np.ones(f_hz.shape[1])
    for i in range(f_hz.shape[1]):
        on = np.isfinite(f_hz[:, i])
        if not on.any():
            continue
        s = comb_score(spec, rows[on], f_hz[on, i][:, None] * kappa[None, :], harmonics, subharmonic_weight=0.0)
        gain = s.mean(axis=0) - prior_db_per_pct * 100.0 * np.abs(kappa - 1.0)
        out[i] = kappa[int(np.argmax(gain))]
    return out / np.exp(np.mean(np.log(out)))


def refine_power_map(spec: LineSpectrum, rows: np.ndarray, command: np.ndarray, scale: np.ndarray, c_ref: float,
                     f_ref: float, gamma: float, harmonics: tuple[int, ...], rel_span: float = 0.015,
                     rel_step: float = 0.001, gamma_span: float = 0.05) -> tuple[float, float, float]:
    """Local refinement of a :func:`search_power_map` optimum off its grid.

    Prominence scores are sharp, so two candidates are only comparable at their own optima
    (the alias twins of a track, in particular, fall on different grid points).

    Returns
    -------
    (f_ref, gamma, plain comb score without the sub-harmonic penalty, dB)
    """
    c = np.asarray(command, dtype=float)
    spinning = np.isfinite(c) & (c > 0)
    lc = np.log(np.where(spinning, c, c_ref) / c_ref)
    f = f_ref * np.arange(1.0 - rel_span, 1.0 + rel_span + 1e-12, rel_step)
    best = (f_ref, gamma, -np.inf)
    for g in np.arange(max(gamma - gamma_span, 0.0), gamma + gamma_span + 1e-9, 0.01):
        shape = np.exp(g * lc) * scale[:, None]
        s = comb_score(spec, rows[:, None, None], shape[:, :, None] * f, harmonics, subharmonic_weight=0.0)
        v = np.where(spinning[:, :, None], s, 0.0).sum(axis=(0, 1)) / max(int(spinning.sum()), 1)
        j = int(np.argmax(v))
        if v[j] > best[2]:
            best = (float(f[j]), float(g), float(v[j]))
    return best
