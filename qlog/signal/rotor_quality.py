"""Evidence behind a rotor-frequency estimate: line detections, the alias and octave checks of
the map search, and the quality report (:func:`qlog.vibration.rotor_estimate.estimate_rotor_frequencies`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from qlog.signal.rotor_spectrum import LineSpectrum, line_db

__all__ = [
    "CONFIRM_DB",
    "FUNDAMENTAL_DB",
    "GRADES",
    "assess_quality",
    "detect_lines",
    "no_estimate",
    "pick_branch",
    "search_margins",
]

FUNDAMENTAL_DB = 6.0
"""The fundamental is detected at this many dB over the background (white noise, 3 axes: p < 1e-3)."""
CONFIRM_DB = 3.0
"""A confirming harmonic is detected at this level (it only has to back up a detected fundamental)."""
GRADES = ((0.7, "good"), (0.4, "fair"), (0.1, "poor"))
"""Confirmed-frame fractions from which each quality label applies; below the last: "none"."""
RESONANCE_SPAN = 0.1
"""Command span (2nd-98th percentile) over which a best track with gamma < 0.1 is a resonance."""


def detect_lines(spec: LineSpectrum, f_hz: np.ndarray, harmonics: tuple[int, ...],
                 fundamental_db: float = FUNDAMENTAL_DB,
                 confirm_db: float = CONFIRM_DB) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line levels at the harmonics of fundamentals ``f_hz`` (T, M), folded at the log rate.

    Returns
    -------
    motor_db : (T, M, K) level at each motor's k-th line, dB over background (NaN: unusable)
    group_db : (T, K) the best motor's level per harmonic
    confirmed : (T,) fundamental >= ``fundamental_db`` and every usable confirming harmonic
        >= ``confirm_db`` (a harmonic folding into the unusable band neither confirms nor denies)
    """
    rows = np.arange(f_hz.shape[0])[:, None]
    m = np.stack([line_db(spec, rows, k * f_hz) for k in harmonics], axis=-1)
    usable = np.isfinite(m).any(axis=1)
    g = np.where(usable, np.max(np.where(np.isfinite(m), m, -np.inf), axis=1), np.nan)
    levels = np.array([fundamental_db] + [confirm_db] * (len(harmonics) - 1))
    det = usable & (np.nan_to_num(g, nan=-np.inf) >= levels)
    confirmed = det[:, 0] & np.all(det[:, 1:] | ~usable[:, 1:], axis=1)
    return m, g, confirmed


def pick_branch(s: dict[str, Any], fs_hz: float,
                refine: Callable[[float, float], tuple[float, float, float]]) -> tuple[float, float, dict[str, Any]]:
    """Best (f_ref, gamma) of a map search below and above Nyquist; the aliased one only when
    clearly better.

    Each side's best is chosen by the penalised score (octave-safe), refined off the grid by
    ``refine(f_ref, gamma) -> (f_ref, gamma, plain comb score)``, and the two are compared on the
    plain comb score, under which a track and its alias twin fs - f score the same, so only
    their agreement with the direction of the commands (gamma >= 0) separates them.
    """
    grid, J, gammas = s["f_grid"], s["J"], s["gammas"]
    picks = {}
    for name, side in (("low", grid < 0.5 * fs_hz), ("high", grid >= 0.5 * fs_hz)):
        if side.any():
            sub = np.where(side[None, :], J, -np.inf)
            gi, fi = np.unravel_index(int(np.argmax(sub)), sub.shape)
            picks[name] = refine(float(grid[fi]), float(gammas[gi]))
    low, high = picks.get("low"), picks.get("high")
    if low is None or high is None:
        only = low if low is not None else high
        if only is None:
            raise ValueError("the map search has no frequency grid")
        f_ref, gamma, _ = only
        return f_ref, gamma, {"alias_margin_db": None, "alias_ambiguous": False, "other_branch": None}
    margin = max(0.02 * max(low[2], high[2], 0.0), 0.05)
    chosen, other = (high, low) if high[2] > low[2] + margin else (low, high)
    return chosen[0], chosen[1], {
        "alias_margin_db": round(chosen[2] - other[2], 3), "alias_ambiguous": bool(abs(high[2] - low[2]) <= margin),
        "other_branch": {"f_ref_hz": round(other[0], 2), "gamma": round(other[1], 3)}}


def search_margins(s: dict[str, Any], f_ref: float, gamma: float) -> dict[str, Any]:
    """Score of the chosen map, of the best fixed line (gamma 0) and the margin over f_ref / 2 and 2 f_ref."""
    grid, J, gammas = s["f_grid"], s["J"], s["gammas"]
    best = float(J[int(np.argmin(np.abs(gammas - gamma))), int(np.argmin(np.abs(grid - f_ref)))])
    near = [float(J[:, np.abs(grid / (r * f_ref) - 1.0) < 0.03].max(initial=-np.inf)) for r in (0.5, 2.0)]
    others = [v for v in near if np.isfinite(v)]
    return {"score_db": round(best, 3), "fixed_line_score_db": round(float(J[0].max()), 3),
            "octave_margin_db": round(best - max(others), 3) if others else None}


