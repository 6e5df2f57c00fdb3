"""Library entry points behind ``qlog fit`` and ``qlog export``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from .flight import Flight
from .vehicle import Vehicle


def fit(flights: Sequence[Flight], vehicle: Vehicle | None, target: str = "accel", model: str = "ssgpr",
        features: Sequence[str] = ("v",), n_features: int = 50, optimize: bool = False, holdout: float = 0.3,
        out: str | Path | None = None, png: str | Path | None = None, rerun: str | Path | None = None,
        seed: int = 0) -> dict[str, Any]:
    """Fit a disturbance model, validate it on time-blocked hold-out data, save model.json / PNG / Rerun part."""
    from .fit import fit_flights

    res = fit_flights(list(flights), vehicle, target=target, model=model, features=tuple(features),
                      n_features=n_features, optimize=optimize, holdout=holdout, seed=seed)
    out_d = res.to_dict()
    if out is not None:
        out_d["model_file"] = str(res.save(out))
    if png is not None:
        out_d["png"] = str(res.write_png(png))
    if rerun is not None:
        from .viz.rerun_log import new_recording, write_recording
        from .viz.rerun_pipelines import log_model_prediction

        T = res.targets[0]
        rec = log_model_prediction(new_recording(flights[0]), T.t_s, T.y, res.mean[0], res.std[0],
                                   name=f"{target}_{model}")
        out_d["rerun"] = str(write_recording(rerun, rec, append=True)["path"])
    return out_d


def apply(model_path: str | Path, flights: Sequence[Flight], vehicle: Vehicle | None) -> dict[str, Any]:
    """A saved model evaluated on other flights: RMS disturbance before and after."""
    from .export import load_model
    from .fit import apply_model

    d = apply_model(load_model(model_path), list(flights), vehicle)
    d["model_file"] = str(model_path)
    return d


def export_model(model_path: str | Path, c_dir: str | Path | None = None, prefix: str = "qlog_model") -> dict[str, Any]:
    """Dependency-free C99 (evaluation, Jacobian, Hessian-vector products, ISSGPR update, golden vectors)."""
    from .export import export_c, load_model

    loaded = load_model(model_path)
    files = export_c(loaded, c_dir, prefix=prefix) if c_dir is not None else []
    return {"model_file": str(model_path), "target": dict(loaded.target), "files": [str(f) for f in files]}
