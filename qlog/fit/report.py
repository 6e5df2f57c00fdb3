"""The figures of a disturbance fit: RMS before/after, calibration, observer baselines and lags.

Every function takes plain arrays (time-major, (N, 3) per axis) and returns typed, frozen
records (:class:`FitReport` and its parts) whose ``to_dict()`` is the JSON of ``qlog fit``:
per-axis values are tuples of floats, ``None`` where a number is undefined (too few samples,
a constant series).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.dynamics.targets import Targets
from qlog.fit.observers import ObserverResult, estimate_lag_s
from qlog.models import BayesianLinearRegression, FeatureSpec, SparseSpectrumGP

__all__ = ["SCHEMA_VERSION", "ApplyReport", "Baselines", "Calibration", "FitReport", "FlightMetrics", "ObserverBaseline",
           "SplitInfo", "SplitMetrics", "build_report", "calibration", "hyperparameters", "lag_ms", "lags_ms",
           "rms", "split_metrics"]

SCHEMA_VERSION = 1
"""Version of the JSON layout of ``qlog fit`` (``"schema_version"``)."""

Axes = tuple[float | None, ...]
"""One value per axis (None where undefined)."""

EXPECTED_WITHIN = (0.6827, 0.9545)
"""Fraction of a Gaussian within 1 and 2 standard deviations."""

OBSERVER_NAMES = {"accel": "acceleration disturbance observer / L1 estimate, thesis (2.80)-(2.82)",
                  "angular": "angular-acceleration disturbance observer, thesis (2.84)-(2.85)"}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _axes(a: np.ndarray) -> Axes:
    return tuple(_num(float(v)) for v in np.atleast_1d(a))


def rms(y: np.ndarray) -> Axes:
    """Per-axis root mean square of (N, k); None for N = 0."""
    y = np.asarray(y, dtype=float)
    if y.shape[0] == 0:
        return (None,) * y.shape[1]
    return _axes(np.sqrt(np.mean(y * y, axis=0)))


@dataclass(frozen=True)
class SplitMetrics:
    """RMS disturbance without a model and after it, per axis and as 3-D norms (None when n = 0)."""

    n: int
    rms_before: Axes
    rms_after: Axes
    reduction: Axes
    rms_before_norm: float | None = None
    rms_after_norm: float | None = None
    reduction_norm: float | None = None
    label: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"n": self.n, "rms_before": list(self.rms_before), "rms_after": list(self.rms_after),
                               "reduction": list(self.reduction)}
        if self.n:
            out.update({"rms_before_norm": self.rms_before_norm, "rms_after_norm": self.rms_after_norm,
                        "reduction_norm": self.reduction_norm})
        if self.label is not None:
            out["label"] = self.label
        return out


def split_metrics(y: np.ndarray, pred: np.ndarray, label: str | None = None) -> SplitMetrics:
    """RMS disturbance without a model (prediction 0) and after subtracting ``pred`` (thesis Fig. 6.20).

    ``reduction`` is 1 - rms_after / rms_before per axis; ``*_norm`` use the 3-D error magnitude.
    """
    y, pred = np.asarray(y, float), np.asarray(pred, float)
    before, after = rms(y), rms(y - pred)
    red = tuple(None if b is None or b == 0.0 or a is None else 1.0 - a / b for b, a in zip(before, after))
    if not y.shape[0]:
        return SplitMetrics(0, before, after, red, label=label)
    nb = float(np.sqrt(np.mean(np.sum(y * y, axis=1))))
    na = float(np.sqrt(np.mean(np.sum((y - pred) ** 2, axis=1))))
    return SplitMetrics(int(y.shape[0]), before, after, red, nb, na, 1.0 - na / nb if nb else None, label)


@dataclass(frozen=True)
class Calibration:
    """How the predictive std matches the actual errors, per axis (see :func:`calibration`); only ``n``
    when nothing is held out."""

    n: int
    within_1sigma: Axes = ()
    within_2sigma: Axes = ()
    msse: Axes = ()
    mean_std: Axes = ()
    rms_error: Axes = ()

    def to_dict(self) -> dict[str, Any]:
        if self.n == 0:
            return {"n": 0}
        return {"n": self.n, "within_1sigma": list(self.within_1sigma), "within_2sigma": list(self.within_2sigma),
                "expected_within": list(EXPECTED_WITHIN), "msse": list(self.msse),
                "mean_std": list(self.mean_std), "rms_error": list(self.rms_error)}


def calibration(y: np.ndarray, mean: np.ndarray, std: np.ndarray) -> Calibration:
    """How the predictive std matches the actual errors, per axis.

    ``within_1sigma`` / ``within_2sigma``: fraction of |y - mean| <= 1 / 2 std (a calibrated Gaussian
    gives :data:`EXPECTED_WITHIN`); ``msse``: mean standardised squared error (1 when calibrated,
    > 1 overconfident); ``mean_std`` and ``rms_error`` side by side.
    """
    y, mean, std = (np.asarray(a, dtype=float) for a in (y, mean, std))
    if y.shape[0] == 0:
        return Calibration(0)
    # a model that is certain (std ~ 0) of a wrong mean has an infinite msse: reported as None, not a warning
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        z = (y - mean) / np.maximum(std, 1e-300)
        msse = np.mean(z * z, axis=0)
    return Calibration(int(y.shape[0]), _axes(np.mean(np.abs(z) <= 1, axis=0)), _axes(np.mean(np.abs(z) <= 2, axis=0)),
                       _axes(msse), _axes(np.mean(std, axis=0)), rms(y - mean))


def runs(mask: np.ndarray) -> list[slice]:
    """Contiguous runs of True in a boolean (N,) mask."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def lag_ms(t_s: np.ndarray, y: np.ndarray, est: np.ndarray, mask: np.ndarray,
           max_lag_s: float = 1.5) -> Axes:
    """Per-axis delay of ``est`` behind ``y`` in ms, cross-correlation over each contiguous run of ``mask``
    at least 4 ``max_lag_s`` long, averaged weighted by run length (positive: the estimate lags)."""
    out: list[float | None] = []
    for ax in range(y.shape[1]):
        num = den = 0.0
        for r in runs(mask):
            t = t_s[r]
            if t.size < 16 or t[-1] - t[0] < 4 * max_lag_s:
                continue
            lag = estimate_lag_s(t, y[r, ax], est[r, ax], max_lag_s)
            if math.isfinite(lag):
                num += lag * t.size
                den += t.size
        out.append(1e3 * num / den if den else None)
    return tuple(out)


