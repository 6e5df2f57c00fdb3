"""``qlog demo``: the main job end to end on the bundled sample logs.

Each sample is a folder ``sample_logs/NAME/`` holding a log (``flight.bin``
SD log, or another importable source), its nominal ``vehicle.toml`` and the
simulator's ``truth.json`` (see sample_logs/README.md). The demo imports
every sample, runs the vibration pipeline on the first one with rotor data,
the pipelines that need odometry on the others, adds one real public log
when ../shared/data/real is present, and writes everything into ``output``
with one Rerun recording ``demo.rrd`` holding every part.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qlog.app.summary import describe
from qlog.atomic import write_json_atomic
from qlog.errors import QlogError, UsageError
from qlog.io import load
from qlog.io.store import save_flight

LOG_NAMES = ("flight.bin", "flight.qlog", "flight.mcap", "flight.bag", "flight.ulg", "flight_ros2")
REAL_DEMO_LOG = "betaflight/bf420_kakutef7_AR8_1khz_LOG00037.BFL"
REAL_IMPORTS = ("ulog/px4_sitl_quad_flight_sample_px4_events.ulg",
                "rosbag1/asl_jay_mavros_imu_attsetpoint_2017-04-10-10-09-32.bag",
                "mcap/cubs2_sportcub_fixedwing_qualisys_cub_stabilize_2025_11_13.mcap",
                "ardupilot/arducopter368_pixhawk1_quad_indoor_beacons_dataflash-sample-3.bin")
"""Real public logs (one per other format) the demo imports when ../shared/data/real is present."""
DEMO_RECORDING = "qlog-demo"
"""One recording id for every part of demo.rrd, so parts from different sample flights share one file."""


def find_samples(samples: str | Path | None = None) -> Path:
    """The sample-log folder: ``samples``, $QLOG_SAMPLES, ./sample_logs, or the repository's."""
    cands = [samples, os.environ.get("QLOG_SAMPLES"), Path.cwd() / "sample_logs",
             Path(__file__).resolve().parents[2] / "sample_logs"]
    if samples is not None:
        # an explicit folder is used or refused, never silently replaced by the bundled samples
        root = Path(samples)
        if not root.is_dir() or not sample_sources(root):
            found = ("one sample's log itself (pass its parent folder)"
                     if any((root / n).exists() for n in LOG_NAMES) else "none")
            raise UsageError(f"--samples {root}: expected sample folders NAME/ each holding a log "
                             f"({', '.join(LOG_NAMES)}) and its vehicle.toml; found {found}")
        return root
    for c in cands[1:]:
        if c and Path(c).is_dir() and sample_sources(Path(c)):
            return Path(c)
    raise QlogError("no sample logs found: run from the qlog checkout (sample_logs/) or pass --samples DIR")


def find_real(rel: str) -> Path | None:
    """A real public log under $QLOG_REAL_DATA or ../shared/data/real beside the checkout, if present."""
    roots = [os.environ.get("QLOG_REAL_DATA"), Path.cwd().parent / "shared" / "data" / "real",
             Path(__file__).resolve().parents[3] / "shared" / "data" / "real"]
    for r in roots:
        if r and (Path(r) / rel).exists():
            return Path(r) / rel
    return None


def sample_sources(root: Path) -> list[dict[str, Any]]:
    """[{name, log, vehicle, truth}] for every sample folder under root."""
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        log = next((d / n for n in LOG_NAMES if (d / n).exists()), None)
        if log is None:
            continue
        truth = json.loads((d / "truth.json").read_text()) if (d / "truth.json").exists() else {}
        out.append({"name": d.name, "log": log, "vehicle": d / "vehicle.toml" if (d / "vehicle.toml").exists()
                    else None, "truth": truth})
    return out


def _write_json(path: Path, obj: Any) -> Path:
    return write_json_atomic(path, obj, default=str)


class _Steps:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.steps: list[dict[str, Any]] = []

    def add(self, name: str, summary: str, files: list[Any]) -> None:
        self.steps.append({"name": name, "summary": summary, "files": [str(f) for f in files]})


