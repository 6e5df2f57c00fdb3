"""Grouped forward selection of catalog effects on a time-blocked split.

Each candidate is a *group* (all components of one catalog effect, fitted as one effect
across every channel its physics touches, noise-normalised). A round fits every
candidate whose regressors move some channel of the log jointly with the effects already chosen (bounded Gauss-Newton on
the training blocks) and scores it on the held-out blocks. The best candidate is accepted
only if all of these hold (the stopping rule):

1. held-out score test (:func:`qlog.gap.stats.heldout_gain`): the held-out weighted gain
   exceeds its noise by z >= ``Z_ACCEPT`` (3.0, one-sided p ~ 0.0013); the noise variance
   uses the integrated autocorrelation time, so coloured residuals (turbulence, the
   low-pass) count as the few independent samples they are;
2. the held-out residual power of the channel it explains best falls by >= ``REL_ACCEPT``
   (5%), so a statistically real but practically negligible improvement is not a name;
3. some component differs from its null value by more than its resolution and by more
   than twice its 95% half-width (HAC), and no component sits on a search bound other than
   its null (a fit that runs to the edge of the physical range is not an estimate: in closed
   loop a disturbance the controller rejects makes "the vehicle ignores its torques", an
   inertia at the upper bound, look like an explanation);
4. it explains >= ``EXCESS_ACCEPT`` (50%) of the residual power above the noise floor in
   its best channel. A real effect explains nearly all of it; an effect fitted to feedback
   of an unmodelled disturbance does not: in closed loop the controller cancels a
   disturbance d, so the commanded torque tau / I ~ alpha_des - d, and "the vehicle is
   s times stiffer" (inertia_error) or "its rotors lag" explains a share of d. For the
   inertia, s = 1 + Var(d) / Var(alpha_des) explains (s - 1) / s: under half for s < 2,
   and s >= 2 sits on the search bound (rule 3). Two real effects sharing an axis are
   accepted as a pair when together they pass (see :func:`_pair`).

Look-alikes (two candidates that both pass, are statistically tied on held-out data and
add nothing to each other) are reported as ambiguous and neither is named. After each
acceptance an earlier effect that became insignificant is dropped (stepwise). Weights are
1 / variance of each channel axis's training residual under the current model
(feasible GLS), refreshed after every accepted effect.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.effects import EFFECTS
from qlog.gap.fit import (
    Fit,
    Identifiability,
    Problem,
    Split,
    _finite,
    blocked_split,
    fit_effects,
    identifiability,
)
from qlog.gap.model import ParamLayout
from qlog.gap.stats import heldout_gain

__all__ = ["Candidate", "CandidateScore", "Dropped", "Fit", "Problem", "Round", "Selection", "Split", "blocked_split",
           "select_effects"]

Z_ACCEPT = 3.0
REL_ACCEPT = 0.05
EXCESS_ACCEPT = 0.5
Z_TIE = 2.0


@dataclass
class Candidate:
    """One candidate scored against the current model on held-out data."""

    name: str
    fit: Fit
    z: float
    rel: float
    gain: float
    size_ok: bool
    excess: float = 0.0

    @property
    def significant(self) -> bool:
        """Rules 1-3: held-out evidence, relative size, parameter size."""
        return self.z >= Z_ACCEPT and self.rel >= REL_ACCEPT and self.size_ok

    @property
    def passes(self) -> bool:
        return self.significant and self.excess >= EXCESS_ACCEPT

    @property
    def rejected_because(self) -> list[str]:
        """The rules a candidate fails (empty if it passes)."""
        why = []
        if not self.z >= Z_ACCEPT:
            why.append(f"held-out z {self.z:.2g} < {Z_ACCEPT:g}")
        if self.rel < REL_ACCEPT:
            why.append(f"held-out reduction {100 * self.rel:.2g}% < {100 * REL_ACCEPT:g}%")
        names = self.name.split("+")
        if any(_at_bound(self.fit, n) for n in names):
            why.append("fit runs to a search bound")
        elif not self.size_ok:
            why.append("no component clearly beyond its resolution and twice its 95% interval")
        if self.excess < EXCESS_ACCEPT:
            why.append(f"explains {100 * self.excess:.2g}% < {100 * EXCESS_ACCEPT:g}% of the excess over noise")
        return why

    def score(self) -> CandidateScore:
        """The candidate's record in a selection round (without its fit, which holds every row's errors)."""
        return CandidateScore(_finite(self.z), float(self.rel), float(self.excess), float(self.gain), self.size_ok,
                              self.passes, tuple(self.rejected_because), self.fit.effects.get(self.name))


@dataclass(frozen=True)
class CandidateScore:
    """One candidate's held-out evidence in a round: z (None when not finite), relative reduction of
    the weighted residual power, share of the excess over noise explained, weighted gain."""

    z_heldout: float | None
    relative_reduction: float
    excess_explained: float
    heldout_gain: float
    size_ok: bool
    accepted_by_rule: bool
    rejected_because: tuple[str, ...]
    parameters: Mapping[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        return {"z_heldout": self.z_heldout, "relative_reduction": self.relative_reduction,
                "excess_explained": self.excess_explained, "heldout_gain": self.heldout_gain,
                "size_ok": self.size_ok, "accepted_by_rule": self.accepted_by_rule,
                "rejected_because": list(self.rejected_because), "parameters": self.parameters}


@dataclass(frozen=True)
class Round:
    """One round of forward selection: the model it starts from and every candidate scored against it."""

    model: tuple[str, ...]
    candidates: Mapping[str, CandidateScore]
    not_excited: tuple[str, ...]
    accepted_pair: tuple[str, ...] | None = None
    ambiguous: tuple[str, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"model": list(self.model),
                             "candidates": {c: s.to_dict() for c, s in self.candidates.items()},
                             "not_excited": list(self.not_excited)}
        if self.accepted_pair is not None:
            d["accepted_pair"] = list(self.accepted_pair)
        if self.ambiguous is not None:
            d["ambiguous"] = list(self.ambiguous)
        return d


@dataclass(frozen=True)
class Dropped:
    """An effect removed by the backward step after ``after`` was accepted."""

    effect: str
    after: str

    def to_dict(self) -> dict[str, str]:
        return {"effect": self.effect, "after": self.after}


def score_candidate(prob: Problem, current: Fit, name: str, weights: np.ndarray) -> Candidate:
    """Fit current + ``name`` on training rows; held-out DM z, relative reduction, size test."""
    fit = fit_effects(prob, current.names + [name], weights, start=current.effects)
    return _score(prob, current, fit, [name], weights)


def _score(prob: Problem, current: Fit, fit: Fit, names: list[str], weights: np.ndarray) -> Candidate:
    test = prob.split.test
    z, gain = heldout_gain(current.errors[test], fit.errors[test], weights)
    rel, excess = 0.0, 0.0
    for ch in {c for n in names for c in EFFECTS[n].channels}:
        cols = prob.columns([ch])
        if not cols.size:
            continue
        e0, e1 = current.errors[test][:, cols], fit.errors[test][:, cols]
        s0, s1 = float(np.sum(e0 ** 2 * weights[cols])), float(np.sum(e1 ** 2 * weights[cols]))
        rel = max(rel, 1.0 - s1 / s0 if s0 > 0 else 0.0)
        p0, p1 = float(np.mean(np.sum(e0 ** 2, axis=1))), float(np.mean(np.sum(e1 ** 2, axis=1)))
        floor = prob.model.prep.noise_floor.get(ch)
        f2 = 0.0 if floor is None else float(np.sum(floor ** 2))
        excess = max(excess, (p0 - p1) / max(p0 - f2, 1e-12 * p0) if p0 > 0 else 0.0)
    return Candidate("+".join(names), fit, z, rel, gain, all(_size_ok(fit, n) for n in names), excess)


def _significant(fit: Fit, name: str) -> np.ndarray:
    """Components that differ from null by >= their resolution and by >= 2 x their 95% half-width."""
    k = fit.layout.index(name)
    dev = np.abs(fit.theta[k] - fit.layout.null[k])
    return (dev >= fit.layout.resolution[k]) & (dev >= 2.0 * fit.ci95[k])


def _at_bound(fit: Fit, name: str) -> bool:
    """Does a component sit on a search bound that is not its null value (a runaway fit)?"""
    k = fit.layout.index(name)
    th, lo, hi, null = fit.theta[k], fit.layout.low[k], fit.layout.high[k], fit.layout.null[k]
    tol = 1e-6 * (hi - lo)
    return bool(np.any(((th - lo < tol) & (np.abs(lo - null) > tol)) | ((hi - th < tol) & (np.abs(hi - null) > tol))))


def _size_ok(fit: Fit, name: str) -> bool:
    return bool(np.any(_significant(fit, name))) and not _at_bound(fit, name)


@dataclass
class Selection:
    """The outcome of forward selection."""

    rungs: list[Fit]
    rounds: list[Round] = field(default_factory=list)
    identifiability: dict[str, Identifiability] = field(default_factory=dict)
    ambiguous: list[list[str]] = field(default_factory=list)
    excluded: dict[str, str] = field(default_factory=dict)
    dropped: list[Dropped] = field(default_factory=list)

    @property
    def final(self) -> Fit:
        return self.rungs[-1]


def select_effects(prob: Problem, candidates: list[str], max_effects: int = 3,
                   excluded: Mapping[str, str] | None = None) -> Selection:
    """Forward selection from the base model (see the module docstring for the rule).

    Parameters
    ----------
    prob : the problem
    candidates : catalog effects that may be named
    max_effects : most effects named
    excluded : effects that cannot apply to this log, with why

    Returns
    -------
    Selection with one fitted rung per accepted effect (rung 0 = base model)
    """
    e0 = prob.errors({})
    w = prob.weights(e0)
    current = fit_effects(prob, [], w)
    sel = Selection([current], excluded=dict(excluded or {}))
    pool = [c for c in candidates if c not in sel.excluded]
    for _ in range(max_effects):
        # Structural check only: the current residual still holds every missing effect, so
        # intervals from it would call real effects unidentifiable. The interval test of
        # each candidate is made on its own fit (the size rule), the final one on the
        # final residual.
        scored = {c: score_candidate(prob, current, c, w) for c in pool
                  if c not in current.names and _excited(prob, current, c)}
        rnd = Round(tuple(current.names), {c: s.score() for c, s in scored.items()},
                    tuple(c for c in pool if c not in current.names and c not in scored))
        sel.rounds.append(rnd)
        passing = sorted((s for s in scored.values() if s.passes), key=lambda s: -s.gain)
        if not passing:
            pair = _pair(prob, current, [s for s in scored.values() if s.significant], w)
            if pair is None:
                break
            first, joint = pair
            sel.rounds[-1] = dataclasses.replace(rnd, accepted_pair=tuple(joint.names[-2:]))
            sel.rungs.extend([first.fit, joint])
            current = joint
            w = prob.weights(current.errors)
            if len(current.names) - len(sel.rungs[0].names) >= max_effects:
                break
            continue
        best = passing[0]
        tied = _ties(prob, current, best, passing[1:], w)
        if tied:
            sel.ambiguous.append([best.name] + tied)
            sel.rounds[-1] = dataclasses.replace(rnd, ambiguous=(best.name, *tied))
            break
        current = best.fit
        sel.rungs.append(current)
        current = _prune(prob, sel, current, w)
        w = prob.weights(current.errors)
    final = sel.rungs[-1]
    sel.identifiability = {c: identifiability(prob, final, c) for c in pool if c not in final.names}
    for c in final.names:
        sel.identifiability[c] = _named_identifiability(final, c)
    return sel


def _prune(prob: Problem, sel: Selection, current: Fit, w: np.ndarray) -> Fit:
    """Backward step: drop an earlier effect the newest one made insignificant (stepwise selection).

    A weak look-alike may be accepted first (quadratic for linear drag near the noise) and
    then shrink to nothing once the right effect is in; it is removed and the ladder
    rebuilt without it.
    """
    base = len(sel.rungs[0].names)
    for name in list(current.names[base:-1]):
        if _size_ok(current, name):
            continue
        keep = [n for n in current.names if n != name]
        start = {k: v for k, v in current.effects.items() if k != name}
        current = fit_effects(prob, keep, w, start=start)
        sel.dropped.append(Dropped(name, keep[-1]))
        rebuilt = [sel.rungs[0]]
        for k in range(base + 1, len(keep) + 1):
            rebuilt.append(current if k == len(keep) else
                           fit_effects(prob, keep[:k], w, start={n: current.effects[n] for n in keep[:k]}))
        sel.rungs = rebuilt
    return current


def _pair(prob: Problem, current: Fit, significant: list[Candidate], w: np.ndarray) -> tuple[Candidate, Fit] | None:
    """Two effects that each show significantly but only together explain most of a channel.

    Two real effects of similar size sharing a channel axis (motor lag and rotor inertia in
    yaw) each leave about half the excess: no single one passes the excess rule. A pair is
    accepted when the joint fit explains >= ``EXCESS_ACCEPT`` of the excess, both members
    pass the size rule in it and each adds significantly (held-out) to the other.
    """
    top = sorted(significant, key=lambda s: -s.gain)[:3]
    best: tuple[float, Candidate, Fit] | None = None
    test = prob.split.test
    for i in range(len(top)):
        for j in range(i + 1, len(top)):
            a, b = top[i], top[j]
            joint = fit_effects(prob, current.names + [a.name, b.name], w,
                                start={**a.fit.effects, **b.fit.effects})
            sc = _score(prob, current, joint, [a.name, b.name], w)
            if not (sc.significant and sc.excess >= EXCESS_ACCEPT):
                continue
            za, _ = heldout_gain(a.fit.errors[test], joint.errors[test], w)
            zb, _ = heldout_gain(b.fit.errors[test], joint.errors[test], w)
            if min(za, zb) < Z_ACCEPT:
                continue
            if best is None or sc.gain > best[0]:
                best = (sc.gain, a, joint)
    if best is None:
        return None
    return best[1], best[2]


def _excited(prob: Problem, current: Fit, name: str) -> bool:
    """Does any of the effect's regressors move any channel of this log at all?"""
    layout = ParamLayout([name], prob.tau0)
    base = current.effects
    e0 = current.errors
    for k, s in enumerate(layout.slots):
        th = layout.null.copy()
        th[k] += s.resolution
        e1 = prob.errors({**base, **layout.to_effects(th)})
        if np.any(np.abs(e1 - e0)[prob.split.train] > 1e-12 * (1.0 + np.abs(e0[prob.split.train]))):
            return True
    return False


