"""Fit a disturbance model to flights and validate it honestly (the library behind ``qlog fit``).

Targets come from :mod:`qlog.dynamics.targets`; models from :mod:`qlog.models`. Validation is
time-blocked, never random samples of one time series: the last ``holdout`` fraction of every
flight (``holdout_mode="last"``), every k-th block of ``block_s`` seconds (``"blocks"``), or whole
flights (``holdout_flights``). Training samples within ``guard_s`` of a held-out one are dropped,
so the smoothing window of the target does not leak across the split.

Model decisions (thesis 6.4, Table 6.3):

- ``"linear"``: Bayesian ridge with Tikhonov factor ``alpha = sigma_n^2 = 0.25`` and an unpenalised
  intercept (none if the features include ``const``, whose coefficient is then the constant).
- ``"ssgpr"``: 50 random features, ``sigma_f = 1``, ``sigma_n = 0.5``, length scales one standard
  deviation of each training input (Table 6.3's 2.5 m/s fits 12-17 m/s flights; the std adapts to
  the speed flown). The GP is zero-mean, as the onboard ISSGPR and the exported C evaluate it; a
  constant disturbance is carried by the low-frequency features inside the training region and
  decays outside it (measured: a 0.3/-0.2/0.4 m/s^2 force bias plus linear drag on ``figure8`` is
  reduced 87% on hold-out, as much as by a ridge with intercept). A separate constant would have
  to be evaluated by the exporters and the onboard code too, so there is none; a ``linear`` model
  on ``const`` measures a constant, with its standard error.
- ``optimize``: the marginal likelihood assumes white noise, but a smoothed target's noise is
  correlated over :attr:`~qlog.dynamics.targets.Targets.correlation_s`; the hyperparameters are
  therefore fitted on one training sample per correlation span (without this the optimiser fits
  the correlated noise: length scales shrink 6x and hold-out error doubles), the weights on all.
- Several flights: the sufficient statistics of each flight's training part are summed
  (:class:`~qlog.models.SufficientStats`), so the weights equal a fit on the pooled samples.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qlog.dynamics.target_sources import hold_last
from qlog.dynamics.targets import Targets, build_targets
from qlog.errors import MissingDataError
from qlog.export import LoadedModel
from qlog.fit import report as rep
from qlog.fit.observers import ObserverResult, replay_observer
from qlog.flight import Flight
from qlog.models import BayesianLinearRegression, FeatureSpec, SparseSpectrumGP
from qlog.vehicle import Vehicle

__all__ = ["FitResult", "apply_model", "fit_flights", "split_masks"]

LINEAR_DEFAULTS = {"alpha": 0.25}
SSGPR_DEFAULTS = {"sigma_f": 1.0, "sigma_n": 0.5, "length_scales": None, "n_restarts": 3}


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted disturbance model with its validation.

    Attributes
    ----------
    model : the fitted SparseSpectrumGP or BayesianLinearRegression
    spec : FeatureSpec with the training inputs' normalisation
    targets : per flight, the Targets used
    train, holdout : per flight, boolean masks (N_i,) over ``targets[i]``
    mean, std : per flight, the model's predictive mean and std (N_i, 3)
    observer : per flight, the replayed observer estimate on the target grid (N_i, 3), or None
    report : the figures (:meth:`to_dict` is their JSON); the PNG is :func:`qlog.viz.fit_png.write_fit_png`
    """

    model: BayesianLinearRegression | SparseSpectrumGP
    spec: FeatureSpec
    targets: tuple[Targets, ...]
    train: tuple[np.ndarray, ...]
    holdout: tuple[np.ndarray, ...]
    mean: tuple[np.ndarray, ...]
    std: tuple[np.ndarray, ...]
    observer: tuple[np.ndarray | None, ...]
    report: rep.FitReport

    def to_dict(self) -> dict[str, Any]:
        """``{"target", "model", "holdout": {"rms_before", "rms_after", ...}, "train": {...},
        "hyperparameters", "calibration", "baselines", "target_construction", ..., "schema_version"}``."""
        return {**self.report.to_dict(), "schema_version": rep.SCHEMA_VERSION}

    def save(self, path: str | Path) -> Path:
        """Write ``model.json`` via :func:`qlog.export.save_model` (spec, target and this report as meta)."""
        from qlog.export import save_model
        r = self.report
        stem = "accel_disturbance" if r.target == "accel" else "ang_accel_disturbance"
        f, u = ("w" if r.frame == "world" else "b"), ("m_s2" if r.target == "accel" else "rad_s2")
        target = {"name": f"{stem}_{f}_{u}", "unit": r.unit, "frame": r.frame,
                  "components": [f"{stem}_{f}_{a}_{u}" for a in "xyz"], "kind": r.target}
        return save_model(self.model, path, spec=self.spec, target=target, meta={"fit": r.to_dict()})


