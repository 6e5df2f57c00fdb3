"""Exporters of fitted models: the EXPORTERS registry.

Each exporter module defines::

    NAME: str                                                  # registry key
    def export(model, out, **options) -> list[Path]            # files written

and reads only fitted attributes (``coef_``, ``omega_``, ``L_``, ...). Adding an
exporter is adding one module and one line to :data:`EXPORTERS`.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXPORTERS: dict[str, str] = {
    "json": "qlog.export.model_json",
    "c": "qlog.export.model_c",
    "px4": "qlog.export.notch",
    "ardupilot": "qlog.export.notch",
    "betaflight": "qlog.export.notch",
    "notch_json": "qlog.export.notch",
    "notch_c": "qlog.export.notch_c",
}
"""Exporter name -> module (imported lazily by :func:`exporter`)."""


def exporter(name: str) -> ModuleType:
    """The module of a registered exporter."""
    try:
        return importlib.import_module(EXPORTERS[name])
    except KeyError:
        raise ValueError(f"unknown exporter {name!r}; expected one of {', '.join(EXPORTERS)}") from None


def __getattr__(name: str):
    if name in ("save_model", "load_model", "LoadedModel"):
        return getattr(exporter("json"), name)
    if name == "export_c":
        return exporter("c").export_c
    raise AttributeError(name)


__all__ = ["EXPORTERS", "LoadedModel", "export_c", "exporter", "load_model", "save_model"]
