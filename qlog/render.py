"""Plain-text renderings of command results (for stderr)."""

from __future__ import annotations

from typing import Any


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
    for name, s in d.get("streams", {}).items():
        nom = f" (nominal {s['nominal_hz']:.1f})" if s.get("nominal_hz") else ""
        extra = ", ".join(f"{k} {s[k]}" for k in ("gaps", "duplicates", "out_of_order") if s.get(k))
        lines.append(f"  {name:<12} {s['rows']:>9} rows {s['rate_hz']:>9.2f} Hz{nom} {s['duration_s']:>9.2f} s  "
                     f"{', '.join(s['fields'])}" + (f"  [{extra}]" if extra else ""))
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


def spectrogram_text(d: dict[str, Any]) -> str:
    lines = [f"spectrogram of {d['stream']} at {d['fs_hz']:.0f} Hz: {d['frames']} frames, "
             f"{d['resolution_hz']:.2f} Hz resolution"]
    li = d["lines"]
    if not li["available"]:
        lines.append(f"  rotor lines unavailable because {li['unavailable']}")
    else:
        lines.append(f"  rotor lines from {li['motors']} ({li['source']}), {li['n_motors']} motors x "
                     f"{li['harmonics']} harmonics")
        rs = d.get("rpm_scale") or {}
        if rs.get("message"):
            lines.append(f"  rpm scale: {rs['message']}")
    for axis, a in d["axes"].items():
        noisy = ", ".join(f"{h['harmonic']}x{' (aliased)' if h.get('aliased') else ''}"
                          for h in a.get("groups", []) if h.get("carries_noise"))
        nf = a["noise_floor"]["density"]
        lines.append(f"  {axis:<8} floor {nf if nf is not None else float('nan'):.3g} {a['noise_floor']['density_unit']}"
                     f"; harmonics carrying noise: {noisy or 'none'}")
    if d.get("png"):
        lines.append(f"  figure: {d['png']}")
    return "\n".join(lines)
