"""The figures of a disturbance fit: RMS before/after, calibration, observer baselines and lags.

Every function takes plain arrays (time-major, (N, 3) per axis) and returns JSON-able values:
lists of per-axis floats, ``None`` where a number is undefined (too few samples, a constant series).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qlog.fit.observers import estimate_lag_s
from qlog.models import BayesianLinearRegression, SparseSpectrumGP

EXPECTED_WITHIN = (0.6827, 0.9545)
"""Fraction of a Gaussian within 1 and 2 standard deviations."""

OBSERVER_NAMES = {"accel": "acceleration disturbance observer / L1 estimate, thesis (2.80)-(2.82)",
                  "angular": "angular-acceleration disturbance observer, thesis (2.84)-(2.85)"}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _axes(a: np.ndarray) -> list[float | None]:
    return [_num(float(v)) for v in np.atleast_1d(a)]


def rms(y: np.ndarray) -> list[float | None]:
    """Per-axis root mean square of (N, k); None for N = 0."""
    y = np.asarray(y, dtype=float)
    if y.shape[0] == 0:
        return [None] * y.shape[1]
    return _axes(np.sqrt(np.mean(y * y, axis=0)))


def split_metrics(y: np.ndarray, pred: np.ndarray) -> dict[str, Any]:
    """RMS disturbance without a model (prediction 0) and after subtracting ``pred`` (thesis Fig. 6.20).

    ``reduction`` is 1 - rms_after / rms_before per axis; ``*_norm`` use the 3-D error magnitude.
    """
    y, pred = np.asarray(y, float), np.asarray(pred, float)
    before, after = rms(y), rms(y - pred)
    red = [None if b in (None, 0.0) or a is None else 1.0 - a / b for b, a in zip(before, after)]
    out: dict[str, Any] = {"n": int(y.shape[0]), "rms_before": before, "rms_after": after, "reduction": red}
    if y.shape[0]:
        nb = float(np.sqrt(np.mean(np.sum(y * y, axis=1))))
        na = float(np.sqrt(np.mean(np.sum((y - pred) ** 2, axis=1))))
        out.update({"rms_before_norm": nb, "rms_after_norm": na,
                    "reduction_norm": 1.0 - na / nb if nb else None})
    return out


def calibration(y: np.ndarray, mean: np.ndarray, std: np.ndarray) -> dict[str, Any]:
    """How the predictive std matches the actual errors, per axis.

    ``within_1sigma`` / ``within_2sigma``: fraction of |y - mean| <= 1 / 2 std (a calibrated Gaussian
    gives :data:`EXPECTED_WITHIN`); ``msse``: mean standardised squared error (1 when calibrated,
    > 1 overconfident); ``mean_std`` and ``rms_error`` side by side.
    """
    y, mean, std = (np.asarray(a, dtype=float) for a in (y, mean, std))
    if y.shape[0] == 0:
        return {"n": 0}
    # a model that is certain (std ~ 0) of a wrong mean has an infinite msse: reported as None, not a warning
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        z = (y - mean) / np.maximum(std, 1e-300)
        msse = np.mean(z * z, axis=0)
    return {"n": int(y.shape[0]), "within_1sigma": _axes(np.mean(np.abs(z) <= 1, axis=0)),
            "within_2sigma": _axes(np.mean(np.abs(z) <= 2, axis=0)),
            "expected_within": list(EXPECTED_WITHIN), "msse": _axes(msse),
            "mean_std": _axes(np.mean(std, axis=0)), "rms_error": rms(y - mean)}


def runs(mask: np.ndarray) -> list[slice]:
    """Contiguous runs of True in a boolean (N,) mask."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def lag_ms(t_s: np.ndarray, y: np.ndarray, est: np.ndarray, mask: np.ndarray,
           max_lag_s: float = 1.5) -> list[float | None]:
    """Per-axis delay of ``est`` behind ``y`` in ms, cross-correlation over each contiguous run of ``mask``
    at least 4 ``max_lag_s`` long, averaged weighted by run length (positive: the estimate lags)."""
    out = []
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
    return out


