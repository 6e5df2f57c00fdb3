"""Clock alignment of two recorders of one flight, by the motion both observe.

:func:`align_flights` puts another recorder's clock on the primary's in three steps:

0. Observables (:mod:`qlog.sync.observables`): body rate, specific force, thrust and body angle
   from each flight's streams, split at gaps, resampled uniformly and low-passed (zero phase);
   the quantities both observe make pairs.
1. Coarse (:mod:`qlog.sync.coarse`): on a common :data:`COARSE_HZ` grid, the correlation of
   every axis of every pair at every lag leaving ``min_overlap_s`` of overlap, combined over the
   axes; the lobe, the best rival peak and the chance level decide refusals.
2. Fine (:mod:`qlog.sync.fine`): the offset maximising the Gaussian log-likelihood of the
   residuals, summed over windows of about ``WINDOW_S``.
3. Drift: the offset maximised in each window; a line through the window offsets weighted by
   their likelihood curvature gives the drift (kept if significant); windows that disagree
   beyond their expected scatter are refused.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.errors import AlignmentError
from qlog.flight import Flight
from qlog.jsonable import to_jsonable
from qlog.sync import fine
from qlog.sync.coarse import Peak, chance_std, coarse_peak, masked_ncc
from qlog.sync.fine import MAX_DRIFT_PPM
from qlog.sync.observables import LOWPASS_HZ, observables, signal_pairs
from qlog.timebase import map_time

__all__ = ["COARSE_HZ", "DRIFT_MIN_OVERLAP_S", "DRIFT_SIGNIFICANCE", "LOWPASS_HZ", "MAX_DRIFT_PPM",
           "MAX_WINDOW_CHI2", "MIN_MISFIT_RATIO", "MIN_NCC", "MIN_OVERLAP_FRACTION", "MIN_SIGNIFICANCE",
           "Alignment", "AlignmentError", "align_flights", "chance_std", "masked_ncc", "observables",
           "signal_pairs", "summarize_alignment"]

COARSE_HZ = 200.0
"""Rate of the common grid of the full-range correlation, Hz."""
MIN_NCC = 0.5
"""Refuse below this combined correlation at the peak."""
MIN_SIGNIFICANCE = 8.0
"""Refuse when atanh(peak) is below this many chance standard deviations (Bartlett's formula)."""
MIN_MISFIT_RATIO = 2.0
"""Refuse when the best peak outside the main lobe leaves less than this times the peak's
unexplained variance ``1 - ncc``."""
MIN_OVERLAP_FRACTION = 0.5
"""Default least overlap as a fraction of the shorter recording: motion matching over a smaller
overlap is as likely a repeated manoeuvre as the same instant."""
MAX_WINDOW_CHI2 = 25.0
"""Refuse when the window offsets scatter about their line by more than 5 x their expected
deviation (chi^2 per degree of freedom): a repeated manoeuvre matches only in parts."""
DRIFT_MIN_OVERLAP_S = 10.0
"""Drift is estimated (``drift=None``) only with at least this much overlap, s."""
DRIFT_SIGNIFICANCE = 1.0
"""An estimated drift is applied only if it exceeds this many of its standard deviations (beyond one,
the mapping's mean-square error is smaller with it than without)."""


@dataclass(frozen=True)
class Alignment:
    """How another recorder's clock maps onto the primary's: ``t_primary = (1 + drift) t + offset_s``.

    Attributes
    ----------
    method : ``"cross-correlation"``, ``"given"``, ``"clock"`` or ``"none"``
    offset_s : s, at the other flight's ``t_s = 0``
    drift_ppm : clock-rate difference, ppm (``drift = 1e-6 drift_ppm``)
    details : JSON-able diagnostics (signals, overlap, peak sharpness, confidence, windows)
    """

    method: str
    offset_s: float
    drift_ppm: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def drift(self) -> float:
        return 1e-6 * self.drift_ppm

    def map_time(self, t_s: np.ndarray) -> np.ndarray:
        """The other flight's stamps (N,) s on the primary clock."""
        return map_time(t_s, self.offset_s, self.drift)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: ``method``, ``offset_s``, ``drift_ppm`` and the details."""
        return to_jsonable({"method": self.method, "offset_s": self.offset_s, "drift_ppm": self.drift_ppm,
                          **self.details})


def align_flights(primary: Flight, other: Flight, *, lowpass_hz: float = LOWPASS_HZ, coarse_hz: float = COARSE_HZ,
                  min_overlap_s: float | None = None, drift: bool | None = None) -> Alignment:
    """Estimate how ``other``'s clock maps onto ``primary``'s from the motion both recorded.

    Parameters
    ----------
    primary, other : flights of one physical flight from two recorders; their ``meta.t0_ns``
        are never compared (the clocks are unrelated)
    lowpass_hz : zero-phase low-pass of direct observables, Hz (halved per differentiation)
    coarse_hz : rate of the full-range correlation grid, Hz
    min_overlap_s : least overlap a candidate offset must leave, s (default
        ``max(2, MIN_OVERLAP_FRACTION x the shorter recording)``)
    drift : estimate the clock drift (None: when the overlap is at least :data:`DRIFT_MIN_OVERLAP_S`);
        an estimate within :data:`DRIFT_SIGNIFICANCE` standard deviations of 0 is not applied

    Returns
    -------
    Alignment
        ``t_primary = (1 + drift) t_other + offset_s`` and its diagnostics.

    Raises
    ------
    AlignmentError
        No signal observed by both; no candidate overlap of ``min_overlap_s``; a combined peak
        below :data:`MIN_NCC`, within chance (:data:`MIN_SIGNIFICANCE`) or ambiguous
        (:data:`MIN_MISFIT_RATIO`); window offsets that disagree (:data:`MAX_WINDOW_CHI2`).
    """
    if not 0 < lowpass_hz < 0.5 * coarse_hz:
        raise ValueError(f"need 0 < lowpass_hz < coarse_hz / 2, got {lowpass_hz}, {coarse_hz}")
    na, nb = _name(primary, "primary"), _name(other, "other")
    head = f"cannot align {nb} to {na}"
    oa, ob = observables(primary), observables(other)
    pairs = signal_pairs(oa, ob, lowpass_hz)
    if not pairs:
        raise AlignmentError(f"{head}: no signal observed by both ({na} has {', '.join(oa) or 'none'}; {nb} has "
                             f"{', '.join(ob) or 'none'}); needed body rates, specific force or rotor thrust on "
                             f"both sides (IMU, odometry, motors)")
    used = "; ".join(f"{p.name}: {p.primary.label} ~ {p.other.label}" for p in pairs)
    if min_overlap_s is None:
        shorter = min(min(o.span_s[1] - o.span_s[0] for o in (p.primary for p in pairs)),
                      min(o.span_s[1] - o.span_s[0] for o in (p.other for p in pairs)))
        min_overlap_s = max(2.0, MIN_OVERLAP_FRACTION * shorter)
    pk = coarse_peak([p for p in pairs if p.coarse], coarse_hz, min_overlap_s)
    if pk is None:
        raise AlignmentError(f"{head}: no offset leaves {min_overlap_s:.1f} s of overlap in which both sides move "
                             f"[{used}]")
    misfit = _check_peak(pk, f"{head}: ", f" [{used}]")
    fps = fine.prepare(pairs)
    stamps = np.concatenate([fine.pair_rho(fp, pk.offset_s, 0.0)[1] for fp, p in zip(fps, pairs) if p.coarse])
    span = (float(stamps.min()), float(stamps.max()))
    windows = fine.split_windows(span)
    o, d, info = _offset_and_drift(fps, pk, span, windows, coarse_hz, drift, f"{head}: ", f" [{used}]")
    mapped = map_time(np.array(span), o, d)
    details = {
        "reference": na, "source": nb, "primary_t0_ns": int(primary.meta.t0_ns),
        "source_t0_ns": int(other.meta.t0_ns), "source_clock": other.meta.clock,
        "signals": [{"pair": p.name, "primary": p.primary.label, "other": p.other.label, "lowpass_hz": p.cutoff_hz,
                     "ncc": fine.pair_rho(fp, o, d)[0].tolist()} for p, fp in zip(pairs, fps)],
        "coarse_hz": coarse_hz, "min_overlap_s": min_overlap_s, "overlap_s": float(mapped[1] - mapped[0]),
        "overlap_t_s": [float(mapped[0]), float(mapped[1])], "coarse_offset_s": pk.offset_s,
        "peak_ncc": pk.ncc, "second_ncc": pk.second_ncc, "second_offset_s": pk.second_offset_s,
        "peak_ratio": pk.ncc / pk.second_ncc if pk.second_ncc and pk.second_ncc > 0 else None,
        "misfit_ratio": misfit, "lobe_width_ms": pk.lobe_width_ms, "significance": pk.significance,
        "confidence": pk.ncc * (1.0 - 1.0 / misfit) if misfit else pk.ncc, **info,
    }
    return Alignment("cross-correlation", float(o), 1e6 * float(d), to_jsonable(details))


def _check_peak(pk: Peak, head: str, used: str) -> float | None:
    """Refuse a coarse peak that is too weak, within chance or ambiguous.

    Returns the misfit ratio (None: no rival peak). ``head`` and ``used`` frame the messages.
    """
    where = f"at offset {pk.offset_s:+.3f} s"
    if pk.ncc < MIN_NCC:
        raise AlignmentError(f"{head}no clear correlation peak (best {pk.ncc:.2f} {where}, need {MIN_NCC}); the "
                             f"recordings do not overlap in time or do not observe the same motion{used}")
    if pk.significance < MIN_SIGNIFICANCE:
        raise AlignmentError(f"{head}the best correlation ({pk.ncc:.2f} {where}) is within chance for these "
                             f"signals ({pk.significance:.1f} standard deviations, need {MIN_SIGNIFICANCE:g}); the "
                             f"recordings do not overlap in time or hold too little motion{used}")
    misfit = None if pk.second_ncc is None else (1.0 - pk.second_ncc) / max(1.0 - pk.ncc, 1e-12)
    if misfit is not None and misfit < MIN_MISFIT_RATIO:
        raise AlignmentError(f"{head}ambiguous, the peaks {where} (correlation {pk.ncc:.3f}) and at "
                             f"{pk.second_offset_s:+.3f} s ({pk.second_ncc:.3f}) fit almost equally well "
                             f"(unexplained-variance ratio {misfit:.2f}, need {MIN_MISFIT_RATIO:g}); periodic "
                             f"motion, or recordings that do not overlap{used}")
    return misfit


def _offset_and_drift(fps: list[fine.FinePair], pk: Peak, span: fine.Window, windows: list[fine.Window],
                      coarse_hz: float, drift: bool | None, head: str, used: str
                      ) -> tuple[float, float, dict[str, Any]]:
    """The fine offset near the coarse peak, then the drift through the window offsets.

    Returns (offset s, drift (fraction), window diagnostics with ``drift_applied``).
    """
    o1 = fine.maximise(fps, pk.offset_s, 2.0 / coarse_hz, 0.0, windows, step_s=1e-3)[0]
    slope = (span[1] - span[0] >= DRIFT_MIN_OVERLAP_S) if drift is None else bool(drift)
    at0, d, info = fine.window_offsets(fps, o1, windows, slope)
    if slope and info["drift_estimated"]:
        # again under the drift found: each window's offset is then that of its centre
        at0, d, info = fine.window_offsets(fps, at0, windows, slope, d, half_range_s=5e-3)
    if info["window_chi2"] is not None and info["window_chi2"] > MAX_WINDOW_CHI2:
        spread = 1e3 * max(abs(w["offset_s"] - o1) for w in info["windows"])
        raise AlignmentError(f"{head}the offsets found in different parts of the overlap disagree (up to "
                             f"{spread:.1f} ms from {o1:+.4f} s, {math.sqrt(info['window_chi2']):.0f} x their "
                             f"expected scatter): the match at offset {pk.offset_s:+.3f} s is not one consistent "
                             f"clock; repeated motion in recordings that do not overlap?{used}")
    applied = bool(info["drift_estimated"] and abs(d) > DRIFT_SIGNIFICANCE * 1e-6 * info["drift_std_ppm"])
    if applied and abs(d) > 1e-6 * MAX_DRIFT_PPM:
        raise AlignmentError(f"{head}clock drift {1e6 * d:.0f} ppm is beyond the +-{MAX_DRIFT_PPM:g} ppm "
                             f"searched{used}")
    o, d = (fine.maximise(fps, at0, 2e-3, d, windows, step_s=0.25e-3)[0], d) if applied else (o1, 0.0)
    return o, d, {**info, "drift_applied": applied}


def summarize_alignment(d: Mapping[str, Any]) -> str:
    """One line for ``qlog info`` from an alignment dict (:meth:`Alignment.to_dict`, ``Source.alignment``)."""
    method = d.get("method", "none")
    if method in ("reference", "none", "given", "clock"):
        what = {"reference": "clock reference", "none": "not aligned (own clock)",
                "given": "offset given", "clock": "absolute stamps"}[method]
        return what if method in ("reference", "none") else f"{what}: offset {d.get('offset_s', 0.0):+.6f} s"

    def num(key: str, fmt: str, none: str = "?") -> str:
        v = d.get(key)
        return none if v is None else format(v, fmt)

    drift = (f"drift {d.get('drift_ppm', 0.0):+.1f} +- {num('drift_std_ppm', '.1f')} ppm" if d.get("drift_applied")
             else "no drift applied")
    second = (f", 2nd {num('second_ncc', '.3f')} at {num('second_offset_s', '+.3f')} s"
              if d.get("second_ncc") is not None else "")
    pairs = ", ".join(x.get("pair", "") for x in d.get("signals", []))
    return (f"aligned by {method}: offset {d.get('offset_s', 0.0):+.6f} s +- {num('offset_std_ms', '.2f')} ms, "
            f"{drift}; peak {num('peak_ncc', '.4f')}{second}, lobe {num('lobe_width_ms', '.0f')} ms, "
            f"confidence {num('confidence', '.2f')}; overlap {num('overlap_s', '.1f')} s; signals {pairs}")


def _name(flight: Flight, default: str) -> str:
    if flight.meta.sources:
        return flight.meta.sources[0].path.replace("\\", "/").rsplit("/", 1)[-1]
    return flight.meta.name or default

