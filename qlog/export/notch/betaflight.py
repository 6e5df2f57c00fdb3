"""Betaflight 4.5 / 2025.12 RPM filter and static gyro notches, as CLI ``set`` lines.

Betaflight takes Q directly, in hundredths: ``rpm_filter_q`` = 100 Q. Its notch (thesis A.4) has a
-3 dB width fs/pi atan(sin(w0) / 2Q), which collapses towards Nyquist.
"""

from __future__ import annotations

import math
from typing import Any

from qlog.export.notch.shared import NotchSettings, clamp, header, static_slots

BETAFLIGHT_VERSION = "Betaflight 4.5 / 2025.12 CLI"

BETAFLIGHT_RANGES: dict[str, tuple[int, int]] = {
    "rpm_filter_harmonics": (0, 3), "rpm_filter_q": (250, 3000), "rpm_filter_min_hz": (30, 200),
    "rpm_filter_fade_range_hz": (0, 1000), "rpm_filter_lpf_hz": (100, 500), "rpm_filter_weights": (0, 100),
    "motor_poles": (4, 255), "gyro_notch1_hz": (0, 1000), "gyro_notch1_cutoff": (0, 1000),
    "gyro_notch2_hz": (0, 1000), "gyro_notch2_cutoff": (0, 1000),
}
"""Betaflight CLI setting -> allowed range (``rpm_filter_weights``: each element)."""


def betaflight_settings(s: NotchSettings) -> tuple[dict[str, Any], list[str]]:
    """Betaflight CLI settings (name -> value as the CLI prints it) and notes."""
    p: dict[str, Any] = {}
    notes: list[str] = []
    if s.mode in ("dynamic", "both"):
        h = min(s.harmonics, 3)
        w = s.harmonic_weights or (1.0,) * s.harmonics
        weights = [round(clamp(100.0 * w[k], 0, 100)) if k < h else 0 for k in range(3)]
        lpf = 500.0 if s.rpm_smoothing_tau_s == 0 else 1.0 / (2.0 * math.pi * s.rpm_smoothing_tau_s)
        p.update({"dshot_bidir": "ON", "motor_poles": int(clamp(s.motor_poles, 4, 255)),
                  "rpm_filter_harmonics": h, "rpm_filter_weights": ",".join(map(str, weights)),
                  "rpm_filter_q": round(clamp(100.0 * s.q, 250, 3000)),
                  "rpm_filter_min_hz": round(clamp(s.min_hz, 30, 200)),
                  "rpm_filter_fade_range_hz": round(clamp(s.fade_range_hz, 0, 1000)),
                  "rpm_filter_lpf_hz": round(clamp(lpf, 100, 500))})
        notes.append(f"rpm_filter_q={p['rpm_filter_q']} is Q {p['rpm_filter_q'] / 100:g} (hundredths); Betaflight's "
                     f"notch narrows towards Nyquist at fixed Q (-3 dB width fs/pi atan(sin(w0)/2Q))")
        if s.harmonics > 3:
            notes.append(f"Betaflight filters 3 harmonics at most; harmonics 4..{s.harmonics} are not filtered")
        notes.append(f"rpm_filter_lpf_hz={p['rpm_filter_lpf_hz']}: PT1 on the RPM; qlog's smoothing "
                     f"tau {s.rpm_smoothing_tau_s:g} s is a {lpf:.0f} Hz cutoff (range 100..500)")
        notes.append("rpm_filter_weights is new in 4.5: drop that line for 4.3 / 4.4")
    if s.mode in ("static", "both"):
        for slot, (k, f0) in enumerate(static_slots(s, 2, 1000.0), start=1):
            hz = round(f0)
            cut = round(hz * (math.sqrt(1.0 + 4.0 * s.q * s.q) - 1.0) / (2.0 * s.q))
            p[f"gyro_notch{slot}_hz"], p[f"gyro_notch{slot}_cutoff"] = hz, cut
            notes.append(f"gyro_notch{slot}: harmonic {k} at {hz} Hz, lower cutoff {cut} Hz "
                         f"(Q = f c/(f^2 - c^2) = {hz * cut / (hz * hz - cut * cut):.2f})")
    return p, notes


def render_betaflight(s: NotchSettings) -> str:
    """Betaflight CLI text: ``set name = value`` lines and ``save``."""
    params, notes = betaflight_settings(s)
    head = header(s, "Betaflight", BETAFLIGHT_VERSION, notes)
    return ("".join(f"# {ln}\n" for ln in head) + "".join(f"set {k} = {v}\n" for k, v in params.items())
            + "save\n")
