"""ArduPilot 4.5 / 4.6 harmonic notch: ``INS_HNTCH_*`` (second bank ``INS_HNTC2_*``).

ArduPilot derives one Q from FREQ and BW (``NotchFilter::calculate_A_and_Q``): with
r = FREQ / (FREQ - BW/2), Q = r / (r^2 - 1), and keeps it for every harmonic and centre.
Inverting, r = (1 + sqrt(1 + 4 Q^2)) / (2 Q) and BW = 2 FREQ (1 - 1/r) (Q 5: BW = 0.1905 FREQ;
ArduPilot's advice BW = FREQ/2 gives Q 1.71). Double / triple notches divide BW by 2 / 3 first.
"""

from __future__ import annotations

import math

from qlog.export.notch.shared import NotchSettings, clamp, fmt_value, header
from qlog.signal import notch as _notch

ARDUPILOT_VERSION = "ArduPilot 4.5 / 4.6 (HarmonicNotchFilter.cpp)"

ARDUPILOT_RANGES: dict[str, tuple[float, float]] = {
    "ENABLE": (0, 1), "MODE": (0, 5), "FREQ": (10.0, 495.0), "BW": (5.0, 250.0), "ATT": (5.0, 50.0),
    "HMNCS": (0, 65535), "REF": (0.0, 1.0), "OPTS": (0, 127), "FM_RAT": (0.1, 1.0),
}
"""ArduPilot ``INS_HNTCH_`` suffix -> documented range."""

_AP_OPT_DOUBLE, _AP_OPT_MULTI_SOURCE, _AP_OPT_LOOP_RATE, _AP_OPT_TRIPLE = 1, 2, 4, 16


def ardupilot_q(freq_hz: float, bw_hz: float) -> float:
    """ArduPilot's Q from FREQ and BW (``NotchFilter::calculate_A_and_Q``); 0 if FREQ <= BW/2."""
    return float(_notch.ardupilot_q(freq_hz, bw_hz))


def ardupilot_bw_for_q(freq_hz: float, q: float) -> float:
    """The BW that gives ArduPilot's notch quality ``q`` at base frequency FREQ (inverse of :func:`ardupilot_q`)."""
    r = (1.0 + math.sqrt(1.0 + 4.0 * q * q)) / (2.0 * q)
    return 2.0 * freq_hz * (1.0 - 1.0 / r)


def ardupilot_params(s: NotchSettings) -> tuple[dict[str, int | float], list[str]]:
    """ArduPilot harmonic-notch parameters (``INS_HNTCH_*``, ``INS_HNTC2_*``) and notes."""
    p: dict[str, int | float] = {}
    notes: list[str] = [("INS_HNTCH_ENABLE / INS_HNTC2_ENABLE need a reboot before the other parameters "
                         "appear: load this file, reboot, load it again")]
    opts = {1: 0, 2: _AP_OPT_DOUBLE, 3: _AP_OPT_TRIPLE}[s.composite_notches]
    hmncs = (1 << min(s.harmonics, 16)) - 1
    att = round(clamp(s.attenuation_db, 5.0, 50.0), 1)

    def bank(prefix: str, mode: int, ref: float, freq: float, options: int) -> None:
        freq = round(clamp(freq, 10.0, min(495.0, 0.48 * s.fs_hz)), 1)
        bw = round(clamp(s.composite_notches * ardupilot_bw_for_q(freq, s.q), 5.0, 250.0), 2)
        q_got = ardupilot_q(freq, bw / s.composite_notches)
        p.update({f"{prefix}_ENABLE": 1, f"{prefix}_MODE": mode, f"{prefix}_REF": ref, f"{prefix}_FREQ": freq,
                  f"{prefix}_BW": bw, f"{prefix}_ATT": att, f"{prefix}_HMNCS": hmncs, f"{prefix}_OPTS": options,
                  f"{prefix}_FM_RAT": 1.0})
        notes.append(f"{prefix}: FREQ {freq} Hz, BW {bw} Hz -> ArduPilot Q {q_got:.3f} for every harmonic "
                     f"(r = FREQ/(FREQ-BW/2), Q = r/(r^2-1); wanted {s.q:g}), depth ATT {att} dB")

    if s.mode in ("dynamic", "both"):
        bank("INS_HNTCH", 3, 1.0, s.min_hz, opts | _AP_OPT_MULTI_SOURCE | _AP_OPT_LOOP_RATE)
        notes.append("INS_HNTCH_MODE=3 ESC telemetry, REF=1 (unscaled), FREQ = lowest tracked fundamental, "
                     "OPTS bit 1 Multi-Source (one notch set per motor, as qlog), bit 2 update at loop rate")
    if s.mode in ("static", "both"):
        prefix = "INS_HNTCH" if s.mode == "static" else "INS_HNTC2"
        bank(prefix, 0, 0.0, s.static_f0_hz[0], opts)
        notes.append(f"{prefix}_MODE=0 fixed, REF=0: static harmonics of {s.static_f0_hz[0]:.1f} Hz")
    if s.harmonics > 16:
        notes.append("HMNCS covers 16 harmonics at most")
    return p, notes


def render_ardupilot(s: NotchSettings) -> str:
    """ArduPilot ``.param`` text (``NAME,VALUE`` lines, ``#`` comments)."""
    params, notes = ardupilot_params(s)
    head = header(s, "ArduPilot", ARDUPILOT_VERSION, notes)
    return "".join(f"# {ln}\n" for ln in head) + "".join(f"{k},{fmt_value(v)}\n" for k, v in params.items())
