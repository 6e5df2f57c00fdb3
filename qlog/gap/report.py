"""GapReport: the typed, frozen result of ``qlog gap`` and its JSON form.

``to_dict()`` starts with the keys of the issue's JSON (effects, gap, unexplained,
not_identifiable, vehicle_fitted) and adds the evidence behind them (ladder,
localisation, identifiability, open-loop drift, noise floor, what was used).
Every gap is a held-out RMS of the residual vector (m/s^2 or rad/s^2) unless its key
says otherwise. The text rendering is :func:`qlog.app.render.gap_text`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from qlog.gap.fit import Identifiability
from qlog.gap.select import Dropped, Round
from qlog.jsonable import to_jsonable

__all__ = ["SCHEMA_VERSION", "ChannelGap", "EffectResult", "GapReport", "LadderRung", "OpenLoopSummary",
           "SelectionRule", "SelectionSummary", "UnnamedModel"]

SCHEMA_VERSION = 1
"""Version of the JSON layout of :meth:`GapReport.to_dict` (``"schema_version"``)."""


@dataclass(frozen=True)
class ChannelGap:
    """Held-out RMS of one channel's residual vector without and with the named effects."""

    before: float
    after: float

    def to_dict(self) -> dict[str, float]:
        return {"before": self.before, "after": self.after}


@dataclass(frozen=True)
class EffectResult:
    """One named effect: fitted parameters, 95% half-widths, its channel and held-out gaps.

    ``gap_before`` / ``gap_after`` are the held-out gaps of ``channel`` (the one the effect is
    reported on) before and after the effect joined the model; ``gaps`` has them for every
    channel its physics touches.
    """

    name: str
    parameters: Mapping[str, Any]
    ci95: Mapping[str, Any]
    channel: str
    gap_before: float
    gap_after: float
    gaps: Mapping[str, ChannelGap]
    weak_components: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": dict(self.parameters), "ci95": dict(self.ci95),
                "channel": self.channel, "gap_before": self.gap_before, "gap_after": self.gap_after,
                "gaps": {c: g.to_dict() for c, g in self.gaps.items()},
                "weak_components": list(self.weak_components)}


