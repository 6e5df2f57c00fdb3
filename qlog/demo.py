"""``qlog demo``: the main job end to end on the bundled sample logs.

Each sample is a folder ``sample_logs/NAME/`` holding a log (``flight.bin``
SD log, or another importable source), its nominal ``vehicle.toml`` and the
simulator's ``truth.json``. The demo grows with every pipeline.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .errors import QlogError
from .io import detect
from .pipeline import import_flight

LOG_NAMES = ("flight.bin", "flight.qlog", "flight.mcap", "flight.bag", "flight.ulg", "flight_ros2")


def find_samples(samples: str | Path | None = None) -> Path:
    """The sample-log folder: ``samples``, $QLOG_SAMPLES, ./sample_logs, or the repository's."""
    cands = [samples, os.environ.get("QLOG_SAMPLES"), Path.cwd() / "sample_logs",
             Path(__file__).resolve().parents[1] / "sample_logs"]
    for c in cands:
        if c and Path(c).is_dir() and any(Path(c).iterdir()):
            return Path(c)
    raise QlogError("no sample logs found: run from the qlog checkout (sample_logs/) or pass --samples DIR")


def sample_sources(root: Path) -> list[dict[str, Path]]:
    """[{name, log, vehicle, truth}] for every sample folder under root."""
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        log = next((d / n for n in LOG_NAMES if (d / n).exists()), None)
        if log is None:
            continue
        out.append({"name": d.name, "log": log, "vehicle": d / "vehicle.toml", "truth": d / "truth.json"})
    return out


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False, default=str), encoding="utf-8")
    os.replace(tmp, path)


def run_demo(output: str | Path, samples: str | Path | None = None) -> dict[str, Any]:
    """Import every sample log, save it, and write what each step made into ``output``.

    Returns {"output": ..., "steps": [{"name", "summary", "files"}]}.
    """
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    root = find_samples(samples)
    steps = []
    for s in sample_sources(root):
        detect(s["log"])
        veh = s["vehicle"] if s["vehicle"].exists() else None
        d = import_flight(s["log"], out / f"{s['name']}.qlog", vehicle=veh)
        _write_json(out / f"{s['name']}.info.json", d)
        rates = ", ".join(f"{k} {v['rate_hz']:.0f} Hz" for k, v in d["streams"].items())
        steps.append({"name": f"import {s['name']}", "files": [d["output"], str(out / f"{s['name']}.info.json")],
                      "summary": f"{d['format']} {d['status']}, {d['duration_s']:.1f} s: {rates}; "
                                 f"{len(d['issues'])} issue(s)"})
    result = {"output": str(out), "samples": str(root), "steps": steps}
    _write_json(out / "demo.json", result)
    return result
