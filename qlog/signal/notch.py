"""Biquad notch design in the PX4, Betaflight and ArduPilot formulations, and their responses.

Filters are second-order sections ``[b0, b1, b2, 1, a1, a2]`` (scipy's sos layout), so a bank
is an (K, 6) array usable with ``scipy.signal.sosfilt`` / ``sosfreqz`` and with the C biquads.

Forms (w = 2 pi f0 / fs):

- ``"px4"``: thesis (A.2)-(A.3), beta = tan(w / 2Q); PX4 ``NotchFilter::setParameters`` with
  BW = f0 / Q, identical to ``scipy.signal.iirnotch``. Its -3 dB width is exactly f0 / Q.
- ``"betaflight"``: thesis (A.4)-(A.5), beta = sin(w) / 2Q (RBJ cookbook, Betaflight
  ``biquadFilterInit(FILTER_NOTCH)``); ``"betaflight_fast"`` uses ``fasttrig``. Same zeros, but
  the -3 dB width is 2 atan(sin(w) / 2Q) fs / 2 pi: it follows sin(w) and collapses near Nyquist.
- ``"px4_fast"``: (A.2)-(A.3) with ``tan_approx`` / ``cos_approx`` (thesis Table A.1).
- ``"ardupilot"``: ArduPilot ``NotchFilter::init_with_A_and_Q`` (master, 2024-25): RBJ with finite
  depth A = 10^(-ATT/40), b0 = (1 + alpha A^2) / (1 + alpha), b2 = (1 - alpha A^2) / (1 + alpha),
  alpha = sin(w) / 2Q', where Q' comes from ``calculate_A_and_Q``'s bandwidth-in-octaves rule
  applied to BW = f0 / q: Q' = 2q (2q - 1) / (4q - 1) (BW = f0/2 gives Q' = 1.71).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from scipy import optimize, signal

from qlog.signal.fasttrig import cos_approx, sin_approx, tan_approx

__all__ = [
    "FORMS",
    "ardupilot_bank",
    "ardupilot_q",
    "bank_metrics",
    "design_comparison",
    "design_notch",
    "notch_metrics",
    "notch_response",
]

FORMS = ("px4", "px4_fast", "betaflight", "betaflight_fast", "ardupilot")
DEPTH_FLOOR_DB = -300.0
"""Depths are floored here so that an exact zero stays a finite (JSON-able) number."""


def ardupilot_q(f0_hz: float | np.ndarray, bandwidth_hz: float | np.ndarray) -> np.ndarray:
    """ArduPilot's notch Q from centre and bandwidth (``NotchFilter::calculate_A_and_Q``).

    octaves = 2 log2(f0 / (f0 - BW/2)); Q = sqrt(2^octaves) / (2^octaves - 1). 0 where f0 <= BW/2
    (the firmware then leaves the notch uninitialised).
    """
    f0 = np.asarray(f0_hz, dtype=np.float64)
    bw = np.asarray(bandwidth_hz, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (f0 / (f0 - bw / 2.0)) ** 2  # 2^octaves
        q = np.sqrt(p) / (p - 1.0)
    return np.where(f0 > 0.5 * bw, q, 0.0)


def design_notch(
    f0_hz: float | np.ndarray,
    fs_hz: float,
    q: float | np.ndarray,
    form: str = "px4",
    depth_db: float | None = None,
) -> np.ndarray:
    """Design biquad notch(es) as second-order sections.

    Parameters
    ----------
    f0_hz : float or array_like (...)
        Centre frequencies, Hz; each must satisfy 0 < f0 < fs/2.
    fs_hz : float
        Sample rate, Hz.
    q : float or array_like, broadcast with ``f0_hz``
        Quality factor f0 / bandwidth (for ``"ardupilot"`` the nominal ratio FREQ/BW, converted
        by :func:`ardupilot_q`).
    form : {"px4", "px4_fast", "betaflight", "betaflight_fast", "ardupilot"}
    depth_db : float, optional
        ArduPilot's attenuation ATT in dB (default 40); only valid with ``form="ardupilot"``.

    Returns
    -------
    sos : ndarray (..., 6)
        ``[b0, b1, b2, 1, a1, a2]`` per notch, float64.

    Raises
    ------
    ValueError
        Unknown form, fs <= 0, q <= 0, f0 outside (0, fs/2), or depth_db with a non-ArduPilot form.
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if not fs_hz > 0:
        raise ValueError(f"fs_hz must be > 0, got {fs_hz}")
    f0, qq = np.broadcast_arrays(np.asarray(f0_hz, dtype=np.float64), np.asarray(q, dtype=np.float64))
    if not np.all(qq > 0):
        raise ValueError("q must be > 0")
    if not np.all((f0 > 0) & (f0 < fs_hz / 2)):
        bad = f0[~((f0 > 0) & (f0 < fs_hz / 2))].ravel()[0]
        raise ValueError(f"f0_hz must be in (0, fs/2 = {fs_hz / 2:g}) Hz, got {bad:g}")
    if depth_db is not None and form != "ardupilot":
        raise ValueError(f"depth_db applies to form='ardupilot' only, got form={form!r}")
    w = 2.0 * np.pi * f0 / fs_hz
    if form in ("px4", "px4_fast"):
        tan_, cos_ = (np.tan, np.cos) if form == "px4" else (tan_approx, cos_approx)
        beta = tan_(w / (2.0 * qq))  # thesis (A.2)
        cw = cos_(w)
        a_sq = np.ones_like(w)
    else:
        sin_, cos_ = (sin_approx, cos_approx) if form == "betaflight_fast" else (np.sin, np.cos)
        if form == "ardupilot":
            if np.any(qq <= 0.5):
                raise ValueError("form='ardupilot' needs q = FREQ/BW > 0.5 (ArduPilot leaves the notch off)")
            qq = 2 * qq * (2 * qq - 1) / (4 * qq - 1)  # == ardupilot_q(f0, f0 / q)
            a_sq = np.full_like(w, 10.0 ** (-(40.0 if depth_db is None else depth_db) / 20.0))
        else:
            a_sq = np.ones_like(w)
        beta = sin_(w) / (2.0 * qq)  # thesis (A.4)
        cw = cos_(w)
    g = 1.0 / (1.0 + beta)  # thesis (A.3) / (A.5)
    sos = np.empty(w.shape + (6,))
    sos[..., 0] = (1.0 + beta * a_sq) * g if form == "ardupilot" else g
    sos[..., 1] = -2.0 * cw * g
    sos[..., 2] = (1.0 - beta * a_sq) * g if form == "ardupilot" else g
    sos[..., 3] = 1.0
    sos[..., 4] = -2.0 * cw * g
    sos[..., 5] = (1.0 - beta) * g
    return sos


