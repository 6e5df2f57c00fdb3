"""Fitting effect sets on the time-blocked split: the problem, bounded Gauss-Newton, intervals.

:class:`Problem` holds the measured channels stacked as (rows, channel axes), the model and
the split; :func:`fit_effects` fits the parameters of a set of catalog effects jointly on the
training blocks (bounded Gauss-Newton in resolution units; one exact step when every
parameter enters linearly), and the covariance is HAC (Newey-West, Bartlett window twice the
residual's integrated autocorrelation time) so coloured residuals give honest intervals.
:func:`identifiability` asks the same of an effect not (yet) in the model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import lsq_linear

from qlog.effects import EFFECTS
from qlog.gap.model import GapModel, ParamLayout, merge_effects
from qlog.gap.stats import hac_covariance, integrated_time

__all__ = ["Fit", "Identifiability", "Problem", "Split", "blocked_split", "fit_effects", "identifiability"]

NONLINEAR_GRID = {"motor_lag": np.array([0.0, 0.005, 0.01, 0.02, 0.03, 0.045, 0.065, 0.09, 0.13, 0.2]),
                  "time_offset": np.array([-0.1, -0.06, -0.035, -0.02, -0.01, 0.0, 0.01, 0.02, 0.035, 0.06, 0.1])}
_CENTRAL = {"motor_lag": 0.002, "time_offset": 0.002, "inertia_error": 0.01}
NONLINEAR = frozenset(_CENTRAL)
"""Effects whose parameters enter the predictions nonlinearly (iterated Gauss-Newton)."""


@dataclass(frozen=True)
class Split:
    """Time-blocked train / held-out rows of the analysis grid.

    train, test : (Na,) bool;  blocks : [(t_start_s, t_end_s, held_out)]
    """

    train: np.ndarray
    test: np.ndarray
    blocks: list[tuple[float, float, bool]]


def blocked_split(t_s: np.ndarray, mask: np.ndarray, holdout: float = 0.3, guard_s: float = 0.3) -> Split:
    """Contiguous blocks, a ``holdout`` share of them held out, spread evenly through the flight.

    Rows within ``guard_s`` of a train/test boundary belong to neither set, so the low-pass
    cannot leak training samples into held-out ones.
    """
    if not 0.05 <= holdout <= 0.7:
        raise ValueError(f"holdout must be in [0.05, 0.7], got {holdout}")
    idx = np.flatnonzero(mask)
    t0, t1 = float(t_s[idx[0]]), float(t_s[idx[-1]])
    n_b = int(np.clip(round((t1 - t0) / 3.0), 10, 60))
    edges = np.linspace(t0, t1 + 1e-9, n_b + 1)
    held = [math.floor((i + 1) * holdout + 1e-9) > math.floor(i * holdout + 1e-9) for i in range(n_b)]
    blk = np.clip(np.searchsorted(edges, t_s, side="right") - 1, 0, n_b - 1)
    test = mask & np.array(held)[blk]
    train = mask & ~np.array(held)[blk]
    for i in range(1, n_b):
        if held[i] != held[i - 1]:
            near = np.abs(t_s - edges[i]) < guard_s
            train &= ~near
            test &= ~near
    return Split(train, test, [(float(edges[i]), float(edges[i + 1]), bool(held[i])) for i in range(n_b)])


class Problem:
    """Measured channels, the model and the split: errors, weights and fits of effect sets."""

    def __init__(self, model: GapModel, base_effects: Mapping[str, Mapping[str, Any]], tau0_s: float,
                 split: Split) -> None:
        self.model = model
        self.base = {k: dict(v) for k, v in base_effects.items()}
        self.tau0 = float(tau0_s)
        self.split = split
        self.channels = model.prep.channels
        self.y = np.concatenate([model.prep.measured[c] for c in self.channels], axis=1)
        self._cache: dict[tuple, np.ndarray] = {}
        self._cache_size = int(np.clip(4e8 / max(self.y.nbytes, 1), 16, 400))

    def columns(self, channels) -> np.ndarray:
        """Column indices of the stacked (channel, axis) matrix for the given channels."""
        return np.array([3 * i + k for i, c in enumerate(self.channels) if c in channels for k in range(3)], dtype=int)

    def errors(self, effects: Mapping[str, Mapping[str, Any]]) -> np.ndarray:
        """Prediction minus measurement, (Na, 3 n_channels), for base + ``effects`` (cached)."""
        key = self._key(effects)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        pred = self.model.predict(merge_effects(self.base, effects), self.tau0)
        out = np.concatenate([pred[c] for c in self.channels], axis=1) - self.y
        out.setflags(write=False)
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = out
        return out

    def _key(self, effects: Mapping[str, Mapping[str, Any]]) -> tuple:
        """Canonical model key: effects at their null value are the same model as without them."""
        items = []
        for name in sorted(effects):
            spec = EFFECTS[name]
            vals = []
            for pname in spec.params:
                v = np.ravel(np.asarray(effects[name][pname], dtype=float))
                null = spec.null[pname]
                vals.append(tuple(np.round(v, 12)))
                if null is None:
                    null = self.tau0
                if not np.allclose(v, null, rtol=0.0, atol=1e-15):
                    break
            else:
                continue
            items.append((name, tuple(tuple(np.round(np.ravel(np.asarray(effects[name][p], dtype=float)), 12))
                                      for p in spec.params)))
        return tuple(items)

    def weights(self, errors: np.ndarray) -> np.ndarray:
        """1 / training variance per column (feasible GLS)."""
        var = np.mean(errors[self.split.train] ** 2, axis=0)
        return 1.0 / np.maximum(var, 1e-12 * max(float(var.max()), 1e-30))


@dataclass
class Fit:
    """A fitted effect set: parameters, training covariance and the errors on every row."""

    layout: ParamLayout
    theta: np.ndarray
    errors: np.ndarray
    cov: np.ndarray
    tau_int: float
    weights: np.ndarray
    iterations: int = 0

    @property
    def names(self) -> list[str]:
        return self.layout.names

    @property
    def effects(self) -> dict[str, dict[str, Any]]:
        return self.layout.to_effects(self.theta)

    @property
    def ci95(self) -> np.ndarray:
        return 1.96 * np.sqrt(np.clip(np.diag(self.cov), 0.0, None)) if len(self.theta) else np.zeros(0)

    def ci95_effects(self) -> dict[str, dict[str, Any]]:
        return self.layout.to_effects(self.ci95)

    def loss(self, rows: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Per-row weighted squared error summed over columns."""
        return (self.errors[rows] ** 2 * weights).sum(axis=1)