def _vibration(st: _Steps, name: str, flight, rrd: Path) -> None:
    from qlog.app.vibration import notch, spectrogram
    out = st.out
    spec = spectrogram(flight, png=out / f"{name}.spectrogram.png", rerun=rrd,
                       recording_id=DEMO_RECORDING).to_dict()
    _write_json(out / f"{name}.spectrogram.json", spec)
    noisy = sorted({g["harmonic"] for a in spec["axes"].values() for g in a.get("groups", []) if g["carries_noise"]})
    st.add(f"spectrogram {name}", f"harmonics carrying noise: {noisy or 'none'}; "
           f"rpm scale: {(spec.get('rpm_scale') or {}).get('verdict', 'n/a')}",
           [out / f"{name}.spectrogram.png", out / f"{name}.spectrogram.json"])
    from qlog.app.vibration import notch_settings
    from qlog.export import exporter
    report = notch(flight, rerun=rrd, recording_id=DEMO_RECORDING)
    rep = report.to_dict()
    files = [_write_json(out / f"{name}.notch.json", rep)]
    settings = notch_settings(report, source=name)
    for target, dest in (("px4", f"{name}.px4.params"), ("ardupilot", f"{name}.ardupilot.param"),
                         ("betaflight", f"{name}.betaflight.txt"), ("notch_json", f"{name}.notch_settings.json"),
                         ("notch_c", f"{name}_notch_c")):
        files += exporter(target).export(settings, out / dest, target=target)
    var = rep["variance"]
    ax = "accel_x" if "accel_x" in var["raw"] else next(iter(var["raw"]))
    st.add(f"notch {name}", f"{ax} variance raw {var['raw'][ax]:.3g} -> static {var['static'][ax]:.3g} -> "
           f"dynamic {var['dynamic'][ax]:.3g}; exported PX4, ArduPilot, Betaflight, JSON, C", files)


def run_demo(output: str | Path, samples: str | Path | None = None,
             extra_steps: tuple[Callable[..., None], ...] = ()) -> dict[str, Any]:
    """Run every pipeline on the sample logs and write what each step made into ``output``.

    Returns {"output": ..., "samples": ..., "steps": [{"name", "summary", "files"}]}.
    """
    from qlog.viz.rerun_log import view_flight
    root = find_samples(samples)  # before anything is made in ``output``
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    st = _Steps(out)
    rrd = out / "demo.rrd"
    if rrd.exists():
        rrd.unlink()
    flights = {}
    for s in sample_sources(root):
        flight = load(s["log"], vehicle=s["vehicle"])
        save_flight(flight, out / f"{s['name']}.qlog")
        d = describe(flight, str(s["log"]))
        _write_json(out / f"{s['name']}.info.json", d)
        flights[s["name"]] = (s, flight)
        rates = ", ".join(f"{k} {v['rate_hz']:.0f} Hz" for k, v in d["streams"].items())
        hidden = ", ".join(s["truth"].get("effects", {})) or "nothing"
        st.add(f"import {s['name']}", f"{d['format']} {d['status']}, {d['duration_s']:.1f} s: {rates}; "
               f"{len(d['issues'])} issue(s); hides {hidden}", [out / f"{s['name']}.qlog"])
    with_rotors = [n for n, (_, f) in flights.items() if f.has("motors") and f.has("imu")]
    first = max(with_rotors, key=lambda n: flights[n][1].imu.rate_hz, default=None)
    if first is not None:
        s, flight = flights[first]
        view = view_flight(flight, rrd, vehicle=s["vehicle"], recording_id=DEMO_RECORDING)
        st.add(f"view {first}", f"Rerun recording with {len(view.get('entities') or {})} entities; "
               f"open it with: rerun {rrd}", [rrd])
        _vibration(st, first, flight, rrd)
    for name, (s, flight) in flights.items():
        if flight.has("odometry") and flight.has("motors") and s["vehicle"] is not None:
            _fit(st, name, flight, s["vehicle"], rrd)
    real = find_real(REAL_DEMO_LOG)
    if real is not None:
        _real_log(st, real)
        for rel in REAL_IMPORTS:
            p = find_real(rel)
            if p is not None:
                _real_import(st, p)
    else:
        st.add("real log", f"skipped: {REAL_DEMO_LOG} not found under ../shared/data/real", [])
    for step in extra_steps:
        step(st, flights, rrd)
    for name, (s, flight) in flights.items():
        if s["truth"].get("effects") and s["vehicle"] is not None:
            _gap(st, name, flight, s, rrd)
    result = {"output": str(out), "samples": str(root), "steps": st.steps}
    _write_json(out / "demo.json", result)
    return result


