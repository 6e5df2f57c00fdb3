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