def _jacobian(prob: Problem, layout: ParamLayout, theta: np.ndarray, e0: np.ndarray,
              free: np.ndarray | None = None) -> np.ndarray:
    """d(errors)/d(theta) by finite differences, (Na, C, p); exact for the multilinear
    parameters, central differences for the nonlinear ones; columns not ``free`` are zero."""
    cols = []
    for k, s in enumerate(layout.slots):
        if free is not None and not free[k]:
            cols.append(np.zeros_like(e0))
            continue
        h = _CENTRAL.get(s.effect)
        if h is not None and theta[k] - h >= s.low:
            tp, tm = theta.copy(), theta.copy()
            tp[k] += h
            tm[k] -= h
            cols.append((prob.errors(layout.to_effects(tp)) - prob.errors(layout.to_effects(tm))) / (2 * h))
        else:
            h = h or s.resolution
            tp = theta.copy()
            tp[k] += h
            cols.append((prob.errors(layout.to_effects(tp)) - e0) / h)
    return np.stack(cols, axis=-1) if cols else np.zeros(e0.shape + (0,))


def _cost(e: np.ndarray, rows: np.ndarray, w: np.ndarray) -> float:
    return float(np.sum(e[rows] ** 2 * w))


def _gn_step(prob: Problem, layout: ParamLayout, theta: np.ndarray, e0: np.ndarray, w: np.ndarray,
             rows: np.ndarray, free: np.ndarray | None = None, jac: np.ndarray | None = None) -> np.ndarray:
    """One bounded Gauss-Newton step (in resolution units).

    The tall weighted system is reduced to its p x p Cholesky factor R (R^T R = A^T A,
    R^T c = A^T b), the same bounded least-squares problem up to a constant.
    """
    jac = _jacobian(prob, layout, theta, e0, free) if jac is None else jac
    res = layout.resolution
    jr = jac[rows]
    ata = np.einsum("tcp,c,tcq->pq", jr, w, jr, optimize=True) * np.outer(res, res)
    atb = -np.einsum("tcp,c,tc->p", jr, w, e0[rows], optimize=True) * res
    lo, hi = (layout.low - theta) / res, (layout.high - theta) / res
    if free is not None:
        lo, hi = np.where(free, lo, 0.0), np.where(free, hi, 0.0)
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
    ridge = 1e-12 * max(float(np.trace(ata)), 1e-300)
    r = np.linalg.cholesky(ata + ridge * np.eye(len(theta))).T
    c = np.linalg.solve(r.T, atb)
    hi = np.maximum(hi, lo + 1e-12)
    z = lsq_linear(r, c, bounds=(lo, hi), method="bvls").x
    if free is not None:
        z = np.where(free, z, 0.0)
    return z * res


