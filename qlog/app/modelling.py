"""Library entry points behind ``qlog fit``, ``qlog export`` and ``qlog gap``.

The analyses (:mod:`qlog.fit`, :mod:`qlog.gap`) return typed results; here their files are
written: model.json, the PNGs (:mod:`qlog.viz`) and the Rerun parts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qlog.flight import Flight
from qlog.vehicle import Vehicle


def fit(flights: Sequence[Flight], vehicle: Vehicle | None, target: str = "accel", model: str = "ssgpr",
        features: Sequence[str] = ("v",), n_features: int = 50, optimize: bool = False, holdout: float = 0.3,
        out: str | Path | None = None, png: str | Path | None = None, rerun: str | Path | None = None,
        seed: int = 0, recording_id: str | None = None) -> dict[str, Any]:
    """Fit a disturbance model, validate it on time-blocked hold-out data, save model.json / PNG / Rerun part."""
    from qlog.fit.pipeline import fit_flights
    res = fit_flights(list(flights), vehicle, target=target, model=model, features=tuple(features),
                      n_features=n_features, optimize=optimize, holdout=holdout, seed=seed)
    out_d = res.to_dict()
    if out is not None:
        out_d["model_file"] = str(res.save(out))
    if png is not None:
        from qlog.atomic import output_errors
        from qlog.viz.fit_png import write_fit_png
        with output_errors(png):
            out_d["png"] = str(write_fit_png(res, png))
    if rerun is not None:
        from qlog.viz.rerun_log import new_recording, write_recording
        from qlog.viz.rerun_pipelines import log_model_prediction
        T = res.targets[0]
        rec = log_model_prediction(new_recording(flights[0], recording_id), T.t_s, T.y, res.mean[0], res.std[0],
                                   name=f"{target}_{model}")
        out_d["rerun"] = str(write_recording(rerun, rec, append=True)["path"])
    return out_d


def apply(model_path: str | Path, flights: Sequence[Flight], vehicle: Vehicle | None) -> dict[str, Any]:
    """A saved model evaluated on other flights: RMS disturbance before and after."""
    from qlog.export import load_model
    from qlog.fit.pipeline import apply_model
    d = apply_model(load_model(model_path), list(flights), vehicle).to_dict()
    d["model_file"] = str(model_path)
    return d


def export_model(model_path: str | Path, c_dir: str | Path | None = None, prefix: str = "qlog_model") -> dict[str, Any]:
    """Dependency-free C99 (evaluation, Jacobian, Hessian-vector products, ISSGPR update, golden vectors)."""
    from qlog.export import export_c, load_model
    loaded = load_model(model_path)
    files = export_c(loaded, c_dir, prefix=prefix) if c_dir is not None else []
    return {"model_file": str(model_path), "target": dict(loaded.target), "files": [str(f) for f in files]}


def gap(flight: Flight, vehicle: Vehicle, max_effects: int = 3, holdout: float = 0.3,
        out_dir: str | Path | None = None, png: bool = False, rerun: str | Path | None = None,
        seed: int = 0, recording_id: str | None = None) -> dict[str, Any]:
    """``qlog gap``: name the missing effects, fit them, write vehicle.fitted.toml; held-out evidence.

    ``png`` writes gap_residuals.png, gap_openloop.png and gap_ladder.png into ``out_dir`` (none
    without an ``out_dir``); ``rerun`` adds the residuals before/after and the named effects.
    """
    from qlog.gap import analyse_gap
    an = analyse_gap(flight, vehicle, max_effects=max_effects, holdout=holdout, out_dir=out_dir, seed=seed)
    report = an.report
    if png and out_dir is not None:
        from qlog.atomic import output_errors
        from qlog.viz.gap_png import write_gap_pngs
        with output_errors(out_dir):
            pngs = write_gap_pngs(Path(out_dir), an)
        report = dataclasses.replace(report, png=tuple(str(p) for p in pngs))
    d = report.to_dict()
    if rerun is not None:
        from qlog.viz.rerun_log import new_recording, write_recording
        from qlog.viz.rerun_pipelines import log_gap
        s = an.series
        rec = log_gap(new_recording(flight, recording_id), s.t_s, s.before, s.after, d["effects"])
        d["rerun"] = str(write_recording(rerun, rec, append=True)["path"])
    return d
