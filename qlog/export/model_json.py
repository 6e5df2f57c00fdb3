"""``model.json``: a fitted model with everything needed to evaluate and continue it.

Schema ``qlog.model`` version 1 (schemas/model.schema.json). The file holds the
input columns (names, units, order, training statistics), the target, and the
fitted attributes: for SSGPR the frequencies, weights, length scales, sigma_f,
sigma_n, the input centre and scale and the Cholesky factor of ``A`` with
``Phi^T y`` (predictive variance and incremental updates); for the linear model
its coefficients, standard errors and factor. Floats are written with ``repr``,
so a round trip is exact.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.atomic import write_json_atomic
from qlog.errors import FormatError, SchemaError
from qlog.models import BayesianLinearRegression, FeatureSpec, SparseSpectrumGP
from qlog.models._base import check_is_fitted

NAME = "json"
SCHEMA = "qlog.model"
VERSION = 1


@dataclass(frozen=True)
class LoadedModel:
    """A model read from ``model.json``.

    Attributes
    ----------
    model : SparseSpectrumGP or BayesianLinearRegression
        Fitted (attributes restored; ready for ``predict`` and export).
    spec : FeatureSpec or None
        Input quantities and their training statistics.
    target : dict
        ``name``, ``unit``, ``components``, ``frame`` of the target.
    meta : dict
        Free-form training information stored by :func:`save_model`.
    """

    model: Any
    spec: FeatureSpec | None
    target: Mapping[str, Any] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)


def _kind(model: Any) -> str:
    if isinstance(model, SparseSpectrumGP):
        return "ssgpr"
    if isinstance(model, BayesianLinearRegression):
        return "linear"
    raise TypeError(f"cannot export a {type(model).__name__}; expected SparseSpectrumGP or "
                    "BayesianLinearRegression")


def _list(a: Any) -> Any:
    return np.asarray(a, dtype=float).tolist()


def model_to_dict(model: Any, spec: FeatureSpec | None = None, target: Mapping[str, Any] | None = None,
                  meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON-able document of a fitted model (what :func:`save_model` writes)."""
    kind = _kind(model)
    check_is_fitted(model, "coef_", "export")
    d = int(model.n_features_in_)
    k = int(model.n_outputs_)
    if spec is not None and spec.n_inputs != d:
        raise ValueError(f"the spec has {spec.n_inputs} columns; the model has {d} inputs")
    if spec is not None and spec.mean is None and kind == "ssgpr":
        spec = FeatureSpec(spec.quantities, spec.n_rotors, tuple(model.x_mean_), tuple(model.x_scale_))
    cols = spec.columns if spec is not None else None
    inputs: list[dict[str, str | float]]
    if cols is None:
        inputs = [{"name": f"x{j + 1}", "unit": "", "quantity": "", "frame": ""} for j in range(d)]
    else:
        inputs = [{"name": c.name, "unit": c.unit, "quantity": c.quantity, "frame": c.frame} for c in cols]
    if spec is not None and spec.mean is not None and spec.std is not None:
        for c, mu, sd in zip(inputs, spec.mean, spec.std):
            c["mean"], c["std"] = mu, sd
    tgt = dict(target or {})
    tgt.setdefault("name", "y")
    tgt.setdefault("unit", "")
    tgt.setdefault("frame", "")
    tgt.setdefault("components", [f"y{i + 1}" for i in range(k)] if k > 1 else [str(tgt["name"])])
    if len(tgt["components"]) != k:
        raise ValueError(f"target has {len(tgt['components'])} components; the model has {k} outputs")
    single = np.ndim(model.coef_) == 1
    doc: dict[str, Any] = {
        "schema": SCHEMA, "version": VERSION, "qlog_version": __version__, "kind": kind,
        "n_inputs": d, "n_outputs": k, "single_output": bool(single),
        "inputs": inputs, "features": None if spec is None else spec.to_dict(), "target": tgt,
    }
    b = np.asarray(model.phi_t_y_, dtype=float).reshape(model.L_.shape[0], -1)
    if kind == "ssgpr":
        lml = float(model.log_marginal_likelihood_)
        doc["ssgpr"] = {
            "basis": "phi = sigma_f/sqrt(m) [cos(omega (x - x_mean)); sin(omega (x - x_mean))]; f = coef phi",
            "n_frequencies": int(model.omega_.shape[0]), "omega": _list(model.omega_),
            "length_scales": _list(model.length_scales_), "sigma_f": float(model.sigma_f_),
            "sigma_n": float(model.sigma_n_), "x_mean": _list(model.x_mean_),
            "x_scale": _list(model.x_scale_),
            "coef": _list(np.atleast_2d(model.coef_)), "cholesky": _list(model.L_), "phi_t_y": _list(b),
            "n_samples": int(model.n_samples_),
            "log_marginal_likelihood": lml if math.isfinite(lml) else None,
        }
    else:
        doc["linear"] = {
            "basis": "phi = [x, 1] if fit_intercept else x; f = coef x + intercept",
            "fit_intercept": bool(model.fit_intercept), "alpha": float(model.alpha),
            "coef": _list(np.atleast_2d(model.coef_)), "intercept": _list(np.atleast_1d(model.intercept_)),
            "sigma_n": _list(np.atleast_1d(model.sigma_n_)),
            "coef_stderr": _list(np.atleast_2d(model.coef_stderr_)),
            "intercept_stderr": _list(np.atleast_1d(model.intercept_stderr_)), "cholesky": _list(model.L_),
            "phi_t_y": _list(b), "n_samples": int(model.n_samples_), "dof": float(model.dof_),
        }
    doc["meta"] = dict(meta or {})
    return doc


