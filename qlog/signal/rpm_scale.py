"""Do the spectral lines sit where the RPM stream says? Harmonic-comb search over a scale factor.

For a candidate factor c the predicted lines c k f_i(t) (folded, k = 1..K, every rotor,
every frame, following the time-varying rotor frequencies f_i) are read off the
whitened spectrogram: dB above a running median over frequency (40 Hz), nearest bin,
clipped to [-3, 20] dB so that one huge line cannot outvote the comb. The comb score
S(c) is the mean over all teeth (a tooth below 3 bins counts 0), minus the median of S
over the grid (what random combs score on this spectrum). The factor is the argmax over
a log grid 0.05..20 (0.25 % steps), refined to 0.02 %, and named as a ratio when it is
one: 1 (correct), 1/n (electrical RPM, n pole pairs), p/q (wrong pole-pair count) or
60 / 2 pi (rad/s taken for RPM). A steady RPM makes some factors tie exactly (their
folded combs coincide); see :func:`_search` for how ties are resolved or reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
from scipy.ndimage import median_filter

from qlog.signal.harmonics import fold_frequency
from qlog.signal.spectrum import to_db

FACTOR_RANGE = (0.05, 20.0)
MIN_SCORE_DB = 3.0
"""Below this comb score no harmonic comb is present: the scale cannot be checked."""
MIN_MARGIN_DB = 1.0
"""The best factor must beat every factor outside +-3 % of it by this much to be trusted."""
MAX_FRAMES = 200
"""Frames with spinning rotors used by the search (evenly subsampled beyond this)."""
TIE_DB = 0.5
"""Factors scoring within this of the best are ties (comb aliases at constant RPM)."""
MAX_TIES = 24
"""At most this many tied plateaus are refined."""
_CLIP_DB = (-3.0, 20.0)
_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class RpmScaleCheck:
    """Result of :func:`check_rpm_scale`.

    Attributes
    ----------
    factor : best scale factor (lines sit at factor x predicted), or None without a comb
    ratio : the simple ratio it matches ("1", "1/7", "6/7", "60/2pi") or None
    score_db : comb score at the factor, dB above what random combs score
    score_at_1_db : comb score at factor 1
    margin_db : best score minus the best score outside +-3 % of the factor and its ties
    equivalent_factors : other factors that score as well (comb aliases at constant RPM)
    verdict : "ok" | "scaled" | "no_lines" | "ambiguous"
    message : one sentence for the user
    factors, scores_db : (C,) the searched grid and its scores
    """

    factor: float | None
    ratio: str | None
    score_db: float
    score_at_1_db: float
    margin_db: float
    equivalent_factors: tuple[float, ...]
    verdict: str
    message: str
    factors: np.ndarray
    scores_db: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"factor": None if self.factor is None else round(self.factor, 4), "ratio": self.ratio,
                "score_db": round(self.score_db, 2), "score_at_1_db": round(self.score_at_1_db, 2),
                "margin_db": round(self.margin_db, 2),
                "equivalent_factors": [round(c, 3) for c in self.equivalent_factors],
                "verdict": self.verdict, "message": self.message}


def whiten(psd: np.ndarray, df_hz: float, width_hz: float = 40.0) -> np.ndarray:
    """dB above a running median over frequency, (..., T, F) -> same shape."""
    db = to_db(psd)
    n = max(15, round(width_hz / df_hz) | 1)
    size = (1,) * (db.ndim - 1) + (n,)
    return db - median_filter(db, size=size, mode="nearest")


def comb_scores(z: np.ndarray, df_hz: float, fs_hz: float, rotor_hz: np.ndarray, factors: np.ndarray,
                harmonics: int = 6) -> np.ndarray:
    """Mean tooth height (dB) of the comb c k rotor_hz for every factor c (nearest bin per tooth).

    Parameters
    ----------
    z : (..., T, F) whitened, clipped spectrogram(s)
    rotor_hz : (T, M) rotor frequencies; NaN or non-positive entries carry no teeth
    factors : (C,)

    Returns
    -------
    (..., C)
    """
    lead, n_f = z.shape[:-2], z.shape[-1]
    n_a = int(np.prod(lead, dtype=int))
    spin = np.isfinite(rotor_hz) & (np.nan_to_num(rotor_hz) > 0)
    t_idx, m_idx = np.nonzero(spin)
    out = np.zeros((factors.size, n_a))
    if t_idx.size == 0:
        return np.moveaxis(out, 0, -1).reshape((*lead, factors.size))
    base = (rotor_hz[t_idx, m_idx][:, None] * np.arange(1, harmonics + 1)).ravel()  # (P,)
    # (T*F, A) with a zero row appended: teeth below 3 bins index it and count 0.
    table = np.concatenate([np.moveaxis(z.reshape(n_a, -1), 0, -1), np.zeros((1, n_a))]).astype(np.float32)
    rows = np.repeat(t_idx, harmonics) * n_f
    step = max(1, 500_000 // base.size)
    for a in range(0, factors.size, step):
        b = np.rint(fold_frequency(factors[a:a + step, None] * base, fs_hz)[0] / df_hz).astype(np.int64)
        idx = np.where(b >= 3, rows + b, table.shape[0] - 1)
        out[a:a + step] = table[idx].sum(axis=1) / base.size  # (c, P, A) -> (c, A)
    return np.moveaxis(out, 0, -1).reshape((*lead, factors.size))


def check_rpm_scale(psd: np.ndarray, df_hz: float, fs_hz: float, rotor_hz: np.ndarray,
                    harmonics: int = 6) -> tuple[list[RpmScaleCheck], RpmScaleCheck]:
    """Find the factor between the RPM-predicted harmonic comb and the lines in the spectrum.

    Parameters
    ----------
    psd : (A, T, F) spectrograms of A axes (or (T, F)), unit^2/Hz
    df_hz, fs_hz : bin spacing and sample rate, Hz
    rotor_hz : (T, M) rotor frequencies from the RPM stream at the frames (NaN: unknown)
    harmonics : teeth per rotor

    Returns
    -------
    per_axis : one check per axis
    combined : the check on the mean of the axes' comb scores
    """
    psd = np.asarray(psd, dtype=float)
    psd = psd[None] if psd.ndim == 2 else psd
    keep = np.flatnonzero(np.any(np.isfinite(rotor_hz) & (np.nan_to_num(rotor_hz) > 0), axis=1))
    if keep.size > MAX_FRAMES:
        keep = keep[np.linspace(0, keep.size - 1, MAX_FRAMES).round().astype(int)]
    z = np.clip(whiten(psd[:, keep], df_hz), *_CLIP_DB)
    rotor = rotor_hz[keep]
    coarse = np.exp(np.arange(math.log(FACTOR_RANGE[0]), math.log(FACTOR_RANGE[1]), math.log(1.0025)))
    s = comb_scores(z, df_hz, fs_hz, rotor, coarse, harmonics)  # (A, C)
    s = np.concatenate([s, s.mean(axis=0, keepdims=True)])
    at1 = comb_scores(z, df_hz, fs_hz, rotor, np.array([1.0]), harmonics)[:, 0]
    at1 = np.append(at1, at1.mean())
    checks = []
    for j in range(s.shape[0]):
        sel = slice(j, j + 1) if j < psd.shape[0] else slice(None)
        checks.append(_search(z[sel], df_hz, fs_hz, rotor, harmonics, coarse, s[j], float(at1[j])))
    return checks[:-1], checks[-1]


def _search(z: np.ndarray, df_hz: float, fs_hz: float, rotor: np.ndarray, harmonics: int, coarse: np.ndarray,
            s: np.ndarray, at1: float) -> RpmScaleCheck:
    """Best factor on the coarse scores s, refined.

    At constant RPM the folded combs of c and of n fs / f -+ c coincide, so such factors tie.
    Among ties (within TIE_DB) the unscaled hypothesis wins if it is one, then the comb
    with the fewest teeth above Nyquist, then the factor closest to 1. A factor that puts
    every tooth above Nyquist explains the lines only through folding; when the chosen
    fundamental is below Nyquist such factors are dropped (reported, not competing).
    """
    base = float(np.median(s))
    s = s - base
    if s.max() < MIN_SCORE_DB:
        return _verdict(float(coarse[np.argmax(s)]), float(s.max()), at1 - base, 0.0, [], [], coarse, s)
    tied = np.flatnonzero(s >= s.max() - TIE_DB)
    runs = np.split(tied, np.flatnonzero(np.diff(tied) > 1) + 1)
    runs = sorted(runs, key=lambda r: -s[r].max())[:MAX_TIES]
    centres = [_refine(z, df_hz, fs_hz, rotor, harmonics, coarse[r[np.argmax(s[r])]], base) for r in runs]
    top = max(c[1] for c in centres)
    centres = [c for c in centres if c[1] >= top - TIE_DB]
    folds = {c[0]: _folded_share(c[0], rotor, harmonics, fs_hz) for c in centres}
    factor, score = min(centres, key=lambda c: (name_ratio(c[0]) != "1", folds[c[0]][0], abs(math.log(c[0]))))
    alike = [c for c, _ in centres if abs(math.log(c / factor)) > math.log(1.03)]
    rival = np.ones(coarse.size, bool)
    if folds[factor][1] < 0.5:
        spin = rotor[np.isfinite(rotor) & (np.nan_to_num(rotor) > 0)]
        all_fold = 0.5 * fs_hz / float(spin.min()) if spin.size else np.inf
        rival = coarse <= all_fold
        dropped = [c for c in alike if c > all_fold]
        alike = [c for c in alike if c <= all_fold]
    else:
        dropped = []
    for c in [factor, *alike]:
        rival &= np.abs(np.log(coarse / c)) > math.log(1.03)
    margin = score - (float(s[rival].max()) if rival.any() else 0.0)
    return _verdict(factor, score, at1 - base, margin, sorted(alike), sorted(dropped), coarse, s)


def _refine(z: np.ndarray, df_hz: float, fs_hz: float, rotor: np.ndarray, harmonics: int, c0: float,
            base: float) -> tuple[float, float]:
    """(factor, score) on a 0.02 % grid within +-0.8 % of c0: the centre of the top plateau."""
    fine = c0 * np.exp(np.arange(-0.008, 0.008, 0.0002))
    sf = comb_scores(z, df_hz, fs_hz, rotor, fine, harmonics).mean(axis=0) - base
    peak = fine[sf >= sf.max() - 0.1]
    return float(np.exp(np.log(peak).mean())), float(sf.max())


def _folded_share(c: float, rotor: np.ndarray, harmonics: int, fs_hz: float) -> tuple[float, float]:
    """(share of all teeth above fs/2, share of fundamentals above fs/2) for factor c."""
    f = rotor[np.isfinite(rotor) & (np.nan_to_num(rotor) > 0)] * c
    if f.size == 0:
        return 0.0, 0.0
    teeth = f[:, None] * np.arange(1, harmonics + 1)
    return float(np.mean(teeth > fs_hz / 2)), float(np.mean(f > fs_hz / 2))


def name_ratio(factor: float, tol: float = 0.015, max_term: int = 24) -> str | None:
    """The simplest ratio within ``tol`` (relative) of factor: "1", "1/7", "6/7", "60/2pi", or None."""
    if abs(factor - 1.0) <= tol:
        return "1"
    if abs(factor / _RAD_S - 1.0) <= 0.005:
        return "60/2pi"
    if abs(factor * _RAD_S - 1.0) <= 0.005:
        return "2pi/60"
    best = None
    for q in range(1, max_term + 1):
        p = round(factor * q)
        if 1 <= p <= max_term and abs(p / q / factor - 1.0) <= tol and math.gcd(p, q) == 1:
            best = Fraction(p, q)
            break
    return None if best is None else str(best)


def _verdict(factor: float, score: float, at1: float, margin: float, alike: list[float], dropped: list[float],
             factors: np.ndarray, scores: np.ndarray) -> RpmScaleCheck:
    ratio = name_ratio(factor)
    pred = f"lines sit at {factor:.3f} x the predicted frequencies"
    eq = tuple(alike + dropped)
    listed = ", ".join(f"{c:.3f}" for c in eq[:6]) + (", ..." if len(eq) > 6 else "")
    also = f"; {listed} x fit as well (their folded combs coincide at this RPM)" if eq else ""
    open_ties = bool(alike)

    def check(verdict: str, message: str) -> RpmScaleCheck:
        return RpmScaleCheck(factor, ratio, score, at1, margin, eq, verdict, message, factors, scores)

    if score < MIN_SCORE_DB:
        return RpmScaleCheck(None, None, score, at1, margin, (), "no_lines",
                             f"no harmonic comb stands out of the background (best score {score:.1f} dB at "
                             f"{factor:.3f} x); the RPM scale cannot be checked", factors, scores)
    if margin < MIN_MARGIN_DB or open_ties:
        why = (f"other factors score almost as well ({margin:.1f} dB margin)" if margin < MIN_MARGIN_DB else
               "the RPM varies too little to tell the folded combs apart")
        return check("ambiguous", f"best guess: {pred}, but {why}; the RPM scale is uncertain{also}")
    if ratio == "1":
        return check("ok", f"the lines sit at the RPM-predicted frequencies (factor {factor:.3f}, "
                     f"{score:.1f} dB comb score, {margin:.1f} dB margin){also}")
    return check("scaled", f"{pred}: {_explain(ratio)}{also}")


def _explain(ratio: str | None) -> str:
    if ratio is None:
        return "no simple ratio; check where the RPM stream comes from"
    if ratio == "60/2pi":
        return "the RPM stream looks like rad/s; convert it with 60 / (2 pi)"
    if ratio == "2pi/60":
        return "the RPM stream looks converted to RPM twice (RPM taken for rad/s)"
    fr = Fraction(ratio)
    p, q = fr.numerator, fr.denominator
    if p == 1:
        return (f"the RPM stream looks like electrical RPM with {q} pole pairs ({2 * q} magnets); "
                f"divide it by {q} (set motor_poles = {2 * q})")
    if q == 1:
        return (f"the RPM stream reads {p} x too low (the pole count used to convert eRPM may be "
                f"{p} x too high)")
    return (f"consistent with a wrong pole-pair count: eRPM converted with {p} pole pairs ({2 * p} magnets) "
            f"while the motor has {q} ({2 * q} magnets)")
