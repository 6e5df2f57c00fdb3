"""Library entry points behind the CLI commands (import, info, simulate)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from qlog.app.progress import terminal_progress
from qlog.app.summary import describe
from qlog.atomic import output_errors
from qlog.errors import QlogError, UnknownFormatError
from qlog.flight import Flight
from qlog.io import FORMATS, detect, load
from qlog.io.store import save_flight
from qlog.vehicle import load_vehicle


def load_sources(srcs: str | Path | Sequence[str | Path], vehicle: str | Path | None = None,
                 gyro_scale: float | None = None, accel_scale: float | None = None,
                 mapping: dict[str, str] | None = None, segment: int | None = None, align: str | float = "auto",
                 progress_label: str | None = None) -> Flight:
    """Import one source, or several recorders of one flight merged onto the primary's clock.

    ``align``: "auto" (by content), "none", "clock" (absolute stamps share a clock) or an offset in s.
    """
    from qlog.sync.merge import merge_flights
    srcs = [srcs] if isinstance(srcs, (str, Path)) else list(srcs)
    # typed as load's own **extra, which it hands to the importer
    extra: dict[str, Any] = {"progress": terminal_progress(progress_label)} if progress_label else {}
    flights = [load(s, vehicle=vehicle, gyro_scale=gyro_scale, accel_scale=accel_scale, mapping=mapping, **extra)
               for s in srcs]
    flight = flights[0] if len(flights) == 1 else merge_flights(flights, align=align)
    if segment is not None:
        from qlog.io.segments import select_segment
        flight = select_segment(flight, segment)
    return flight


def import_flight(src: str | Path | Sequence[str | Path], output: str | Path, vehicle: str | Path | None = None,
                  gyro_scale: float | None = None, accel_scale: float | None = None,
                  mapping: dict[str, str] | None = None, segment: int | None = None,
                  progress_label: str | None = None, align: str | float = "auto") -> dict[str, Any]:
    """Import ``src`` (one or several recorders of one flight) and save it as ``output``, atomically.

    Returns the :func:`qlog.app.summary.describe` dict of the saved flight, with ``output``.
    """
    flight = load_sources(src, vehicle, gyro_scale, accel_scale, mapping, segment, align, progress_label)
    out = save_flight(flight, output)
    d = describe(flight, ", ".join(map(str, src)) if isinstance(src, (list, tuple)) else str(src))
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

    Raises
    ------
    QlogError
        ``src`` itself is not a log (a device, a FIFO, an empty or unreadable file), or it is a folder
        with no log below it.
    """
    p = Path(src)
    try:
        detect(p)
        return [info_one(p, **options)]
    except UnknownFormatError:
        if not p.is_dir():
            raise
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
    if not out:
        raise UnknownFormatError(f"{p}: no flight log in this folder (it holds no files)")
    if all(r["status"] == "skipped" for r in out):
        raise UnknownFormatError(f"{p}: no flight log in this folder ({len(out)} file(s), none recognised "
                                 f"as {', '.join(FORMATS)}; e.g. {out[0]['path']})")
    return out


def simulate_to(scenario: str, output: str | Path, effects: Iterable[str] = (), fmt: str = "sdlog",
                seed: int = 0, duration_s: float | None = None, vehicle: str | Path | None = None,
                imu_rate_hz: float = 2000.0, odom_rate_hz: float = 100.0, vibration: bool = True) -> dict[str, Any]:
    """Simulate ``scenario`` and write the log, the nominal vehicle.toml and truth.json into ``output``.

    Raises
    ------
    ValueError
        Unknown scenario, a malformed effect argument, or effects so large that the simulation diverges.
    """
    from qlog.effects import parse_effect_arg
    from qlog.sim import SCENARIOS, simulate
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIOS)}")
    parsed = dict(parse_effect_arg(e) for e in effects)
    veh = load_vehicle(vehicle) if vehicle is not None else None
    try:
        res = simulate(scenario, vehicle=veh, effects=parsed, seed=seed, duration_s=duration_s,
                       imu_rate_hz=imu_rate_hz, odom_rate_hz=odom_rate_hz, vibration=vibration)
    except ArithmeticError as e:  # e.g. torque_bias:torque=1e6,0,0 spins the vehicle up until floats overflow
        raise ValueError(f"the {scenario} simulation diverged ({type(e).__name__}: {' '.join(str(e).split())}); "
                         "the effects or the vehicle are not physically plausible") from e
    with output_errors(output):
        written = res.save(output, format=fmt)
    return {"scenario": scenario, "seed": seed, "format": fmt, "effects": parsed, "output": str(output),
            "duration_s": res.flight.duration_s, "files": [str(w) for w in (written or [])],
            "truth": json.loads(json.dumps(res.truth, default=str))}
