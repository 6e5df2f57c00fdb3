"""Plain-text renderings of command results (for stderr)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qlog.vibration.notch_result import NotchReport
from qlog.vibration.spectrogram import SpectrogramReport


def info_text(d: dict[str, Any]) -> str:
    """Human summary of a describe() dict."""
    if d.get("status") in ("skipped", "error"):
        return f"{d['path']}: {d['status']}: {d.get('reason', '')}"
    lines = [f"{d.get('path') or d.get('name')}: {d.get('format', '')} ({d.get('status')}), "
             f"{d['duration_s']:.2f} s, clock: {d.get('clock')}"]
    if d.get("output"):
        lines.append(f"  saved to {d['output']}")
    rep = d.get("report", {})
    if rep.get("layout"):
        lines.append(f"  layout: {rep['layout']}")
    if rep.get("records_read"):
        lines.append(f"  records: {rep['records_read']} read, {rep.get('records_kept', 0)} kept, "
                     f"{rep.get('records_skipped', 0)} skipped {rep.get('skipped_reasons') or ''}")
    streams = d.get("streams", {})
    width = max([12, *map(len, streams)])  # every name fits: odometry_groundtruth_att is 24
    for name, s in streams.items():
        nom = f" (nominal {s['nominal_hz']:.1f})" if s.get("nominal_hz") else ""
        extra = ", ".join(f"{k} {s[k]}" for k in ("gaps", "duplicates", "out_of_order") if s.get(k))
        lines.append(f"  {name:<{width}} {s['rows']:>9} rows {s['rate_hz']:>9.2f} Hz{nom} {s['duration_s']:>9.2f} s  "
                     f"{', '.join(s['fields'])}" + (f"  [{extra}]" if extra else ""))
    sources = d.get("sources") or []
    if len(sources) > 1:
        from qlog.sync.align import summarize_alignment
        for src in sources:
            lines.append(f"  source {src['path']} ({src['format']}): {summarize_alignment(src.get('alignment') or {})}")
    for c in rep.get("conversions", []):
        lines.append(f"  converted: {c}")
    for i in d.get("issues", []):
        lines.append(f"  ! {i['kind']}: {i['message']}" + (f" ({i['where']})" if i.get("where") else ""))
    return "\n".join(lines)


def simulate_text(d: dict[str, Any]) -> str:
    eff = ", ".join(d["effects"]) or "none"
    return (f"simulated {d['scenario']} ({d['duration_s']:.1f} s, seed {d['seed']}, hidden effects: {eff}) "
            f"-> {d['output']}")


def demo_text(d: dict[str, Any]) -> str:
    lines = [f"qlog demo -> {d['output']}"]
    for step in d.get("steps", []):
        lines.append(f"  {step['name']}: {step['summary']}")
    return "\n".join(lines)


def spectrogram_text(r: SpectrogramReport) -> str:
    """Human summary of a spectrogram report."""
    lines = [f"spectrogram of {r.stream} at {r.fs_hz:.0f} Hz: {r.frames} frames, "
             f"{r.resolution_hz:.2f} Hz resolution"]
    li = r.lines
    if r.rpm_estimate:
        lines.append(f"  {r.rpm_estimate}")
    if not li.available:
        reason = str(li.unavailable).removeprefix("unavailable because ")
        lines.append(f"  rotor lines unavailable because {reason}")
    else:
        lines.append(f"  rotor lines from {li.motors} ({li.source}), {li.n_motors} motors x "
                     f"{li.harmonics} harmonics")
        if r.rpm_scale is not None and r.rpm_scale.message:
            lines.append(f"  rpm scale: {r.rpm_scale.message}")
    for a in r.axes:
        noisy = ", ".join(f"{h['harmonic']}x{' (aliased)' if h.get('aliased') else ''}"
                          for h in a.groups if h.get("carries_noise"))
        nf = a.noise_floor.density
        lines.append(f"  {a.axis:<8} floor {nf if nf is not None else float('nan'):.3g} {a.noise_floor.density_unit}"
                     f"; harmonics carrying noise: {noisy or 'none'}")
    if r.png:
        lines.append(f"  figure: {r.png}")
    return "\n".join(lines)


def notch_text(r: NotchReport) -> str:
    """Human summary of a notch report."""
    s = r.settings
    lines = [f"notch bank: {s.harmonics} harmonics x {len(s.median_rpm)} motors, Q {s.q}, "
             f"{s.formula} form, fs {s.fs_hz:.0f} Hz, RPM from {r.motors_stream} ({s.rpm_source})"]
    if r.rpm_estimate:
        lines.append(f"  {r.rpm_estimate}")
    var = r.variance
    stages = [k for k in ("raw", "static", "dynamic") if k in var]
    lines.append("  variance     " + "".join(f"{k:>12}" for k in stages))
    for axis in var["raw"]:
        lines.append(f"  {axis:<12} " + "".join(f"{var[k][axis]:>12.4g}" for k in stages))
    att = [h for h in r.harmonics if h.motor == 1]
    # NaN is what the JSON shows as null: no energy, or no dynamic stage
    measured = [h for h in att if _finite(h.band_energy_raw) and h.band_energy_raw != 0
                and _finite(h.attenuation_db.get("dynamic"))]
    if measured:
        lines.append("  motor 1 attenuation, dB: " + ", ".join(
            f"{h.harmonic}x {h.attenuation_db['dynamic']:.0f}" + (" (aliased)" if h.aliased else "")
            for h in measured))
    elif att:
        lines.append("  motor 1 attenuation unavailable because there is no energy at its rotor lines")
    lag = (r.phase_lag_deg.get("dynamic_at_median_rpm") or {}).get("phase_lag_deg")
    if lag:
        lines.append("  phase lag of the dynamic cascade: " + ", ".join(f"{v:.1f} deg at {k} Hz" for k, v in lag.items()))
    opt = None if r.optimize is None else r.optimize.choice
    if opt:
        lines.append(f"  optimised: Q {opt.q}, {opt.harmonics} harmonics, residual {opt.residual_db:.1f} dB, "
                     f"lag {opt.phase_lag_deg:.1f} deg")
    for n in r.notes:
        lines.append(f"  note: {n}")
    if r.exported:
        lines.append(f"  exported {r.exported.target}: {', '.join(r.exported.files)}")
    return "\n".join(lines)


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


def view_text(d: dict[str, Any]) -> str:
    rows = d.get("entities") or {}
    return (f"wrote {d.get('path')} ({d.get('bytes', 0) / 1e6:.1f} MB, {len(rows)} entities); "
            f"open it with: rerun {d.get('path')}")


def fit_text(d: dict[str, Any]) -> str:
    if "flights" in d and "holdout" not in d:
        a = d.get("all", {})
        return (f"applied {d.get('model_file')} ({d.get('target')}, {d.get('model')}): RMS before "
                f"{_vec(a.get('rms_before'))} -> after {_vec(a.get('rms_after'))}")
    h, t = d["holdout"], d["train"]
    lines = [f"{d['target']} disturbance, {d['model']} on {', '.join(d.get('features', []))} ({d.get('unit', '')}):",
             f"  hold-out RMS {_vec(h['rms_before'])} -> {_vec(h['rms_after'])}",
             f"  train    RMS {_vec(t['rms_before'])} -> {_vec(t['rms_after'])}  (train)"]
    base = d.get("baselines") or {}
    obs = base.get("observer")
    if obs:
        lines.append(f"  observer baseline: RMS error {_vec(obs.get('rms_error'))}, lag {_vec(obs.get('lag_ms'), 0)} ms; "
                     f"model lag {_vec((base.get('model') or {}).get('lag_ms'), 0)} ms")
    for k in ("model_file", "png", "rerun"):
        if d.get(k):
            lines.append(f"  {k}: {d[k]}")
    return "\n".join(lines)


def _vec(v: Any, nd: int = 3) -> str:
    if v is None:
        return "n/a"
    return "[" + ", ".join("n/a" if x is None else f"{x:.{nd}f}" for x in v) + "]"


def gap_text(d: Mapping[str, Any]) -> str:
    """The one text rendering of a gap result (:meth:`qlog.gap.GapReport.to_dict`): held-out gap per
    channel, the named effects with their parameters, what is not identifiable or left over."""
    lines = ["sim-vs-real gap (held-out RMS; m/s^2 translational, rad/s^2 rotational):"]
    for ch, g in (d.get("gap") or {}).items():
        if g is None:
            lines.append(f"  {ch:<14} not available from this log")
        else:
            closed = (1 - g["after"] / g["before"]) * 100 if g.get("before") else 0.0
            lines.append(f"  {ch:<14} {g['before']:.4g} -> {g['after']:.4g}  ({closed:.0f}% closed)")
    effects = d.get("effects") or []
    if not effects:
        lines.append("  named effects: none (nothing beyond noise that the catalog explains)")
    for e in effects:
        params = "; ".join(f"{k} = {_fmt_param(v)} +- {_fmt_param(e.get('ci95', {}).get(k))}"
                           for k, v in e["parameters"].items())
        lines.append(f"  + {e['name']} ({e.get('channel')}): {params}; gap {e['gap_before']:.4g} -> {e['gap_after']:.4g}")
    if d.get("not_identifiable"):
        lines.append(f"  not identifiable from this flight: {', '.join(map(str, d['not_identifiable']))}")
    for ch, u in (d.get("unexplained") or {}).items():
        if u is not None:
            lines.append(f"  left over ({ch}): {u}")
    if d.get("vehicle_fitted"):
        lines.append(f"  fitted vehicle: {d['vehicle_fitted']}")
    return "\n".join(lines)


def _fmt_param(v: Any) -> str:
    if v is None:
        return "?"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
    return f"{v:.3g}"