def fit_effects(prob: Problem, names: list[str], weights: np.ndarray,
                start: Mapping[str, Mapping[str, Any]] | None = None, max_iter: int = 15,
                pinned: np.ndarray | None = None) -> Fit:
    """Fit the parameters of ``names`` jointly on the training rows (bounded Gauss-Newton).

    Nonlinear parameters (motor_lag tau, time_offset delay) without a start value are first
    located on a grid, the other parameters solved at each grid point. ``pinned`` (bool per
    component) holds components at their start value.
    """
    layout = ParamLayout(names, prob.tau0)
    rows = prob.split.train
    theta = layout.from_effects(start or {})
    free_all = None if pinned is None else ~np.asarray(pinned, dtype=bool)
    if len(layout) == 0:
        e = prob.errors({})
        return Fit(layout, theta, e, np.zeros((0, 0)), integrated_time(e[rows] * np.sqrt(weights)), weights)
    for name, grid in NONLINEAR_GRID.items():
        if name in names and not (start and name in start):
            k = int(layout.index(name)[0])
            best = (math.inf, theta[k])
            for g in grid:
                if not layout.slots[k].low <= g <= layout.slots[k].high:
                    continue
                th = theta.copy()
                th[k] = g
                free = np.ones(len(th), dtype=bool) if free_all is None else free_all.copy()
                free[k] = False
                e0 = prob.errors(layout.to_effects(th))
                th = np.clip(th + _gn_step(prob, layout, th, e0, weights, rows, free), layout.low, layout.high)
                c = _cost(prob.errors(layout.to_effects(th)), rows, weights)
                if c < best[0]:
                    best = (c, g)
            theta[k] = best[1]
    e = prob.errors(layout.to_effects(theta))
    if not set(names) & NONLINEAR:
        # Linear in every parameter: one bounded least-squares step is the solution and the
        # Jacobian does not change with it.
        jac = _jacobian(prob, layout, theta, e)
        theta = np.clip(theta + _gn_step(prob, layout, theta, e, weights, rows, free_all, jac), layout.low, layout.high)
        e = prob.errors(layout.to_effects(theta))
        cov, tau_int = _covariance(prob, layout, theta, e, weights, jac)
        return Fit(layout, theta, e, cov, tau_int, weights, 1)
    cost = _cost(e, rows, weights)
    it = 0
    for it in range(1, max_iter + 1):
        step = _gn_step(prob, layout, theta, e, weights, rows, free_all)
        alpha, improved = 1.0, False
        for _ in range(6):
            th = np.clip(theta + alpha * step, layout.low, layout.high)
            e_new = prob.errors(layout.to_effects(th))
            c_new = _cost(e_new, rows, weights)
            if c_new <= cost:
                theta, e, improved = th, e_new, cost - c_new > 1e-10 * cost
                cost = c_new
                break
            alpha *= 0.5
        if not improved or np.max(np.abs(alpha * step) / layout.resolution) < 1e-3:
            break
    cov, tau_int = _covariance(prob, layout, theta, e, weights)
    return Fit(layout, theta, e, cov, tau_int, weights, it)