def hyperparameters(model: Any) -> dict[str, Any]:
    """JSON-able fitted hyperparameters (and the linear model's coefficients)."""
    if isinstance(model, SparseSpectrumGP):
        res = getattr(model, "optimizer_results_", None)
        lml = float(model.log_marginal_likelihood_)
        return {"n_features": int(model.omega_.shape[0]), "length_scales": list(_axes(model.length_scales_)),
                "sigma_f": float(model.sigma_f_), "sigma_n": float(model.sigma_n_),
                "optimized": bool(res), "n_starts": len(res) if res else 0,
                "log_marginal_likelihood": _num(lml), "random_state": int(model.random_state)}
    if isinstance(model, BayesianLinearRegression):
        return {"alpha": float(model.alpha), "fit_intercept": bool(model.fit_intercept),
                "coef": np.atleast_2d(model.coef_).tolist(),
                "coef_stderr": np.atleast_2d(model.coef_stderr_).tolist(),
                "intercept": np.atleast_1d(model.intercept_).tolist(),
                "intercept_stderr": np.atleast_1d(model.intercept_stderr_).tolist(),
                "sigma_n": np.atleast_1d(model.sigma_n_).tolist(), "dof": float(model.dof_)}
    raise TypeError(f"unknown model type {type(model).__name__}")


def _cat(parts: Sequence[np.ndarray], masks: Sequence[np.ndarray]) -> np.ndarray:
    """The masked rows of each part, stacked."""
    return np.vstack([p[m] for p, m in zip(parts, masks)])


@dataclass(frozen=True)
class SplitInfo:
    """How the samples were split: ``mode`` "last" / "blocks" / "whole flights"."""

    mode: str
    holdout: float | None
    block_s: float | None
    guard_s: float
    holdout_flights: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "holdout": self.holdout, "block_s": self.block_s, "guard_s": self.guard_s,
                "holdout_flights": list(self.holdout_flights)}