def _fit(st: _Steps, name: str, flight, vehicle_path: Path, rrd: Path) -> None:
    from qlog.app.modelling import export_model, fit
    from qlog.vehicle import load_vehicle
    out = st.out
    veh = load_vehicle(vehicle_path)
    files = []
    for model in ("linear", "ssgpr"):
        d = fit([flight], veh, target="accel", model=model, out=out / f"{name}.{model}.model.json",
                png=out / f"{name}.{model}.fit.png", rerun=rrd if model == "ssgpr" else None,
                optimize=model == "ssgpr", recording_id=DEMO_RECORDING)
        files += [d["model_file"], d["png"]]
        h = d["holdout"]
        st.add(f"fit {name} ({model})", f"acceleration disturbance, hold-out RMS "
               f"{_fmt3(h['rms_before'])} -> {_fmt3(h['rms_after'])} m/s^2", [d["model_file"], d["png"]])
    c = export_model(out / f"{name}.ssgpr.model.json", out / f"{name}_model_c")
    st.add(f"export {name}", f"C99 model with Jacobian, Hessian-vector products and ISSGPR update: "
           f"{len(c['files'])} files", c["files"])


def _gap(st: _Steps, name: str, flight, sample: dict[str, Any], rrd: Path) -> None:
    from qlog.app.modelling import gap
    from qlog.vehicle import load_vehicle
    out = st.out / f"{name}.gap"
    d = gap(flight, load_vehicle(sample["vehicle"]), out_dir=out, png=True, rerun=rrd, recording_id=DEMO_RECORDING)
    _write_json(st.out / f"{name}.gap.json", d)
    named = "; ".join(f"{e['name']} {_params(e['parameters'])} (held-out gap {e['gap_before']:.3g} -> "
                      f"{e['gap_after']:.3g})" for e in d["effects"]) or "nothing"
    truth = ", ".join(f"{k} {_params(v)}" for k, v in sample["truth"]["effects"].items())
    st.add(f"gap {name}", f"named: {named}; truth: {truth}",
           [st.out / f"{name}.gap.json", d.get("vehicle_fitted")] + list(d.get("png", [])))


def _params(p: dict[str, Any]) -> str:
    return ", ".join(f"{k}={_fmt3(v) if isinstance(v, (list, tuple)) else f'{v:.3g}'}" for k, v in p.items())


def _fmt3(v) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def _real_import(st: _Steps, path: Path) -> None:
    flight = load(path)
    d = describe(flight, str(path))
    dest = st.out / f"real_{path.stem[:40]}.qlog"
    save_flight(flight, dest)
    rates = ", ".join(f"{k} {v['rate_hz']:.0f} Hz" for k, v in d["streams"].items())
    st.add(f"real {d['format']} log", f"{path.name}: {d['status']}, {d['duration_s']:.1f} s, "
           f"{len(flight.meta.segments)} flight(s): {rates}", [dest])


def _real_log(st: _Steps, path: Path) -> None:
    from qlog.app.vibration import spectrogram
    flight = load(path)
    d = describe(flight, str(path))
    spec = spectrogram(flight, png=st.out / "real_betaflight.spectrogram.png").to_dict()
    _write_json(st.out / "real_betaflight.spectrogram.json", spec)
    imu = d["streams"].get("imu", {})
    st.add("real Betaflight log", f"{path.name}: {d['duration_s']:.1f} s, imu {imu.get('rate_hz', 0):.0f} Hz "
           f"({imu.get('attrs', {}).get('role', '')}); rotor lines: "
           f"{'available' if spec['lines']['available'] else spec['lines']['unavailable']}",
           [st.out / "real_betaflight.spectrogram.png"])
