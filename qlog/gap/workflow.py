"""analyse_gap / run_gap: simulate, localise, name, add (the ``qlog gap`` analysis, issue 7).

The figures of a run (:mod:`qlog.viz.gap_png`) and its Rerun part are drawn by the caller
(:func:`qlog.app.modelling.gap`) from the :class:`GapAnalysis` returned here.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qlog.atomic import output_errors, write_text_atomic
from qlog.effects import EFFECTS
from qlog.flight import Flight
from qlog.gap.localise import flight_conditions, localise
from qlog.gap.model import GapModel, base_tau, merge_effects
from qlog.gap.openloop import open_loop_drift
from qlog.gap.report import (
    ChannelGap,
    EffectResult,
    GapReport,
    LadderRung,
    OpenLoopSummary,
    SelectionRule,
    SelectionSummary,
    UnnamedModel,
)
from qlog.gap.residuals import CHANNELS, Prepared, prepare_channels
from qlog.gap.select import REL_ACCEPT, Z_ACCEPT, Fit, Problem, Selection, blocked_split, select_effects
from qlog.gap.unexplained import ssgpr_fallback, whiteness
from qlog.vehicle import Vehicle, load_vehicle

__all__ = ["GapAnalysis", "ResidualSeries", "analyse_gap", "run_gap"]


def _rms(e: np.ndarray, rows: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e[rows] ** 2, axis=1))))


def _channel_errors(prob: Problem, fit: Fit) -> dict[str, np.ndarray]:
    return {c: fit.errors[:, 3 * i:3 * i + 3] for i, c in enumerate(prob.channels)}


def _heldout_gaps(prob: Problem, fit: Fit) -> dict[str, float]:
    return {c: _rms(e, prob.split.test) for c, e in _channel_errors(prob, fit).items()}


def _excluded(vehicle: Vehicle, prep_commanded: bool) -> dict[str, str]:
    out = {name: "already in the vehicle file (part of the nominal model)" for name in vehicle.effects}
    if not prep_commanded:
        out.setdefault("motor_lag", "the rotor speeds are measured, not commanded: there is no command lag to fit")
    return out


@dataclass(frozen=True, eq=False)
class ResidualSeries:
    """Residual (prediction minus measurement) of one channel on the analysis grid, for viewers.

    t_s : (Na,) s;  before, after : (Na, 3) under the nominal and the fitted model (m/s^2 or rad/s^2)
    """

    t_s: np.ndarray
    channel: str
    before: np.ndarray
    after: np.ndarray


@dataclass(frozen=True, eq=False)
class GapAnalysis:
    """The report of a gap run and the evidence its figures draw.

    Attributes
    ----------
    report : the JSON-able result
    problem : measured channels, model and split
    selection : every fitted rung (rung 0 = nominal)
    open_loop_before, open_loop_after : per-window open-loop drift of the nominal and the fitted
        model (:func:`qlog.gap.open_loop_drift`), or None when no held-out window fits
    series : the first channel's residual before and after
    """

    report: GapReport
    problem: Problem
    selection: Selection
    open_loop_before: Mapping[str, Any] | None
    open_loop_after: Mapping[str, Any] | None
    series: ResidualSeries


def run_gap(flight: Flight, vehicle: Vehicle | str | Path, max_effects: int = 3, holdout: float = 0.3,
            out_dir: str | Path | None = None, seed: int = 0) -> GapReport:
    """Find where the model and the flight disagree, name the missing catalog effects, add them.

    The report of :func:`analyse_gap` (see there).
    """
    return analyse_gap(flight, vehicle, max_effects, holdout, out_dir, seed).report


def analyse_gap(flight: Flight, vehicle: Vehicle | str | Path, max_effects: int = 3, holdout: float = 0.3,
                out_dir: str | Path | None = None, seed: int = 0) -> GapAnalysis:
    """Find where the model and the flight disagree, name the missing catalog effects, add them.

    Parameters
    ----------
    flight : a loaded flight with ``motors`` (rotor speeds) and ``imu`` and/or ``odometry``
    vehicle : the nominal vehicle (a :class:`Vehicle` or a vehicle.toml path); its
        ``[effects]`` are part of the nominal model
    max_effects : most effects named
    holdout : share of the flight held out (contiguous blocks spread through it)
    out_dir : where vehicle.fitted.toml goes; None writes nothing
    seed : seed of the SSGPR fallback

    Returns
    -------
    GapAnalysis

    Raises
    ------
    MissingDataError
        The flight lacks rotor speeds, or both IMU and odometry.
    """
    if max_effects < 0:
        raise ValueError(f"max_effects must be >= 0, got {max_effects}")
    t_start = time.perf_counter()
    veh = load_vehicle(vehicle) if isinstance(vehicle, (str, Path)) else vehicle
    tau0 = base_tau(veh.effects, veh.time_constant_s)
    prep = prepare_channels(flight, veh, tau0)
    model = GapModel(prep)
    split = blocked_split(prep.t_a, prep.mask, holdout)
    prob = Problem(model, veh.effects, tau0, split)
    excluded = _excluded(veh, prep.commanded)
    candidates = [n for n in EFFECTS if n not in excluded]
    sel = select_effects(prob, candidates, max_effects, excluded)
    final = sel.final

    gaps_by_rung = [_heldout_gaps(prob, rung) for rung in sel.rungs]
    g0, g_end = gaps_by_rung[0], gaps_by_rung[-1]
    gap = {c: (ChannelGap(g0[c], g_end[c]) if c in g0 else None) for c in ("translational", "rotational")}
    unexplained, white_detail = _unexplained(prep, _channel_errors(prob, final), split.test)
    unnamed = _unnamed_model(model, tau0, prob, final, unexplained, seed)
    not_ident, why = _not_identifiable(sel, veh, excluded)

    params = final.effects
    fitted_full = merge_effects(veh.effects, params)
    ol_before = open_loop_drift(model, merge_effects(veh.effects, {}), tau0, split.test)
    ol_after = open_loop_drift(model, fitted_full, tau0, split.test)

    fitted_path = None
    if out_dir is not None:
        out = Path(out_dir)
        with output_errors(out):
            out.mkdir(parents=True, exist_ok=True)
        fitted_path = out / "vehicle.fitted.toml"
        write_text_atomic(fitted_path, dataclasses.replace(veh, effects=fitted_full).to_toml())

    errs_base = _channel_errors(prob, sel.rungs[0])
    loc = localise(model, {c: -e for c, e in errs_base.items()}, prep.mask, tau0)
    selection = SelectionSummary(
        SelectionRule(Z_ACCEPT, REL_ACCEPT, "some component >= resolution and >= 2 x ci95; none on a search bound",
                      "time-blocked", holdout, tuple(split.blocks)),
        tuple(sel.rounds), dict(excluded), tuple(sel.dropped), int(split.train.sum()), int(split.test.sum()))
    report = GapReport(
        effects=_effect_results(sel, gaps_by_rung), gap=gap, unexplained=unexplained,
        not_identifiable=tuple(not_ident), vehicle_fitted=None if fitted_path is None else str(fitted_path),
        near_misses=_near_misses(sel), gap_specific_force=(ChannelGap(g0["specific_force"], g_end["specific_force"])
                                                           if "specific_force" in g0 else None),
        ladder=_ladder(sel, gaps_by_rung), ambiguous=tuple(tuple(a) for a in sel.ambiguous),
        not_identifiable_why=why, identifiability=dict(sel.identifiability), unexplained_detail=white_detail,
        unnamed_model=unnamed,
        open_loop=None if ol_before is None or ol_after is None else
        OpenLoopSummary(_ol_summary(ol_before), _ol_summary(ol_after)),
        noise_floor={c: (None if v is None else tuple(float(x) for x in v)) for c, v in prep.noise_floor.items()},
        localisation=loc, selection=selection, base_effects={k: dict(v) for k, v in veh.effects.items()},
        used=prep.used, runtime_s=time.perf_counter() - t_start, model_evaluations=model.evaluations)
    series = ResidualSeries(prep.t_a, prob.channels[0], sel.rungs[0].errors[:, :3], final.errors[:, :3])
    return GapAnalysis(report, prob, sel, ol_before, ol_after, series)


def _ladder(sel: Selection, gaps_by_rung: list[dict[str, float]]) -> tuple[LadderRung, ...]:
    g0 = gaps_by_rung[0]
    rungs = []
    for rung, g in zip(sel.rungs, gaps_by_rung):
        closed = {c: (100.0 * (1.0 - g[c] / g0[c]) if g0[c] > 0 else 0.0) for c in g}
        rungs.append(LadderRung(tuple(rung.names), g, closed, rung.effects))
    return tuple(rungs)


def _effect_results(sel: Selection, gaps_by_rung: list[dict[str, float]]) -> tuple[EffectResult, ...]:
    """Each named effect with the gaps of the rung before and after it joined the model."""
    final = sel.final
    params, ci = final.effects, final.ci95_effects()
    out = []
    for k, name in enumerate(final.names):
        before, after = gaps_by_rung[k], gaps_by_rung[k + 1]
        chans = [c for c in EFFECTS[name].channels if c in before]
        primary = _primary_channel(chans, before, after)
        idf = sel.identifiability.get(name)
        weak = tuple(lb for lb, ok in (idf.components.items() if idf else []) if not ok)
        out.append(EffectResult(name, params[name], ci[name], primary, before[primary], after[primary],
                                {c: ChannelGap(before[c], after[c]) for c in chans}, weak))
    return tuple(out)


def _unexplained(prep: Prepared, errs_final: dict[str, np.ndarray], test: np.ndarray
                 ) -> tuple[dict[str, str | None], dict[str, dict[str, Any]]]:
    """Whiteness verdict per channel (None for a dynamics channel the log lacks) and its detail."""
    unexplained: dict[str, str | None] = {}
    detail: dict[str, dict[str, Any]] = {}
    for c in CHANNELS:
        if c in errs_final:
            w = whiteness(prep, c, errs_final[c], test)
            unexplained[c], detail[c] = w["verdict"], w
        elif c != "specific_force":
            unexplained[c] = None
    return unexplained, detail


def _unnamed_model(model: GapModel, tau0: float, prob: Problem, final: Fit, unexplained: Mapping[str, str | None],
                   seed: int) -> UnnamedModel | None:
    """An SSGPR on the measured states of every structured residual (not a physical effect)."""
    structured = [c for c, v in unexplained.items() if v == "structured"]
    if not structured:
        return None
    errs_final = _channel_errors(prob, final)
    inputs = {k: v for k, v in flight_conditions(model, tau0).items()
              if k in ("vel_b_m_s", "rate_b_rad_s", "thrust_level", "tilt_deg", "speed_m_s")}
    split = prob.split
    return UnnamedModel("unnamed residual model (SSGPR on measured states): not a physical effect, "
                        "not written to the fitted vehicle",
                        {c: ssgpr_fallback(inputs, errs_final[c], split.train, split.test, seed) for c in structured})


def _not_identifiable(sel: Selection, veh: Vehicle, excluded: Mapping[str, str]) -> tuple[list[str], dict[str, str]]:
    """Catalog effects this flight cannot reveal (in catalog order), and why with how to reveal them."""
    names = sel.final.names
    not_ident = [n for n in EFFECTS if n not in names and n not in veh.effects
                 and n in sel.identifiability and not sel.identifiability[n].identifiable]
    for n in excluded:
        if n not in veh.effects and n not in not_ident:
            not_ident.append(n)
    not_ident.sort(key=list(EFFECTS).index)
    why = {}
    for n in not_ident:
        reason = excluded.get(n) or sel.identifiability[n].reason
        why[n] = f"{reason}; reveal it with: {EFFECTS[n].reveal}"
    return not_ident, why


def _near_misses(sel: Selection) -> dict[str, tuple[str, ...]]:
    """Candidates of the last round with held-out evidence (z >= Z_ACCEPT) that another rule rejected."""
    last = sel.rounds[-1].candidates if sel.rounds else {}
    return {n: c.rejected_because for n, c in last.items()
            if c.z_heldout is not None and c.z_heldout >= Z_ACCEPT and not c.accepted_by_rule}


def _primary_channel(chans: list[str], before: dict[str, float], after: dict[str, float]) -> str:
    """The channel an effect's gap is reported on: the dynamics channel (odometry acceleration or
    angular acceleration) it closes most, the accelerometer only when neither closes by 10%."""
    def closed(c: str) -> float:
        return (before[c] - after[c]) / before[c] if before[c] > 0 else 0.0

    dyn = [c for c in chans if c != "specific_force"]
    if dyn and max(closed(c) for c in dyn) >= 0.1:
        return max(dyn, key=closed)
    return max(chans, key=closed)


def _ol_summary(ol: Mapping[str, Any]) -> dict[str, Any]:
    """The drift summary without its per-window arrays."""
    return {k: v for k, v in ol.items() if k not in ("att_deg", "pos_m", "t_start_s")}