@dataclass(frozen=True)
class FlightMetrics:
    """One flight's sample counts, time range (s) and hold-out RMS before / after the model."""

    name: str
    n_samples: int
    n_train: int
    n_holdout: int
    t_range_s: tuple[float, float] | None
    holdout_rms_before: Axes
    holdout_rms_after: Axes

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "n_samples": self.n_samples, "n_train": self.n_train, "n_holdout": self.n_holdout,
                "t_range_s": None if self.t_range_s is None else list(self.t_range_s),
                "holdout_rms_before": list(self.holdout_rms_before), "holdout_rms_after": list(self.holdout_rms_after)}


@dataclass(frozen=True)
class ObserverBaseline:
    """The replayed disturbance observer on the hold-out: its RMS error and lag (ms) per axis."""

    kind: str
    gains: Mapping[str, Any]
    euler_substeps: int
    rms_error: Axes
    lag_ms: Axes

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "gains": dict(self.gains), "euler_substeps": self.euler_substeps,
                "rms_error": list(self.rms_error), "lag_ms": list(self.lag_ms)}


@dataclass(frozen=True)
class Baselines:
    """Hold-out RMS error of no model, the model and the observer (None when the flight lacks its
    inputs), with the lags of the model and the observer."""

    no_model_rms_error: Axes
    model_rms_error: Axes
    model_lag_ms: Axes
    observer: ObserverBaseline | None
    lag_definition: str

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"no_model": {"rms_error": list(self.no_model_rms_error)},
                               "model": {"rms_error": list(self.model_rms_error), "lag_ms": list(self.model_lag_ms)},
                               "observer": None if self.observer is None else self.observer.to_dict()}
        if self.observer is None:
            out["observer_unavailable"] = "the flight has no stream the observer needs (velocity for accel)"
        out["lag_definition"] = self.lag_definition
        return out