def hyperparameters(model: Any) -> dict[str, Any]:
    """JSON-able fitted hyperparameters (and the linear model's coefficients)."""
    if isinstance(model, SparseSpectrumGP):
        res = getattr(model, "optimizer_results_", None)
        lml = float(model.log_marginal_likelihood_)
        return {"n_features": int(model.omega_.shape[0]), "length_scales": _axes(model.length_scales_),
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


def build_report(Ts: Sequence[Any], masks: Sequence[tuple[np.ndarray, np.ndarray]], preds: Sequence[Any],
                 obs: Sequence[Any], mdl: Any, spec: Any, model: str, names: Sequence[str], split: dict[str, Any],
                 seed: int, topts: Mapping[str, Any], max_lag_s: float, vehicle: str | None) -> dict[str, Any]:
    """The JSON-able figures of :func:`qlog.fit.pipeline.fit_flights` (every number on the hold-out unless under
    ``train``): per flight Targets, (train, hold-out) masks, (mean, std) predictions, (estimate on the
    target grid, ObserverResult) or (None, None)."""
    T0 = Ts[0]
    ys = [T.y for T in Ts]
    tr, ho = [m[0] for m in masks], [m[1] for m in masks]
    means, stds = [p[0] for p in preds], [p[1] for p in preds]
    out: dict[str, Any] = {
        "target": T0.kind, "model": model, "unit": T0.unit, "frame": T0.frame,
        "features": list(spec.quantities), "columns": spec.names,
        "vehicle": vehicle, "seed": int(seed), "split": split,
        "flights": [{"name": n, "n_samples": T.n, "n_train": int(a.sum()), "n_holdout": int(b.sum()),
                     "t_range_s": [float(T.t_s[0]), float(T.t_s[-1])] if T.n else None,
                     "holdout_rms_before": rms(T.y[b]), "holdout_rms_after": rms(T.y[b] - m[b])}
                    for n, T, a, b, m in zip(names, Ts, tr, ho, means)],
        "train": split_metrics(_cat(ys, tr), _cat(means, tr)),
        "holdout": split_metrics(_cat(ys, ho), _cat(means, ho)),
        "hyperparameters": hyperparameters(mdl),
        "target_construction": dict(T0.method), "target_options": {k: v for k, v in topts.items()},
    }
    out["train"]["label"] = "train (not held out)"
    out["calibration"] = calibration(_cat(ys, ho), _cat(means, ho), _cat(stds, ho))
    if len({str(sorted(T.method.items())) for T in Ts}) > 1:
        out["target_construction_per_flight"] = [dict(T.method) for T in Ts]
    has_obs = all(o[0] is not None for o in obs)
    base: dict[str, Any] = {"no_model": {"rms_error": out["holdout"]["rms_before"]},
                            "model": {"rms_error": out["holdout"]["rms_after"]}}
    base["model"]["lag_ms"] = lags_ms(Ts, means, ho, max_lag_s)
    if has_obs and out["holdout"]["n"]:
        est = [o[0] for o in obs]
        r0 = obs[0][1]
        base["observer"] = {"kind": OBSERVER_NAMES[T0.kind], "gains": dict(r0.gains),
                            "euler_substeps": int(max(o[1].substeps for o in obs)),
                            "rms_error": rms(_cat(ys, ho) - _cat(est, ho)),
                            "lag_ms": lags_ms(Ts, est, ho, max_lag_s)}
    else:
        base["observer"] = None
        base["observer_unavailable"] = "the flight has no stream the observer needs (velocity for accel)"
    base["lag_definition"] = (f"cross-correlation peak of the estimate against the measured disturbance on "
                              f"each contiguous hold-out run >= {4 * max_lag_s:g} s, |lag| <= "
                              f"{max_lag_s:g} s; positive = the estimate lags")
    out["baselines"] = base
    return out


def lags_ms(Ts: Sequence[Any], est: Sequence[np.ndarray], masks: Sequence[np.ndarray],
            max_lag_s: float) -> list[float | None]:
    """Per-axis :func:`lag_ms` over several flights, weighted by their hold-out sizes."""
    vals = [lag_ms(T.t_s, T.y, e, m, max_lag_s) for T, e, m in zip(Ts, est, masks)]
    w = [int(m.sum()) for m in masks]
    out = []
    for ax in range(3):
        pairs = [(v[ax], n) for v, n in zip(vals, w) if v[ax] is not None]
        out.append(sum(v * n for v, n in pairs) / sum(n for _, n in pairs) if pairs else None)
    return out