def ardupilot_bank(
    base_hz: float,
    fs_hz: float,
    bandwidth_hz: float,
    attenuation_db: float = 40.0,
    harmonics: Iterable[int] = (1, 2, 3),
    composite: int = 1,
) -> np.ndarray:
    """Static ArduPilot harmonic notch bank (``HarmonicNotchFilter::init`` + ``update``).

    A and Q come from (FREQ, BW / composite); double notches sit at h f (1 -+ s), triple at
    h f and h f (1 -+ s), with spread s = BW / (32 FREQ); notches at or above 0.48 fs are dropped.

    Returns
    -------
    sos : ndarray (K, 6) in the firmware's order (per harmonic, centre first for triple).
    """
    if composite not in (1, 2, 3):
        raise ValueError(f"composite must be 1, 2 or 3, got {composite}")
    nyq = 0.48 * fs_hz
    base = min(max(base_hz, 0.52 * bandwidth_hz), nyq)
    spread = bandwidth_hz / (32.0 * base)
    qa = float(ardupilot_q(base, bandwidth_hz / composite))
    if qa <= 0:
        raise ValueError(f"ArduPilot needs FREQ > BW / 2 / composite, got FREQ={base_hz}, BW={bandwidth_hz}")
    mults = {1: (1.0,), 2: (1 - spread, 1 + spread), 3: (1.0, 1 - spread, 1 + spread)}[composite]
    rows = []
    for h in harmonics:
        centre = base * h
        if centre >= nyq:
            continue
        for m in mults:
            f = centre * m
            if 0 < f < fs_hz / 2:
                rows.append(_ardupilot_sos(f, fs_hz, qa, attenuation_db))
    return np.array(rows).reshape(-1, 6)


def _ardupilot_sos(f0_hz: float, fs_hz: float, q_ap: float, attenuation_db: float) -> np.ndarray:
    a_sq = 10.0 ** (-attenuation_db / 20.0)
    w = 2 * math.pi * f0_hz / fs_hz
    alpha = math.sin(w) / (2 * q_ap)
    g = 1.0 / (1.0 + alpha)
    c = -2.0 * math.cos(w) * g
    return np.array([(1 + alpha * a_sq) * g, c, (1 - alpha * a_sq) * g, 1.0, c, (1 - alpha) * g])


def notch_response(sos: np.ndarray, f_hz: np.ndarray | Sequence[float], fs_hz: float) -> np.ndarray:
    """Complex response H(f) of a cascade ``sos`` (K, 6) (or one section (6,)) at ``f_hz``."""
    _, h = signal.sosfreqz(np.atleast_2d(sos), worN=np.asarray(f_hz, dtype=np.float64), fs=fs_hz)
    return h