@dataclass(frozen=True)
class FitReport:
    """The figures of :func:`qlog.fit.pipeline.fit_flights` (every number on the hold-out unless under ``train``).

    Attributes
    ----------
    target : "accel" (m/s^2) or "angular" (rad/s^2);  unit, frame : of the target
    model : "linear" or "ssgpr";  features : input quantities;  columns : input column names
    vehicle : the vehicle's name or None;  seed : SSGPR seed
    split : how train and hold-out were chosen;  flights : per flight
    train, holdout : RMS before / after on each part;  calibration : of the hold-out predictive std
    hyperparameters : the fitted model's (and a linear model's coefficients)
    target_construction : how the first flight's target was built (:attr:`Targets.method`)
    target_options : the options passed to the target construction
    target_construction_per_flight : every flight's, when they differ (else None)
    baselines : no model, the model and the replayed observer
    """

    target: str
    model: str
    unit: str
    frame: str
    features: tuple[str, ...]
    columns: tuple[str, ...]
    vehicle: str | None
    seed: int
    split: SplitInfo
    flights: tuple[FlightMetrics, ...]
    train: SplitMetrics
    holdout: SplitMetrics
    hyperparameters: Mapping[str, Any]
    target_construction: Mapping[str, Any]
    target_options: Mapping[str, Any]
    calibration: Calibration
    target_construction_per_flight: tuple[Mapping[str, Any], ...] | None
    baselines: Baselines

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able figures (a deep copy; without ``schema_version``, which the command's output adds)."""
        out: dict[str, Any] = {
            "target": self.target, "model": self.model, "unit": self.unit, "frame": self.frame,
            "features": list(self.features), "columns": list(self.columns), "vehicle": self.vehicle,
            "seed": self.seed, "split": self.split.to_dict(), "flights": [f.to_dict() for f in self.flights],
            "train": self.train.to_dict(), "holdout": self.holdout.to_dict(),
            "hyperparameters": dict(self.hyperparameters), "target_construction": dict(self.target_construction),
            "target_options": dict(self.target_options), "calibration": self.calibration.to_dict(),
        }
        if self.target_construction_per_flight is not None:
            out["target_construction_per_flight"] = [dict(m) for m in self.target_construction_per_flight]
        out["baselines"] = self.baselines.to_dict()
        return copy.deepcopy(out)


@dataclass(frozen=True)
class ApplyReport:
    """A saved model evaluated on other flights (:func:`qlog.fit.pipeline.apply_model`): RMS disturbance
    before and after per flight (``flights``: (name, metrics)) and pooled, and the calibration."""

    target: str
    model: str
    unit: str
    frame: str
    flights: tuple[tuple[str, SplitMetrics], ...]
    pooled: SplitMetrics
    calibration: Calibration
    target_construction: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """``{"target", "model", "unit", "frame", "flights": [{"name", "n", "rms_before", ...}], "all",
        "calibration", "target_construction", "schema_version"}`` (a deep copy)."""
        return copy.deepcopy({
            "target": self.target, "model": self.model, "unit": self.unit, "frame": self.frame,
            "flights": [{"name": n, **m.to_dict()} for n, m in self.flights], "all": self.pooled.to_dict(),
            "calibration": self.calibration.to_dict(), "target_construction": dict(self.target_construction),
            "schema_version": SCHEMA_VERSION})


Prediction = tuple[np.ndarray, np.ndarray]
"""A model's predictive (mean, std), each (N, 3)."""


def build_report(Ts: Sequence[Targets], masks: Sequence[tuple[np.ndarray, np.ndarray]],
                 preds: Sequence[Prediction], obs: Sequence[tuple[np.ndarray | None, ObserverResult | None]],
                 mdl: Any, spec: FeatureSpec, model: str, names: Sequence[str], split: SplitInfo,
                 seed: int, topts: Mapping[str, Any], max_lag_s: float, vehicle: str | None) -> FitReport:
    """The figures of :func:`qlog.fit.pipeline.fit_flights` from, per flight: Targets, (train, hold-out)
    masks, (mean, std) predictions, (estimate on the target grid, ObserverResult) or (None, None)."""
    T0 = Ts[0]
    ys = [T.y for T in Ts]
    tr, ho = [m[0] for m in masks], [m[1] for m in masks]
    means, stds = [p[0] for p in preds], [p[1] for p in preds]
    flights = tuple(FlightMetrics(n, T.n, int(a.sum()), int(b.sum()),
                                  (float(T.t_s[0]), float(T.t_s[-1])) if T.n else None,
                                  rms(T.y[b]), rms(T.y[b] - m[b]))
                    for n, T, a, b, m in zip(names, Ts, tr, ho, means))
    holdout = split_metrics(_cat(ys, ho), _cat(means, ho))
    per_flight = (tuple(dict(T.method) for T in Ts) if len({str(sorted(T.method.items())) for T in Ts}) > 1
                  else None)
    observer = None
    ests = [o[0] for o in obs]
    results = [o[1] for o in obs]
    if all(e is not None for e in ests) and holdout.n:
        est = [e for e in ests if e is not None]
        res = [r for r in results if r is not None]
        observer = ObserverBaseline(OBSERVER_NAMES[T0.kind], dict(res[0].gains), int(max(r.substeps for r in res)),
                                    rms(_cat(ys, ho) - _cat(est, ho)), lags_ms(Ts, est, ho, max_lag_s))
    base = Baselines(holdout.rms_before, holdout.rms_after, lags_ms(Ts, means, ho, max_lag_s), observer,
                     f"cross-correlation peak of the estimate against the measured disturbance on "
                     f"each contiguous hold-out run >= {4 * max_lag_s:g} s, |lag| <= "
                     f"{max_lag_s:g} s; positive = the estimate lags")
    return FitReport(
        target=T0.kind, model=model, unit=T0.unit, frame=T0.frame, features=tuple(spec.quantities),
        columns=tuple(spec.names), vehicle=vehicle, seed=int(seed), split=split, flights=flights,
        train=split_metrics(_cat(ys, tr), _cat(means, tr), label="train (not held out)"), holdout=holdout,
        hyperparameters=hyperparameters(mdl), target_construction=dict(T0.method),
        target_options={k: v for k, v in topts.items()}, calibration=calibration(_cat(ys, ho), _cat(means, ho),
                                                                                  _cat(stds, ho)),
        target_construction_per_flight=per_flight, baselines=base)


def lags_ms(Ts: Sequence[Targets], est: Sequence[np.ndarray], masks: Sequence[np.ndarray],
            max_lag_s: float) -> Axes:
    """Per-axis :func:`lag_ms` over several flights, weighted by their hold-out sizes."""
    vals = [lag_ms(T.t_s, T.y, e, m, max_lag_s) for T, e, m in zip(Ts, est, masks)]
    w = [int(m.sum()) for m in masks]
    out: list[float | None] = []
    for ax in range(3):
        pairs = [(v, n) for vs, n in zip(vals, w) if (v := vs[ax]) is not None]
        out.append(sum(v * n for v, n in pairs) / sum(n for _, n in pairs) if pairs else None)
    return tuple(out)