@dataclass(frozen=True)
class LadderRung:
    """The model after each accepted effect: its effects, held-out gap and share closed per channel (%)."""

    model: tuple[str, ...]
    gap: Mapping[str, float]
    closed_pct: Mapping[str, float]
    parameters: Mapping[str, Mapping[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"model": list(self.model), "gap": dict(self.gap), "closed_pct": dict(self.closed_pct),
                "parameters": {k: dict(v) for k, v in self.parameters.items()}}


@dataclass(frozen=True)
class UnnamedModel:
    """The SSGPR fitted to a structured residual: per channel its held-out RMS before and after."""

    label: str
    channels: Mapping[str, Mapping[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "channels": {c: dict(v) for c, v in self.channels.items()}}


@dataclass(frozen=True)
class OpenLoopSummary:
    """Open-loop drift over the held-out windows, nominal and fitted model (medians and RMS; m, deg)."""

    before: Mapping[str, Any]
    after: Mapping[str, Any]
    heldout: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {"before": dict(self.before), "after": dict(self.after), "heldout": self.heldout}


@dataclass(frozen=True)
class SelectionRule:
    """The acceptance rule and the split it was applied on.

    blocks : (t_start_s, t_end_s, held_out) of every time block
    """

    z_accept: float
    relative_reduction_accept: float
    size: str
    split: str
    holdout: float
    blocks: tuple[tuple[float, float, bool], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"z_accept": self.z_accept, "relative_reduction_accept": self.relative_reduction_accept,
                "size": self.size, "split": self.split, "holdout": self.holdout,
                "blocks": [list(b) for b in self.blocks]}


@dataclass(frozen=True)
class SelectionSummary:
    """How the effects were chosen: the rule, every round, what was excluded or dropped, the split's size."""

    rule: SelectionRule
    rounds: tuple[Round, ...]
    excluded: Mapping[str, str]
    dropped: tuple[Dropped, ...]
    train_rows: int
    heldout_rows: int

    def to_dict(self) -> dict[str, Any]:
        return {"rule": self.rule.to_dict(), "rounds": [r.to_dict() for r in self.rounds],
                "excluded": dict(self.excluded), "dropped": [d.to_dict() for d in self.dropped],
                "train_rows": self.train_rows, "heldout_rows": self.heldout_rows}


@dataclass(frozen=True)
class GapReport:
    """Result of :func:`qlog.gap.run_gap`.

    Attributes
    ----------
    effects : named effects in the order selected
    gap : translational / rotational held-out RMS before and after (None for a channel the log lacks)
    unexplained : channel -> "noise-like" | "structured" (None: undetermined or not in the log)
    not_identifiable : catalog effects this flight cannot reveal (not named)
    vehicle_fitted : path of vehicle.fitted.toml or None
    near_misses : effects that pass the held-out z test but fail another rule -> the rules they fail
    gap_specific_force : the accelerometer channel's gap (None without IMU accelerations)
    ladder : one rung per model, from the nominal one
    ambiguous : look-alike groups (none of them named)
    not_identifiable_why : why each effect in ``not_identifiable`` is, and how to reveal it
    identifiability : per catalog effect, can this flight determine its components
    unexplained_detail : per channel, the whiteness test behind ``unexplained``
    unnamed_model : SSGPR of a structured residual (not a physical effect), or None
    open_loop : open-loop drift of the nominal and the fitted model, or None when no window fits
    noise_floor : per channel axis noise floor (m/s^2 or rad/s^2), None where unknown
    localisation : where / when / under which conditions the nominal residual exceeds the noise floor
    selection : the rule and the rounds of forward selection
    base_effects : the vehicle file's effects (part of the nominal model)
    used : streams, rates and filters the channels were built from
    runtime_s : wall time of the analysis, s
    model_evaluations : evaluations of the gap model
    png : the figures written (by the caller), or None when none were asked for
    """

    effects: tuple[EffectResult, ...]
    gap: Mapping[str, ChannelGap | None]
    unexplained: Mapping[str, str | None]
    not_identifiable: tuple[str, ...]
    vehicle_fitted: str | None
    near_misses: Mapping[str, tuple[str, ...]]
    gap_specific_force: ChannelGap | None
    ladder: tuple[LadderRung, ...]
    ambiguous: tuple[tuple[str, ...], ...]
    not_identifiable_why: Mapping[str, str]
    identifiability: Mapping[str, Identifiability]
    unexplained_detail: Mapping[str, Mapping[str, Any]]
    unnamed_model: UnnamedModel | None
    open_loop: OpenLoopSummary | None
    noise_floor: Mapping[str, tuple[float, ...] | None]
    localisation: Mapping[str, Any]
    selection: SelectionSummary
    base_effects: Mapping[str, Mapping[str, Any]]
    used: Mapping[str, Any]
    runtime_s: float
    model_evaluations: int
    png: tuple[str, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (no NaN or inf: such values become None), ending with ``schema_version``."""
        d: dict[str, Any] = {
            "effects": [e.to_dict() for e in self.effects],
            "gap": {c: None if g is None else g.to_dict() for c, g in self.gap.items()},
            "unexplained": dict(self.unexplained),
            "not_identifiable": list(self.not_identifiable),
            "vehicle_fitted": self.vehicle_fitted,
            "near_misses": {n: list(w) for n, w in self.near_misses.items()},
            "gap_specific_force": None if self.gap_specific_force is None else self.gap_specific_force.to_dict(),
            "ladder": [r.to_dict() for r in self.ladder],
            "ambiguous": [list(a) for a in self.ambiguous],
            "not_identifiable_why": dict(self.not_identifiable_why),
            "identifiability": {n: i.to_dict() for n, i in self.identifiability.items()},
            "unexplained_detail": {c: dict(w) for c, w in self.unexplained_detail.items()},
            "unnamed_model": None if self.unnamed_model is None else self.unnamed_model.to_dict(),
            "open_loop": None if self.open_loop is None else self.open_loop.to_dict(),
            "noise_floor": {c: None if v is None else list(v) for c, v in self.noise_floor.items()},
            "localisation": dict(self.localisation),
            "selection": self.selection.to_dict(),
            "base_effects": {k: dict(v) for k, v in self.base_effects.items()},
            "used": dict(self.used),
            "runtime_s": self.runtime_s,
        }
        if self.png is not None:
            d["png"] = list(self.png)
        d["model_evaluations"] = self.model_evaluations
        d["schema_version"] = SCHEMA_VERSION
        return to_jsonable(d)