def _covariance(prob: Problem, layout: ParamLayout, theta: np.ndarray, e: np.ndarray,
                w: np.ndarray, jac: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """HAC (Newey-West) covariance on the training rows; bandwidth 2 x the residual's tau_int."""
    rows = prob.split.train
    sw = np.sqrt(w)
    er = e[rows] * sw
    tau_int = integrated_time(er)
    jac = (_jacobian(prob, layout, theta, e) if jac is None else jac)[rows] * sw[None, :, None]
    cov, _ = hac_covariance(jac, er, math.ceil(2.0 * tau_int))
    return cov, tau_int


@dataclass
class Identifiability:
    """Can the flight determine an effect's components? ci95 vs resolution, information conditioning."""

    name: str
    identifiable: bool
    components: dict[str, bool]
    ci95_expected: dict[str, Any]
    condition_number: float
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"identifiable": self.identifiable, "components": self.components,
                "ci95_expected": self.ci95_expected, "condition_number": _finite(self.condition_number),
                "reason": self.reason, "reveal": EFFECTS[self.name].reveal}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def identifiability(prob: Problem, current: Fit, name: str) -> Identifiability:
    """Expected 95% half-widths of ``name``'s components given the current model and residual.

    The information matrix is the one of the joint fit (current effects + the candidate)
    at the candidate's null value, with the current residual's autocorrelation (HAC).
    A component is identifiable when its half-width is below the catalog resolution.
    """
    spec = EFFECTS[name]
    layout = ParamLayout(current.names + [name], prob.tau0)
    theta = np.concatenate([current.theta, ParamLayout([name], prob.tau0).null])
    rows = prob.split.train
    sw = np.sqrt(current.weights)
    jac = _jacobian(prob, layout, theta, current.errors)[rows] * sw[None, :, None]
    k = layout.index(name)
    labels = [layout.slots[i].label for i in k]
    jn = jac.reshape(-1, len(theta))
    scale = np.sqrt(np.sum(jn ** 2, axis=0))
    if np.all(scale[k] < 1e-12 * max(float(scale.max()), 1e-30)) or np.all(scale[k] == 0):
        missing = [c for c in spec.channels if c not in prob.channels]
        if "translational" in missing:
            why = "needs odometry (velocity and attitude); this log has none"
        elif missing:
            why = f"this log has no {' / '.join(missing)} channel"
        else:
            why = "the flight does not excite it at all"
        return Identifiability(name, False, {lb: False for lb in labels}, {p: None for p in spec.params}, math.inf, why)
    er = current.errors[rows] * sw
    cov, _ = hac_covariance(jac, er, math.ceil(2.0 * current.tau_int))
    ci = 1.96 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    nz = scale > 0
    hn = (jn[:, nz] / scale[nz]).T @ (jn[:, nz] / scale[nz])
    ev = np.linalg.eigvalsh(hn)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else math.inf
    res = layout.resolution
    ok = {layout.slots[i].label: bool(ci[i] < res[i]) for i in k}
    full = np.full(len(theta), np.nan)
    full[k] = ci[k]
    ci_e = layout.to_effects(full)[name]
    ident = any(ok.values())
    reason = "" if ident else "95% interval wider than the resolution " + \
        ", ".join(f"{p} {spec.resolution[p]:g} {spec.params[p].unit}" for p in spec.params)
    return Identifiability(name, ident, ok, ci_e, cond, reason)