def save_model(model: Any, path: str | Path, *, spec: FeatureSpec | None = None,
               target: Mapping[str, Any] | None = None, meta: Mapping[str, Any] | None = None) -> Path:
    """Write a fitted model to ``path`` as ``model.json``, atomically. Returns the path.

    Parameters
    ----------
    model : SparseSpectrumGP or BayesianLinearRegression
        Fitted.
    spec : FeatureSpec, optional
        Input quantities in column order; an SSGPR fills in its input normalisation.
    target : mapping, optional
        ``name``, ``unit``, ``components`` (one per output), ``frame``.
    meta : mapping, optional
        JSON-able training information (flights, hold-out figures, ...).
    """
    doc = model_to_dict(model, spec, target, meta)
    return write_json_atomic(path, doc)


def export(model: Any, path: str | Path, **options: Any) -> list[Path]:
    """Registry entry point (:data:`qlog.export.EXPORTERS`): :func:`save_model`."""
    return [save_model(model, path, **options)]


def _get(doc: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in doc:
        raise SchemaError(f"{where}: missing key {key!r}")
    return doc[key]


def _array(doc: Mapping[str, Any], key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(_get(doc, key, where), dtype=float)
    except (TypeError, ValueError) as e:
        raise SchemaError(f"{where}: {key} is not an array of numbers") from e
    if a.shape != shape:
        raise SchemaError(f"{where}: {key} has shape {a.shape}; expected {shape}")
    if not np.all(np.isfinite(a)):
        raise SchemaError(f"{where}: {key} has non-finite values")
    return a


def model_from_dict(doc: Mapping[str, Any], where: str = "model.json") -> LoadedModel:
    """Inverse of :func:`model_to_dict`; checks schema, version, keys and shapes."""
    if not isinstance(doc, Mapping):
        raise SchemaError(f"{where}: expected a JSON object, found {type(doc).__name__}")
    schema, version = doc.get("schema"), doc.get("version")
    if schema != SCHEMA:
        raise SchemaError(f"{where}: schema {schema!r}; expected {SCHEMA!r}")
    if version != VERSION:
        raise SchemaError(f"{where}: {SCHEMA} version {version!r}; this qlog reads version {VERSION}")
    kind = _get(doc, "kind", where)
    d, k = int(_get(doc, "n_inputs", where)), int(_get(doc, "n_outputs", where))
    single = bool(doc.get("single_output", False))
    spec = FeatureSpec.from_dict(doc["features"]) if doc.get("features") else None
    if kind == "ssgpr":
        s = _get(doc, "ssgpr", where)
        w = f"{where} ssgpr"
        m = int(_get(s, "n_frequencies", w))
        gp = SparseSpectrumGP(n_features=m, optimize=False)
        gp.omega_ = _array(s, "omega", (m, d), w)
        gp.length_scales_ = _array(s, "length_scales", (d,), w)
        gp.sigma_f_, gp.sigma_n_ = float(_get(s, "sigma_f", w)), float(_get(s, "sigma_n", w))
        gp.x_mean_, gp.x_scale_ = _array(s, "x_mean", (d,), w), _array(s, "x_scale", (d,), w)
        coef = _array(s, "coef", (k, 2 * m), w)
        gp.L_ = _array(s, "cholesky", (2 * m, 2 * m), w)
        b = _array(s, "phi_t_y", (2 * m, k), w)
        gp.coef_, gp.phi_t_y_ = (coef[0], b[:, 0]) if single else (coef, b)
        gp.n_samples_, gp.n_features_in_ = int(_get(s, "n_samples", w)), d
        lml = s.get("log_marginal_likelihood")
        gp.log_marginal_likelihood_ = float("nan") if lml is None else float(lml)
        gp.length_scales, gp.sigma_f, gp.sigma_n = gp.length_scales_.tolist(), gp.sigma_f_, gp.sigma_n_
        model: Any = gp
    elif kind == "linear":
        s = _get(doc, "linear", where)
        w = f"{where} linear"
        fi = bool(_get(s, "fit_intercept", w))
        p = d + int(fi)
        lin = BayesianLinearRegression(alpha=float(_get(s, "alpha", w)), fit_intercept=fi)
        coef, se = _array(s, "coef", (k, d), w), _array(s, "coef_stderr", (k, d), w)
        icpt, ise = _array(s, "intercept", (k,), w), _array(s, "intercept_stderr", (k,), w)
        sn = _array(s, "sigma_n", (k,), w)
        b = _array(s, "phi_t_y", (p, k), w)
        lin.L_ = _array(s, "cholesky", (p, p), w)
        if single:
            lin.coef_, lin.coef_stderr_, lin.phi_t_y_ = coef[0], se[0], b[:, 0]
            lin.intercept_, lin.intercept_stderr_, lin.sigma_n_ = float(icpt[0]), float(ise[0]), float(sn[0])
        else:
            lin.coef_, lin.coef_stderr_, lin.phi_t_y_ = coef, se, b
            lin.intercept_, lin.intercept_stderr_, lin.sigma_n_ = icpt, ise, sn
        lin.n_samples_, lin.n_features_in_, lin.dof_ = int(_get(s, "n_samples", w)), d, float(s.get("dof", p))
        model = lin
    else:
        raise SchemaError(f"{where}: kind {kind!r}; expected 'ssgpr' or 'linear'")
    if spec is not None and spec.n_inputs != d:
        raise SchemaError(f"{where}: features define {spec.n_inputs} columns; n_inputs is {d}")
    return LoadedModel(model, spec, dict(_get(doc, "target", where)), dict(doc.get("meta") or {}))


def load_model(path: str | Path) -> LoadedModel:
    """Read ``model.json``.

    Raises
    ------
    FormatError
        The file is missing or not JSON.
    SchemaError
        Another schema or version (the message names both versions), a missing key
        or an array of the wrong shape.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise FormatError(p, "no such file") from e
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(p, f"cannot read: {e}") from e
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(p, f"not JSON ({e.msg} at line {e.lineno} column {e.colno})") from e
    return model_from_dict(doc, str(p))
