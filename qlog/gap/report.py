"""GapReport: the JSON-able result of ``qlog gap`` and its text rendering.

``to_dict()`` starts with the keys of the issue's JSON (effects, gap, unexplained,
not_identifiable, vehicle_fitted) and adds the evidence behind them (ladder,
localisation, identifiability, open-loop drift, noise floor, what was used).
Every gap is a held-out RMS of the residual vector (m/s^2 or rad/s^2) unless its key
says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["EffectResult", "GapReport"]


@dataclass(frozen=True)
class EffectResult:
    """One named effect: fitted parameters, 95% half-widths, its channel and held-out gaps."""

    name: str
    parameters: dict[str, Any]
    ci95: dict[str, Any]
    channel: str
    gap_before: float
    gap_after: float
    gaps: dict[str, dict[str, float]] = field(default_factory=dict)
    weak_components: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": self.parameters, "ci95": self.ci95, "channel": self.channel,
                "gap_before": self.gap_before, "gap_after": self.gap_after, "gaps": self.gaps,
                "weak_components": self.weak_components}


@dataclass
class GapReport:
    """Result of :func:`qlog.gap.run_gap`.

    Attributes
    ----------
    effects : named effects in the order selected
    gap : {"translational": {"before", "after"} | None, "rotational": ... | None} held-out RMS
    unexplained : channel -> "noise-like" | "structured" (None for a channel the log lacks)
    not_identifiable : catalog effects this flight cannot reveal (not named)
    vehicle_fitted : path of vehicle.fitted.toml or None
    extra : ladder, localisation, identifiability, open_loop, noise_floor, used, ...
    """

    effects: list[EffectResult]
    gap: dict[str, dict[str, float] | None]
    unexplained: dict[str, str | None]
    not_identifiable: list[str]
    vehicle_fitted: str | None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (no NaN or inf: such values become None)."""
        d = {"effects": [e.to_dict() for e in self.effects], "gap": self.gap, "unexplained": self.unexplained,
             "not_identifiable": list(self.not_identifiable), "vehicle_fitted": self.vehicle_fitted, **self.extra}
        return _clean(d)

    def summary_lines(self) -> list[str]:
        """Human-readable summary (what the CLI prints without --json)."""
        lines = []
        if self.effects:
            for e in self.effects:
                par = "; ".join(f"{k} = {_fmt(v)} +/- {_fmt(self.ci95_of(e, k))}" for k, v in e.parameters.items())
                lines.append(f"named {e.name}: {par}  ({e.channel} gap {e.gap_before:.3g} -> {e.gap_after:.3g}, held out)")
        else:
            lines.append("named: none (no catalog effect passes the acceptance rule on held-out data)")
        for amb in self.extra.get("ambiguous", []):
            lines.append(f"ambiguous on this flight (not named): {' / '.join(amb)}")
        lad = self.extra.get("ladder", [])
        if lad:
            lines.append("ladder (held-out RMS):")
            for r in lad:
                g = ", ".join(f"{c} {v:.3g}" for c, v in r["gap"].items() if v is not None)
                closed = ", ".join(f"{c} {v:.0f}%" for c, v in r["closed_pct"].items() if v is not None)
                lines.append(f"  {' + '.join(['nominal'] + r['model'])}: {g}" + (f"  closed {closed}" if r["model"] else ""))
        for ch, verdict in self.unexplained.items():
            if ch in self.extra.get("unexplained_detail", {}):
                lines.append(f"unexplained {ch}: {verdict or 'undetermined (too few held-out samples)'}")
        for n, why in self.extra.get("near_misses", {}).items():
            lines.append(f"not named {n}: {'; '.join(why)}")
        un = self.extra.get("unnamed_model")
        if un:
            for ch, v in un.get("channels", {}).items():
                lines.append(f"  unnamed SSGPR residual model ({ch}): held-out RMS {v['heldout_before']:.3g} -> "
                             f"{v['heldout_after']:.3g}")
        why = self.extra.get("not_identifiable_why", {})
        for n in self.not_identifiable:
            lines.append(f"not identifiable from this flight: {n} ({why.get(n, '')})")
        ol = self.extra.get("open_loop")
        if ol:
            b, a = ol["before"], ol["after"]
            pos = f"position {b['pos_m_median']:.3g} -> {a['pos_m_median']:.3g} m, " if b.get("pos_m_median") is not None else ""
            lines.append(f"open-loop drift over {b['window_s']:.2g} s (median, held out): {pos}"
                         f"attitude {b['att_deg_median']:.3g} -> {a['att_deg_median']:.3g} deg")
        if self.vehicle_fitted:
            lines.append(f"wrote {self.vehicle_fitted}")
        return lines

    @staticmethod
    def ci95_of(e: EffectResult, key: str) -> Any:
        return e.ci95.get(key)


def _fmt(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if v is None:
        return "?"
    return f"{float(v):.4g}"


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