def split_masks(t_s: np.ndarray, holdout: float, mode: str = "last", block_s: float = 5.0,
                guard_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Time-blocked train / hold-out masks of one flight's stamps (N,).

    ``mode="last"``: the last ``holdout`` fraction of the span; ``"blocks"``: blocks of ``block_s``
    with every k-th (k = round(1 / holdout)) held out. Training samples closer than ``guard_s``
    to a held-out sample are in neither set.
    """
    t = np.asarray(t_s, dtype=float)
    if not 0.0 <= holdout < 1.0:
        raise ValueError(f"holdout must be in [0, 1), got {holdout}")
    if holdout == 0.0 or t.size == 0:
        return np.ones(t.size, bool), np.zeros(t.size, bool)
    t0, t1 = float(t[0]), float(t[-1])
    if mode == "last":
        hold = t >= t0 + (1.0 - holdout) * (t1 - t0)
    elif mode == "blocks":
        k = max(round(1.0 / holdout), 2)
        hold = (np.floor((t - t0) / block_s).astype(int) % k) == k - 1
    else:
        raise ValueError(f"holdout_mode must be 'last' or 'blocks', got {mode!r}")
    th = t[hold]
    if th.size == 0:
        return ~hold, hold
    j = np.clip(np.searchsorted(th, t), 1, th.size - 1)
    near = np.minimum(np.abs(t - th[j - 1]), np.abs(t - th[j])) if th.size > 1 else np.abs(t - th[0])
    return ~hold & (near > guard_s), hold


_MIN_TRAIN = 10


def _require_samples(flight: Flight, name: str) -> None:
    """A fit smooths and differentiates each stream: a flight of a handful of samples has no target.
    Rotors that never spin did not fly: the "disturbance" would be the ground holding the vehicle up."""
    longest = max((len(s.t_s) for s in flight.streams.values()), default=0)
    if longest < 2 * _MIN_TRAIN:
        raise MissingDataError(f"flight {name} has at most {longest} samples per stream; "
                               f"a fit needs >= {2 * _MIN_TRAIN}")
    motors = flight.get("motors")
    rpm = getattr(motors, "rpm", None)
    if rpm is not None and rpm.size and not np.any(rpm > 0):
        raise MissingDataError(f"flight {name}: the rotors never spin (motors rpm is zero throughout); "
                               "nothing flew to fit a model on")


def _make_model(model: str, n_features: int, optimize: bool, seed: int, options: Mapping[str, Any],
                features: Sequence[str]) -> Any:
    if model == "linear":
        return BayesianLinearRegression(**{**LINEAR_DEFAULTS, "fit_intercept": "const" not in features,
                                           **options})
    if model == "ssgpr":
        return SparseSpectrumGP(**{**SSGPR_DEFAULTS, "n_features": int(n_features),
                                   "optimize": bool(optimize), "random_state": int(seed), **options})
    raise ValueError(f"model must be 'linear' or 'ssgpr', got {model!r}")


def _n_rotors(flights: Sequence[Flight], vehicle: Vehicle | None) -> int:
    if vehicle is not None:
        return vehicle.n_rotors
    for f in flights:
        m = f.get("motors")
        if m is not None and m.rpm is not None:
            return int(m.rpm.shape[1])
    return 4


def _thin_step(T: Targets) -> int:
    if T.n < 2 or T.correlation_s <= 0:
        return 1
    return max(1, round(T.correlation_s / float(np.median(np.diff(T.t_s)))))


def _observer_on_grid(T: Targets, gains: Mapping[str, Any] | None) -> tuple[np.ndarray | None, ObserverResult | None]:
    if T.observer is None:
        return None, None
    o = T.observer
    r = replay_observer(T.kind, o.t_s, o.state, o.nominal, gains)
    est = hold_last(r.t_s, r.estimate, T.t_s)  # causal: the estimate available at each target stamp
    if T.kind == "accel" and T.frame == "body":
        from qlog.rotations import rotate_inverse
        est = rotate_inverse(T.inputs["q_wb"], est)
    return est, r


def fit_flights(flights: Flight | Sequence[Flight], vehicle: Vehicle | None = None, target: str = "accel",
                model: str = "ssgpr", features: Sequence[str] = ("v",), n_features: int = 50,
                optimize: bool = False, holdout: float = 0.3,
                holdout_flights: Sequence[int | str] | None = None, seed: int = 0,
                observer_gains: Mapping[str, Any] | None = None, *, holdout_mode: str = "last",
                block_s: float = 5.0, guard_s: float = 0.5, model_options: Mapping[str, Any] | None = None,
                target_options: Mapping[str, Any] | None = None, max_lag_s: float = 1.5) -> FitResult:
    """Fit a disturbance model on flights and report it on held-out data (thesis Fig. 6.20, 4.9).

    Parameters
    ----------
    flights : one Flight or several of the same vehicle
    vehicle : the nominal vehicle (None only for an accel target from a normalised thrust setpoint)
    target : ``"accel"`` (thesis (4.64), m/s^2) or ``"angular"`` ((5.11), rad/s^2)
    model : ``"linear"`` or ``"ssgpr"``
    features : input quantities (:data:`qlog.models.QUANTITIES`), default velocity as in thesis 6.4
    n_features : SSGPR random frequencies
    optimize : maximise the SSGPR marginal likelihood (seeded restarts) on the training part
    holdout : time-blocked hold-out fraction of each flight (see :func:`split_masks`)
    holdout_flights : indices or names of flights held out whole (then ``holdout`` is not used)
    seed : SSGPR frequencies and restarts
    observer_gains : override :data:`qlog.fit.observers.ACCEL_GAINS` / ``ANGULAR_GAINS``
    model_options, target_options : passed to the model / :func:`~qlog.dynamics.targets.build_targets`
    max_lag_s : largest lag searched by the cross-correlation

    Returns
    -------
    FitResult
    """
    flights = [flights] if isinstance(flights, Flight) else list(flights)
    if not flights:
        raise ValueError("fit_flights needs at least one flight")
    topts = dict(target_options or {})
    for i, f in enumerate(flights):
        _require_samples(f, f.meta.name or f"flight{i}")
    Ts = [build_targets(f, vehicle, target, **topts) for f in flights]
    for i, T in enumerate(Ts):
        if T.n == 0:
            raise MissingDataError(f"flight {T.name or f'flight{i}'}: no usable {target} target samples "
                                   f"({T.method.get('samples', 'none selected')})")
    spec = FeatureSpec(tuple(features), n_rotors=_n_rotors(flights, vehicle))
    Xs = [T.features(spec) for T in Ts]
    names = [T.name or f"flight{i}" for i, T in enumerate(Ts)]
    held = set()
    for h in holdout_flights or ():
        k = h if isinstance(h, int) else names.index(h) if h in names else None
        if k is None or not 0 <= k < len(Ts):
            raise ValueError(f"holdout flight {h!r} is not one of {names}")
        held.add(k)
    masks = []
    for i, T in enumerate(Ts):
        if holdout_flights is not None:
            masks.append((np.zeros(T.n, bool), np.ones(T.n, bool)) if i in held else
                         (np.ones(T.n, bool), np.zeros(T.n, bool)))
        else:
            masks.append(split_masks(T.t_s, holdout, holdout_mode, block_s, guard_s))
    train_X = [X[m[0]] for X, m in zip(Xs, masks)]
    train_y = [T.y[m[0]] for T, m in zip(Ts, masks)]
    Xtr = np.vstack(train_X)
    if Xtr.shape[0] < _MIN_TRAIN:
        usable = sum(T.n for T in Ts)
        if usable < 2 * _MIN_TRAIN:
            raise MissingDataError(f"only {usable} usable {target} target samples in "
                                   f"{', '.join(names)}; a fit needs >= {2 * _MIN_TRAIN}")
        raise MissingDataError(f"only {Xtr.shape[0]} of the {usable} usable {target} target samples are left "
                               f"for training after the hold-out (and its {guard_s} s guard); a fit needs "
                               f">= {_MIN_TRAIN}: use a longer flight or a shorter hold-out")
    mdl = _make_model(model, n_features, optimize, seed, dict(model_options or {}), features)
    if model == "ssgpr":
        if optimize:
            # the marginal likelihood assumes white noise; the smoothed target's noise is correlated over
            # T.correlation_s, so the hyperparameters see one sample per correlation span
            step = [_thin_step(T) for T in Ts]
            mdl.fit(np.vstack([X[::k] for X, k in zip(train_X, step)]),
                    np.vstack([y[::k] for y, k in zip(train_y, step)]))
        else:
            mdl.init_features(Xtr)
    stats = sum((mdl.stats(X, y) for X, y in zip(train_X, train_y) if X.shape[0]), 0)
    mdl.fit_stats(stats)
    spec = spec.with_normalization(Xtr)
    preds = [mdl.predict(X, return_std=True) for X in Xs]
    obs = [_observer_on_grid(T, observer_gains) for T in Ts]
    split = rep.SplitInfo("whole flights" if held else holdout_mode, None if held else float(holdout),
                          float(block_s) if holdout_mode == "blocks" and not held else None,
                          float(guard_s), tuple(names[i] for i in sorted(held)))
    report = rep.build_report(Ts, masks, preds, obs, mdl, spec, model, names, split, seed, topts, max_lag_s,
                              None if vehicle is None else vehicle.name)
    return FitResult(mdl, spec, tuple(Ts), tuple(m[0] for m in masks), tuple(m[1] for m in masks),
                     tuple(p[0] for p in preds), tuple(p[1] for p in preds), tuple(o[0] for o in obs), report)


def apply_model(loaded: LoadedModel, flights: Flight | Sequence[Flight], vehicle: Vehicle | None = None,
                **target_options: Any) -> rep.ApplyReport:
    """Evaluate a saved model on other flights: RMS disturbance before and after, per flight and pooled.

    Parameters
    ----------
    loaded : a :class:`qlog.export.LoadedModel` (from :func:`qlog.export.load_model`)
    flights : one or several flights (every sample is out of the training set)
    vehicle : the nominal vehicle the targets need
    **target_options : override the target construction stored with the model

    Returns
    -------
    ApplyReport (``to_dict()``: ``{"target", "model", "flights": [{"name", "rms_before", "rms_after", ...}],
    "all": {...}, "calibration": {...}, ...}``)
    """
    flights = [flights] if isinstance(flights, Flight) else list(flights)
    meta = dict(loaded.meta.get("fit", {}))
    kind = loaded.target.get("kind") or meta.get("target")
    if kind not in ("accel", "angular"):
        raise ValueError(f"the model does not say which target it was fitted on (target.kind = {kind!r})")
    if loaded.spec is None:
        raise ValueError("the model file has no feature definition; cannot build its inputs")
    opts = {**dict(meta.get("target_options") or {}), **target_options}
    Ts = [build_targets(f, vehicle, kind, **opts) for f in flights]
    rows, ys, ms, ss = [], [], [], []
    for T in Ts:
        mean, std = loaded.model.predict(T.features(loaded.spec), return_std=True)
        rows.append((T.name, rep.split_metrics(T.y, mean)))
        ys.append(T.y)
        ms.append(mean)
        ss.append(std)
    y, m, s = np.vstack(ys), np.vstack(ms), np.vstack(ss)
    return rep.ApplyReport(kind, type(loaded.model).__name__, Ts[0].unit, Ts[0].frame, tuple(rows),
                           rep.split_metrics(y, m), rep.calibration(y, m, s), dict(Ts[0].method))