def _reduced(prob: Problem, current: Fit, cand: Candidate, w: np.ndarray) -> Fit:
    """The candidate refitted with its insignificant components held at null."""
    sig = _significant(cand.fit, cand.name)
    if sig.all():
        return cand.fit
    k = cand.fit.layout.index(cand.name)
    pinned = np.zeros(len(cand.fit.theta), dtype=bool)
    pinned[k[~sig]] = True
    start = cand.fit.layout.to_effects(np.where(pinned, cand.fit.layout.null, cand.fit.theta))
    return fit_effects(prob, cand.fit.names, w, start=start, pinned=pinned)


def _ties(prob: Problem, current: Fit, best: Candidate, others: list[Candidate], w: np.ndarray) -> list[str]:
    """Passing candidates that explain the held-out data as well as ``best`` and add nothing to it.

    Both are compared with their insignificant components held at null, so a look-alike
    is not preferred merely for having fewer noise-fitting components (force_bias x, y
    against thrust_scale in hover).
    """
    test = prob.split.test
    eb = _reduced(prob, current, best, w).errors[test]
    tied = []
    for o in others:
        z, _ = heldout_gain(_reduced(prob, current, o, w).errors[test], eb, w)
        if z >= Z_TIE:
            continue
        both = fit_effects(prob, best.fit.names + [o.name], w, start=best.fit.effects)
        zb, _ = heldout_gain(best.fit.errors[test], both.errors[test], w)
        if zb < Z_ACCEPT:
            tied.append(o.name)
    return tied


def _named_identifiability(fit: Fit, name: str) -> Identifiability:
    k = fit.layout.index(name)
    ci = fit.ci95
    ok = {fit.layout.slots[i].label: bool(ci[i] < fit.layout.slots[i].resolution) for i in k}
    full = np.full(len(fit.theta), np.nan)
    full[k] = ci[k]
    return Identifiability(name, any(ok.values()), ok, fit.layout.to_effects(full)[name], math.nan,
                           "" if all(ok.values()) else "weakly excited components have wide intervals")