def assess_quality(spec: LineSpectrum, rotor_hz: np.ndarray, spinning: np.ndarray,
                   det: tuple[np.ndarray, np.ndarray, np.ndarray], harmonics: tuple[int, ...],
                   search: dict[str, Any], map_residual_rel: float | None, command: np.ndarray,
                   confirm_db: float = CONFIRM_DB, fundamental_db: float = FUNDAMENTAL_DB) -> dict[str, Any]:
    """The quality report of an estimate (keys listed in ``estimate_rotor_frequencies``)."""
    m, g, conf = det
    spin = spinning.any(1)
    n = int(spin.sum())
    frac = float(conf[spin].mean()) if n else 0.0
    hop = float(np.median(np.diff(spec.t_s))) if spec.t_s.size > 1 else 0.0
    nb = np.zeros_like(conf)
    nb[1:] |= conf[:-1]
    nb[:-1] |= conf[1:]
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], conf.astype(int), [0]]))))[::2]
    levels = np.array([fundamental_db] + [confirm_db] * (len(harmonics) - 1))
    per_motor = []
    for i in range(rotor_hz.shape[1]):
        on = spinning[:, i]
        mi = m[:, i]
        ok_i = np.isfinite(mi[:, 0]) & np.all((np.nan_to_num(mi, nan=np.inf) >= levels), axis=1)
        others = np.delete(rotor_hz, i, axis=1)
        with np.errstate(invalid="ignore"):
            gap = np.nanmin(np.abs(others - rotor_hz[:, i:i + 1]), axis=1, initial=np.inf)
        per_motor.append({"motor": i + 1, "confirmed_fraction": _r(ok_i[on].mean() if on.any() else 0.0),
                          "snr_db_median": _median(mi[on, 0]),
                          "separable_fraction": _r(np.mean(gap[on] >= 2.0 * spec.df_hz) if on.any() else 0.0)})
    detected = {str(k): _r(np.mean(np.nan_to_num(g[spin, j], nan=-np.inf) >= levels[j])) if n else None
                for j, k in enumerate(harmonics)}
    q: dict[str, Any] = {
        "confirmed_fraction": _r(frac), "harmonic_detected_fraction": detected,
        "snr_db_median": _median(g[spin, 0]), "snr_db_mean": _mean(g[spin, 0]), "continuity": _r(np.mean(nb[conf]) if conf.any() else 0.0),
        "longest_confirmed_s": _r(float(runs.max()) * hop if runs.size else 0.0),
        "spinning_frames": n, "per_motor": per_motor, "search": search, "map_residual_rel": _r(map_residual_rel),
        "thresholds_db": {"fundamental": fundamental_db, "confirm": confirm_db},
    }
    label = next((lab for lim, lab in GRADES if frac >= lim), "none")
    reasons = []
    span = float(np.subtract(*np.nanpercentile(command, [98, 2]))) if np.isfinite(command).any() else 0.0
    if search and span >= RESONANCE_SPAN and search["gamma"] < 0.1:
        label = "none"
        reasons = [(f"the best harmonic comb (f_ref {search['f_ref_hz']:g} Hz) does not move with the motor "
                    f"commands (command span {span:.2f}): no rotor track, only fixed lines (structural "
                    "resonances or the flight's own motion)")]
    if label == "none" and not reasons:
        reasons.append(f"only {100 * frac:.0f}% of the {n} spinning frames show the fundamental >= "
                       f"{fundamental_db:g} dB and harmonics {list(harmonics[1:])} >= {confirm_db:g} dB over the "
                       "background at the tracked lines")
    if label == "good" and map_residual_rel is not None and map_residual_rel > 0.05:
        label = "fair"
        reasons.append(f"the command map leaves a {100 * map_residual_rel:.1f}% residual")
    if search.get("alias_ambiguous") and label != "none":
        label = "fair" if label == "good" else label
        o = search["other_branch"]
        reasons.append(f"rotors at f and at fs - f fold identically at the {spec.fs_hz:.0f} Hz log rate, and a track "
                       f"on the other side of Nyquist (f_ref {o['f_ref_hz']:g} Hz, gamma {o['gamma']:g}) follows the "
                       "commands nearly as well: the lower branch was taken")
    if label in ("fair", "poor") and not reasons:
        reasons.append(f"{100 * frac:.0f}% of the spinning frames confirmed")
    return {"label": label, "reason": "; ".join(reasons) or None, **q}


def no_estimate(reason: str, harmonics: tuple[int, ...], spinning_frames: int = 0) -> dict[str, Any]:
    """Quality report of an estimate that could not be made (same keys as a real one)."""
    return {"label": "none", "reason": reason, "confirmed_fraction": 0.0,
            "harmonic_detected_fraction": {str(k): None for k in harmonics}, "snr_db_median": None,
            "snr_db_mean": None,
            "continuity": 0.0, "longest_confirmed_s": 0.0, "spinning_frames": spinning_frames, "per_motor": [],
            "search": {}, "map_residual_rel": None,
            "thresholds_db": {"fundamental": FUNDAMENTAL_DB, "confirm": CONFIRM_DB}}


def _mean(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return _r(np.mean(x)) if x.size else None


def _median(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return _r(np.median(x)) if x.size else None


def _r(v: Any, nd: int = 4) -> float | None:
    return None if v is None or not np.isfinite(v) else round(float(v), nd)
