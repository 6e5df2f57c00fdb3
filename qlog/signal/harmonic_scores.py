"""Noise carried by each rotor-harmonic line: per-frame scores and their summary over the flight.

Definitions (see :mod:`qlog.signal.harmonics` for the band and the background):

- ``snr_db``: 10 log10(mean PSD in the band / background), per frame; the summary is the
  median over the frames in which the rotor spins. White noise alone scores about 0 dB.
- ``power``: (mean PSD in the band - background) x band width, unit^2: the line's own
  power (a sinusoid of amplitude A gives A^2 / 2).
- A motor group is harmonic k of every spinning motor, scored on the union of their bands.
  Motors running at nearly the same speed put their lines on top of each other; a
  motor's own score is only reported when its band is clear of every other line in most
  frames, otherwise it is attributed to the group and says which motors share it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.signal.harmonics import MIN_BACKGROUND_BINS, NEIGHBOURHOOD_HZ, HarmonicLines

THRESHOLD_DB = 6.0
"""A line carries noise when its median band-to-background ratio reaches this."""
MIN_FRACTION = 0.5
"""Share of the scored frames a condition (overlap, aliasing, separability) must hold in."""
_CHUNK = 256


@dataclass(frozen=True)
class LineScores:
    """Per-frame scores of every line of one spectrogram axis.

    Attributes
    ----------
    snr_db : (T, M, K) dB; NaN where the rotor does not spin or no background was found
    power : (T, M, K) background-subtracted band power, unit^2
    background : (T, M, K) local background PSD, unit^2/Hz
    band_hz : (T, M, K) width of the scored band, Hz
    group_snr_db, group_power, group_band_hz : (T, K) the same for each motor group
    overlap : (T, M*K, M*K) bool, line a's band meets line b's (index m * K + k - 1)
    floor_psd : (T,) median PSD outside all lines (bias-corrected), unit^2/Hz
    """

    snr_db: np.ndarray
    power: np.ndarray
    background: np.ndarray
    band_hz: np.ndarray
    group_snr_db: np.ndarray
    group_power: np.ndarray
    group_band_hz: np.ndarray
    overlap: np.ndarray
    floor_psd: np.ndarray


def _paint(lo: np.ndarray, hi: np.ndarray, n_bins: int) -> np.ndarray:
    """Boolean (T, n_bins) union of bin intervals [lo, hi] given as (T, L) int arrays (hi < lo: empty)."""
    t, n_l = lo.shape
    acc = np.zeros((t, n_bins + 1), np.int32)
    ok = hi >= lo
    rows = np.repeat(np.arange(t)[:, None], n_l, axis=1)
    np.add.at(acc, (rows[ok], np.clip(lo[ok], 0, n_bins)), 1)
    np.add.at(acc, (rows[ok], np.clip(hi[ok] + 1, 0, n_bins)), -1)
    return np.cumsum(acc, axis=1)[:, :n_bins] > 0


def _bin_range(f: np.ndarray, half: np.ndarray, df: float) -> tuple[np.ndarray, np.ndarray]:
    return np.ceil((f - half) / df - 1e-9).astype(int), np.floor((f + half) / df + 1e-9).astype(int)


def score_lines(psd: np.ndarray, f_hz: np.ndarray, lines: HarmonicLines) -> LineScores:
    """Score every line of ``lines`` in a spectrogram of one axis.

    Parameters
    ----------
    psd : (T, F) one-sided PSD, unit^2/Hz, at the frames of ``lines``
    f_hz : (F,) uniformly spaced bin frequencies from 0
    lines : predicted lines, (T, M, K)
    """
    psd = np.asarray(psd, dtype=float)
    t_n = lines.f_hz.shape[0]
    if psd.shape != (t_n, f_hz.size):
        raise ValueError(f"psd must be (T, F) = ({t_n}, {f_hz.size}), got {psd.shape}")
    parts = [_score_chunk(psd[s], f_hz, lines, s) for s in
             (slice(a, min(a + _CHUNK, t_n)) for a in range(0, max(t_n, 1), _CHUNK))]
    return LineScores(*(np.concatenate([p[i] for p in parts]) for i in range(9)))


def _score_chunk(psd: np.ndarray, f_hz: np.ndarray, lines: HarmonicLines, sel: slice) -> tuple:
    df = float(f_hz[1] - f_hz[0])
    n_f = f_hz.size
    f = lines.f_hz[sel]
    t_n, m_n, k_n = f.shape
    half = lines.half_width_hz[sel]
    act = np.broadcast_to(lines.spinning[sel][:, :, None], f.shape)
    fl, hl, al = f.reshape(t_n, -1), half.reshape(t_n, -1), act.reshape(t_n, -1)
    lo, hi = _bin_range(fl, hl, df)
    hi = np.where(al, hi, lo - 1)
    outside = ~_paint(lo, hi, n_f)
    outside[:, : min(2, n_f)] = False  # DC and the first bin hold the flight's own motion

    floor = _nanmedian(np.where(outside, psd, np.nan), axis=1) / math.log(2)

    reach = max(NEIGHBOURHOOD_HZ, 10.0 * df)
    nb = math.ceil((np.max(hl, initial=0.0) + reach) / df) + 1
    offs = np.arange(-nb, nb + 1)
    idx = np.rint(fl / df).astype(int)[..., None] + offs  # (T, L, W)
    valid = (idx >= 0) & (idx < n_f)
    idx = np.clip(idx, 0, n_f - 1)
    rows = np.arange(t_n)[:, None, None]
    vals = psd[rows, idx]
    dist = np.abs(f_hz[idx] - fl[..., None])
    in_band = valid & (dist <= hl[..., None] + 1e-9)
    n_band = in_band.sum(-1)
    band_mean = np.where(in_band, vals, 0.0).sum(-1) / np.maximum(n_band, 1)
    near = valid & outside[rows, idx] & (dist <= hl[..., None] + reach)
    enough = near.sum(-1) >= MIN_BACKGROUND_BINS
    bg = _nanmedian(np.where(near, vals, np.nan), axis=-1) / math.log(2)
    ok = al & enough & (n_band > 0) & (bg > 0)
    with np.errstate(all="ignore"):
        snr = np.where(ok, 10.0 * np.log10(band_mean / bg), np.nan)
    power = np.where(ok, (band_mean - bg) * n_band * df, np.nan)
    bgl = np.where(ok, bg, np.nan)
    band = np.where(ok, n_band * df, np.nan)

    g_snr = np.full((t_n, k_n), np.nan)
    g_pow, g_band = g_snr.copy(), g_snr.copy()
    bg3 = bgl.reshape(t_n, m_n, k_n)
    glo, ghi = _bin_range(f, half, df)
    ghi = np.where(act, ghi, glo - 1)
    for k in range(k_n):
        mask = _paint(glo[:, :, k], ghi[:, :, k], n_f)
        n_g = mask.sum(1)
        with np.errstate(all="ignore"):
            gbg = _nanmedian(bg3[:, :, k], axis=1)
            gmean = (psd * mask).sum(1) / np.maximum(n_g, 1)
            good = (n_g > 0) & np.isfinite(gbg)
            g_snr[:, k] = np.where(good, 10.0 * np.log10(gmean / gbg), np.nan)
        g_pow[:, k] = np.where(good, (gmean - gbg) * n_g * df, np.nan)
        g_band[:, k] = np.where(good, n_g * df, np.nan)

    gap = np.abs(fl[:, :, None] - fl[:, None, :])
    overlap = (gap < hl[:, :, None] + hl[:, None, :]) & al[:, :, None] & al[:, None, :]
    overlap &= ~np.eye(fl.shape[1], dtype=bool)
    shape = (t_n, m_n, k_n)
    return (snr.reshape(shape), power.reshape(shape), bgl.reshape(shape), band.reshape(shape),
            g_snr, g_pow, g_band, overlap, floor)


def _nanmedian(a: np.ndarray, axis: int) -> np.ndarray:
    """np.nanmedian, quiet about all-NaN slices (they give NaN: nothing to score)."""
    if a.shape[axis] == 0 or a.size == 0:
        return np.full(np.delete(a.shape, axis), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=axis)


def _median(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


def _round(x: float | None, nd: int = 2) -> float | None:
    return None if x is None else round(x, nd)


def summarize_lines(scores: LineScores, lines: HarmonicLines, threshold_db: float = THRESHOLD_DB,
                    motor_labels: list[Any] | None = None) -> dict[str, list[dict[str, Any]]]:
    """Median over frames of every line and motor group; JSON-able rows.

    Returns
    -------
    dict with
      ``harmonics``: per motor and harmonic {motor, harmonic, f_hz_median, f_true_hz_median, aliased,
      snr_db, power, band_hz, carries_noise, attribution ("motor" | "group" | "none"), shared_with,
      overlaps_harmonics, frames};
      ``groups``: per harmonic {harmonic, motors, f_hz_median, f_hz_range, aliased, snr_db, power, band_hz,
      carries_noise, overlaps_harmonics, frames};
      ``noise_carrying``: per harmonic that carries noise, strongest first {harmonic, f_hz_median, aliased,
      snr_db, motors, attribution, overlaps_harmonics}: the motors whose rows carry it (scored on
      their own when separable, else as the group).
    """
    _, m_n, k_n = lines.f_hz.shape
    labels = motor_labels or list(range(1, m_n + 1))
    act = lines.spinning
    spin_any = np.asarray(act.any(1))
    groups: list[dict[str, Any]] = []
    for k in range(k_n):
        scored = np.isfinite(scores.group_snr_db[:, k])
        fk = np.where(act, lines.f_hz[:, :, k], np.nan)[spin_any]
        ft = np.where(act, lines.f_true_hz[:, :, k], np.nan)[spin_any]
        snr = _median(scores.group_snr_db[scored, k])
        crossing = sorted({int(lines.harmonics[b % k_n]) for a in range(k, m_n * k_n, k_n)
                           for b in range(m_n * k_n) if b % k_n != k
                           and _share(scores.overlap[:, a, b], spin_any) >= MIN_FRACTION})
        groups.append({
            "harmonic": int(lines.harmonics[k]), "motors": [labels[m] for m in range(m_n) if act[:, m].any()],
            "f_hz_median": _round(_median(fk)), "f_true_hz_median": _round(_median(ft)),
            "f_hz_range": [_round(float(np.nanmin(fk))), _round(float(np.nanmax(fk)))]
            if np.isfinite(fk).any() else None,
            "aliased": _share(np.asarray(lines.aliased[:, :, k].any(1)), spin_any) >= MIN_FRACTION,
            "snr_db": _round(snr), "power": _sig(_median(scores.group_power[scored, k])),
            "band_hz": _round(_median(scores.group_band_hz[scored, k])),
            "carries_noise": None if snr is None else bool(snr >= threshold_db),
            "overlaps_harmonics": crossing, "frames": int(scored.sum()),
        })
    rows: list[dict[str, Any]] = []
    for m in range(m_n):
        spin = act[:, m]
        for k in range(k_n):
            a = m * k_n + k
            scored = np.isfinite(scores.snr_db[:, m, k])
            clean = scored & ~scores.overlap[:, a, :].any(1)
            g = groups[k]
            if not scored.any():
                attribution, snr, power, band = "none", None, None, None
            elif clean.sum() >= MIN_FRACTION * scored.sum():
                attribution = "motor"
                snr, power = _median(scores.snr_db[clean, m, k]), _median(scores.power[clean, m, k])
                band = _round(_median(scores.band_hz[clean, m, k]))
            else:
                attribution, snr, power, band = "group", g["snr_db"], g["power"], g["band_hz"]
            rows.append({
                "motor": labels[m], "harmonic": int(lines.harmonics[k]),
                "f_hz_median": _round(_median(lines.f_hz[spin, m, k])),
                "f_true_hz_median": _round(_median(lines.f_true_hz[spin, m, k])),
                "aliased": _share(lines.aliased[:, m, k], spin) >= MIN_FRACTION,
                "snr_db": _round(snr), "power": _sig(power),
                "band_hz": band,
                "carries_noise": None if snr is None else bool(snr >= threshold_db),
                "attribution": attribution,
                "shared_with": [labels[o] for o in range(m_n) if o != m
                                and _share(scores.overlap[:, a, o * k_n + k], spin) >= MIN_FRACTION],
                "overlaps_harmonics": [h for h in g["overlaps_harmonics"]
                                       if _crosses(scores.overlap[:, a], k, h, lines, spin)],
                "frames": int(scored.sum()),
            })
    carrying = [c for g in groups if (c := _carrier(g, [r for r in rows if r["harmonic"] == g["harmonic"]]))]
    return {"harmonics": rows, "groups": groups,
            "noise_carrying": sorted(carrying, key=lambda c: -c["snr_db"])}


def _carrier(group: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The harmonic's entry in ``noise_carrying``: motors whose rows carry noise, or the whole group."""
    hits = [r for r in rows if r["carries_noise"]]
    if not hits and not group["carries_noise"]:
        return None
    by_motor = hits and all(r["attribution"] == "motor" for r in hits)
    if by_motor:
        f = float(np.median([r["f_hz_median"] for r in hits]))
        snr = max(r["snr_db"] for r in hits)
    else:
        f, snr = group["f_hz_median"], group["snr_db"]
    return {"harmonic": group["harmonic"], "f_hz_median": _round(f),
            "aliased": any(r["aliased"] for r in hits) if by_motor else group["aliased"], "snr_db": snr,
            "motors": [r["motor"] for r in hits] if hits else group["motors"],
            "attribution": "motor" if by_motor else "group",
            "overlaps_harmonics": group["overlaps_harmonics"]}


def _share(flag: np.ndarray, frames: np.ndarray) -> float:
    n = frames.sum()
    return float((flag & frames).sum() / n) if n else 0.0


def _crosses(row: np.ndarray, k: int, harmonic: int, lines: HarmonicLines, frames: np.ndarray) -> bool:
    k_n = lines.f_hz.shape[2]
    cols = [b for b in range(row.shape[1]) if int(lines.harmonics[b % k_n]) == harmonic and b % k_n != k]
    return _share(np.asarray(row[:, cols].any(1)), frames) >= MIN_FRACTION


def _sig(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else float(f"{x:.{digits}g}")
