"""run_gap: simulate, localise, name, add, show (the ``qlog gap`` workflow, issue 7)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from qlog.atomic import output_errors, write_text_atomic
from qlog.effects import EFFECTS
from qlog.flight import Flight
from qlog.gap.localise import flight_conditions, localise
from qlog.gap.model import GapModel, base_tau, merge_effects
from qlog.gap.openloop import open_loop_drift
from qlog.gap.report import EffectResult, GapReport
from qlog.gap.residuals import CHANNELS, prepare_channels
from qlog.gap.select import REL_ACCEPT, Z_ACCEPT, Fit, Problem, blocked_split, select_effects
from qlog.gap.unexplained import ssgpr_fallback, whiteness
from qlog.vehicle import Vehicle, load_vehicle

__all__ = ["run_gap"]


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


def run_gap(flight: Flight, vehicle: Vehicle | str | Path, max_effects: int = 3, holdout: float = 0.3,
            out_dir: str | Path | None = None, png: bool = False, seed: int = 0) -> GapReport:
    """Find where the model and the flight disagree, name the missing catalog effects, add them.

    Parameters
    ----------
    flight : a loaded flight with ``motors`` (rotor speeds) and ``imu`` and/or ``odometry``
    vehicle : the nominal vehicle (a :class:`Vehicle` or a vehicle.toml path); its
        ``[effects]`` are part of the nominal model
    max_effects : most effects named
    holdout : share of the flight held out (contiguous blocks spread through it)
    out_dir : where vehicle.fitted.toml (and PNGs) go; None writes nothing
    png : also write gap_residuals.png, gap_openloop.png, gap_ladder.png
    seed : seed of the SSGPR fallback

    Returns
    -------
    GapReport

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

    ladder, gaps_by_rung = [], []
    for rung in sel.rungs:
        g = _heldout_gaps(prob, rung)
        gaps_by_rung.append(g)
    g0 = gaps_by_rung[0]
    for rung, g in zip(sel.rungs, gaps_by_rung):
        closed = {c: (100.0 * (1.0 - g[c] / g0[c]) if g0[c] > 0 else 0.0) for c in g}
        ladder.append({"model": list(rung.names), "gap": g, "closed_pct": closed,
                       "parameters": rung.effects})

    effects_out: list[EffectResult] = []
    params, ci = final.effects, final.ci95_effects()
    for k, name in enumerate(final.names):
        before, after = gaps_by_rung[k], gaps_by_rung[k + 1]
        chans = [c for c in EFFECTS[name].channels if c in before]
        primary = _primary_channel(chans, before, after)
        idf = sel.identifiability.get(name)
        weak = [lb for lb, ok in (idf.components.items() if idf else []) if not ok]
        effects_out.append(EffectResult(name, params[name], ci[name], primary, before[primary], after[primary],
                                        {c: {"before": before[c], "after": after[c]} for c in chans}, weak))

    gap = {c: ({"before": g0[c], "after": gaps_by_rung[-1][c]} if c in g0 else None)
           for c in ("translational", "rotational")}
    extra_gap = {c: {"before": g0[c], "after": gaps_by_rung[-1][c]} for c in g0 if c not in gap}

    errs_final = _channel_errors(prob, final)
    unexplained, white_detail = {}, {}
    for c in CHANNELS:
        if c in errs_final:
            w = whiteness(prep, c, errs_final[c], split.test)
            unexplained[c], white_detail[c] = w["verdict"], w
        elif c != "specific_force":
            unexplained[c] = None
    structured = [c for c, v in unexplained.items() if v == "structured"]
    unnamed = None
    if structured:
        inputs = {k: v for k, v in flight_conditions(model, tau0).items()
                  if k in ("vel_b_m_s", "rate_b_rad_s", "thrust_level", "tilt_deg", "speed_m_s")}
        unnamed = {"label": "unnamed residual model (SSGPR on measured states): not a physical effect, "
                            "not written to the fitted vehicle", "channels": {}}
        for c in structured:
            unnamed["channels"][c] = ssgpr_fallback(inputs, errs_final[c], split.train, split.test, seed)

    ident = {n: i.to_dict() for n, i in sel.identifiability.items()}
    not_ident = [n for n in EFFECTS if n not in final.names and n not in veh.effects
                 and n in sel.identifiability and not sel.identifiability[n].identifiable]
    for n, why in excluded.items():
        if n not in veh.effects and n not in not_ident:
            not_ident.append(n)
    not_ident.sort(key=list(EFFECTS).index)
    why = {}
    for n in not_ident:
        reason = excluded.get(n) or sel.identifiability[n].reason
        why[n] = f"{reason}; reveal it with: {EFFECTS[n].reveal}"

    base_full = merge_effects(veh.effects, {})
    fitted_full = merge_effects(veh.effects, params)
    ol_before = open_loop_drift(model, base_full, tau0, split.test)
    ol_after = open_loop_drift(model, fitted_full, tau0, split.test)

    fitted_path = None
    fitted_vehicle = dataclasses.replace(veh, effects=fitted_full)
    if out_dir is not None:
        out = Path(out_dir)
        with output_errors(out):
            out.mkdir(parents=True, exist_ok=True)
        fitted_path = out / "vehicle.fitted.toml"
        write_text_atomic(fitted_path, fitted_vehicle.to_toml())

    errs_base = _channel_errors(prob, sel.rungs[0])
    loc = localise(model, {c: -e for c, e in errs_base.items()}, prep.mask, tau0)

    last = sel.rounds[-1]["candidates"] if sel.rounds else {}
    near_misses = {n: c["rejected_because"] for n, c in last.items()
                   if c["z_heldout"] is not None and c["z_heldout"] >= Z_ACCEPT and not c["accepted_by_rule"]}
    extra: dict[str, Any] = {
        "near_misses": near_misses,
        "gap_specific_force": extra_gap.get("specific_force"),
        "ladder": ladder,
        "ambiguous": sel.ambiguous,
        "not_identifiable_why": why,
        "identifiability": ident,
        "unexplained_detail": white_detail,
        "unnamed_model": unnamed,
        "open_loop": None if ol_before is None else {
            "before": _ol_summary(ol_before), "after": _ol_summary(ol_after), "heldout": True},
        "noise_floor": {c: (None if v is None else v.tolist()) for c, v in prep.noise_floor.items()},
        "localisation": loc,
        "selection": {
            "rule": {"z_accept": Z_ACCEPT, "relative_reduction_accept": REL_ACCEPT,
                     "size": "some component >= resolution and >= 2 x ci95; none on a search bound",
                     "split": "time-blocked", "holdout": holdout,
                     "blocks": [list(b) for b in split.blocks]},
            "rounds": sel.rounds, "excluded": excluded, "dropped": sel.dropped,
            "train_rows": int(split.train.sum()), "heldout_rows": int(split.test.sum()),
        },
        "base_effects": {k: dict(v) for k, v in veh.effects.items()},
        "used": prep.used,
        "runtime_s": None,
    }
    report = GapReport(effects_out, gap, unexplained, not_ident, None if fitted_path is None else str(fitted_path),
                       extra)
    if png and out_dir is not None:
        from qlog.viz.gap_png import write_gap_pngs
        with output_errors(out_dir):
            pngs = write_gap_pngs(Path(out_dir), prob, sel, ol_before, ol_after, ladder)
        extra["png"] = [str(p) for p in pngs]
    extra["runtime_s"] = time.perf_counter() - t_start
    extra["model_evaluations"] = model.evaluations
    # residual series of the first channel for viewers (not part of the JSON)
    object.__setattr__(report, "series", {"t_s": prob.model.prep.t_a, "channel": prob.channels[0],
                                          "before": sel.rungs[0].errors[:, :3], "after": sel.final.errors[:, :3]})
    return report


def _primary_channel(chans: list[str], before: dict[str, float], after: dict[str, float]) -> str:
    """The channel an effect's gap is reported on: the dynamics channel (odometry acceleration or
    angular acceleration) it closes most, the accelerometer only when neither closes by 10%."""
    def closed(c: str) -> float:
        return (before[c] - after[c]) / before[c] if before[c] > 0 else 0.0

    dyn = [c for c in chans if c != "specific_force"]
    if dyn and max(closed(c) for c in dyn) >= 0.1:
        return max(dyn, key=closed)
    return max(chans, key=closed)


def _ol_summary(ol: dict[str, Any] | None) -> dict[str, Any] | None:
    if ol is None:
        return None
    return {k: v for k, v in ol.items() if k not in ("att_deg", "pos_m", "t_start_s")}
