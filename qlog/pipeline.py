"""Library entry points behind the CLI commands (import, info, simulate)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

from .errors import QlogError, UnknownFormatError
from .io import detect, load
from .io.store import save_flight
from .progress import terminal_progress
from .vehicle import load_vehicle
from .summary import describe


def import_flight(src: str | Path, output: str | Path, vehicle: str | Path | None = None,
                  gyro_scale: float | None = None, accel_scale: float | None = None,
                  mapping: dict[str, str] | None = None, segment: int | None = None,
                  progress_label: str | None = None) -> dict[str, Any]:
    """Import ``src`` and save it as ``output`` (a NAME.qlog directory), atomically.

    Returns the :func:`qlog.summary.describe` dict of the saved flight, with ``output``.
    """
    extra = {"progress": terminal_progress(progress_label)} if progress_label else {}
    flight = load(src, vehicle=vehicle, gyro_scale=gyro_scale, accel_scale=accel_scale, mapping=mapping,
                  segment=segment, **extra)
    out = save_flight(flight, output)
    d = describe(flight, str(src))
    d["output"] = str(out)
    return d


def info_one(path: str | Path, **options: Any) -> dict[str, Any]:
    """describe() of one source; raises QlogError for bad data."""
    return describe(load(path, **options), str(path))


def _candidates(root: Path) -> Iterable[Path]:
    """Files and format folders below root, without descending into a recognised folder."""
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        keep = []
        for name in sorted(dirnames):
            sub = d / name
            try:
                detect(sub)
                yield sub
            except QlogError:
                keep.append(name)
        dirnames[:] = keep
        for name in sorted(filenames):
            yield d / name


def info_many(src: str | Path, **options: Any) -> list[dict[str, Any]]:
    """describe() of ``src``, or of every log below a folder (recursively).

    A file no importer recognises is listed with status "skipped"; a recognised file that cannot be
    read at all is listed with status "error" and its one-line reason.
    """
    p = Path(src)
    if p.is_file():
        return [info_one(p, **options)]
    try:
        detect(p)
        return [info_one(p, **options)]
    except UnknownFormatError:
        pass
    out = []
    for c in _candidates(p):
        try:
            detect(c)
        except QlogError as e:
            out.append({"path": str(c), "status": "skipped", "reason": str(e)})
            continue
        try:
            out.append(info_one(c, **options))
        except QlogError as e:
            out.append({"path": str(c), "status": "error", "reason": str(e)})
    return out


def simulate_to(scenario: str, output: str | Path, effects: Iterable[str] = (), fmt: str = "sdlog",
                seed: int = 0, duration_s: float | None = None, vehicle: str | Path | None = None,
                imu_rate_hz: float = 2000.0, odom_rate_hz: float = 100.0, vibration: bool = True) -> dict[str, Any]:
    """Simulate ``scenario`` and write the log, the nominal vehicle.toml and truth.json into ``output``.

    Raises
    ------
    ValueError
        Unknown scenario or a malformed effect argument.
    """
    from .effects import parse_effect_arg
    from .sim import SCENARIOS, simulate

    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIOS)}")
    parsed = dict(parse_effect_arg(e) for e in effects)
    veh = load_vehicle(vehicle) if vehicle is not None else None
    res = simulate(scenario, vehicle=veh, effects=parsed, seed=seed, duration_s=duration_s,
                   imu_rate_hz=imu_rate_hz, odom_rate_hz=odom_rate_hz, vibration=vibration)
    written = res.save(output, format=fmt)
    return {"scenario": scenario, "seed": seed, "format": fmt, "effects": parsed, "output": str(output),
            "duration_s": res.flight.duration_s, "files": [str(w) for w in (written or [])],
            "truth": json.loads(json.dumps(res.truth, default=str))}