def _group_delay_s(sos: np.ndarray, f_hz: np.ndarray, fs_hz: float) -> np.ndarray:
    # numerical -d(phase)/d(omega) of the cascade, robust where a single section's formula is singular
    df = 1e-3
    ph1 = np.unwrap(np.angle(notch_response(sos, f_hz - df, fs_hz)))
    ph2 = np.unwrap(np.angle(notch_response(sos, f_hz + df, fs_hz)))
    d = np.angle(np.exp(1j * (ph2 - ph1)))
    return -d / (2 * np.pi * 2 * df)


def _minus3db_edges(sos: np.ndarray, f0: float, fs_hz: float) -> tuple[float, float]:
    def g(f: float) -> float:
        return float(np.abs(notch_response(sos, [f], fs_hz))[0] ** 2 - 0.5)

    if g(f0) >= 0:
        return math.nan, math.nan
    lo_end, hi_end = 1e-6 * fs_hz, fs_hz / 2 * (1 - 1e-9)
    lo = optimize.brentq(g, lo_end, f0, xtol=1e-9) if g(lo_end) > 0 else math.nan
    hi = optimize.brentq(g, f0, hi_end, xtol=1e-9) if g(hi_end) > 0 else math.nan
    return lo, hi


def notch_metrics(
    sos: np.ndarray, f0_hz: float, fs_hz: float, control_freqs_hz: Sequence[float] = (10.0, 30.0, 50.0)
) -> dict:
    """Frequency-response metrics of one notch section (6,).

    Returns
    -------
    dict with ``f0_hz``; ``width_3db_hz`` (between the |H|^2 = 1/2 points; NaN if the notch is
    shallower than 3 dB) and the edges ``f_lo_hz`` / ``f_hi_hz``; ``depth_db`` (20 log10 |H(f0)|,
    floored at -300); ``phase_lag_deg`` and ``group_delay_ms`` at each control frequency (keys
    are the frequencies formatted as ``"10"``, ``"30"`` ...; positive = lag / delay).
    """
    lo, hi = _minus3db_edges(sos, f0_hz, fs_hz)
    fc = np.asarray(control_freqs_hz, dtype=np.float64)
    h0 = abs(notch_response(sos, [f0_hz], fs_hz)[0])
    return {
        "f0_hz": float(f0_hz),
        "width_3db_hz": float(hi - lo),
        "f_lo_hz": float(lo),
        "f_hi_hz": float(hi),
        "depth_db": float(max(20 * math.log10(max(h0, 1e-300)), DEPTH_FLOOR_DB)),
        "phase_lag_deg": _by_freq(fc, -np.degrees(np.angle(notch_response(sos, fc, fs_hz)))),
        "group_delay_ms": _by_freq(fc, 1e3 * _group_delay_s(sos, fc, fs_hz)),
    }


def bank_metrics(
    sos: np.ndarray, fs_hz: float, control_freqs_hz: Sequence[float] = (10.0, 30.0, 50.0)
) -> dict:
    """Phase lag (deg) and group delay (ms) of a whole cascade (K, 6) at the control frequencies."""
    fc = np.asarray(control_freqs_hz, dtype=np.float64)
    sos = np.atleast_2d(sos)
    if len(sos) == 0:
        zero = _by_freq(fc, np.zeros_like(fc))
        return {"phase_lag_deg": zero, "group_delay_ms": dict(zero)}
    return {
        "phase_lag_deg": _by_freq(fc, -np.degrees(np.unwrap(np.angle(notch_response(sos, fc, fs_hz))))),
        "group_delay_ms": _by_freq(fc, 1e3 * _group_delay_s(sos, fc, fs_hz)),
    }


def design_comparison(
    f0_hz: Sequence[float],
    fs_hz: float,
    q: float,
    forms: Sequence[str] = ("px4", "betaflight", "ardupilot"),
    depth_db: float = 40.0,
    control_freqs_hz: Sequence[float] = (10.0, 30.0, 50.0),
) -> list[dict]:
    """Per-notch comparison table of a bank designed in each formulation at fixed Q.

    Returns one row per centre frequency: ``{"f0_hz", "nominal_width_hz" (f0/q), "<form>": metrics}``
    with :func:`notch_metrics` per form; centres at or above fs/2 get ``"aliased": True`` and
    no metrics (no firmware places them).
    """
    rows = []
    for f0 in f0_hz:
        row: dict = {"f0_hz": float(f0), "nominal_width_hz": float(f0 / q), "aliased": bool(f0 >= fs_hz / 2)}
        if not row["aliased"]:
            for form in forms:
                sos = design_notch(f0, fs_hz, q, form=form, depth_db=depth_db if form == "ardupilot" else None)
                row[form] = notch_metrics(sos, f0, fs_hz, control_freqs_hz)
        rows.append(row)
    return rows


def _by_freq(f: np.ndarray, v: np.ndarray) -> dict[str, float]:
    return {f"{x:g}": float(y) for x, y in zip(f, v)}
