"""The measured signals a disturbance target is built from (helpers of :mod:`qlog.dynamics.targets`).

stream lookup        the first stream of a kind holding a field; MissingDataError naming what is there
signal helpers       adapters of qlog.measure: low-pass, anti-aliased grid, zero-order hold, notch
in-air selection     take-off..landing segments trimmed at both ends, ground-supported samples dropped
collective thrust    mass-normalised thrust u from the rotors, thrust_n or a calibrated thrust_norm
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog import measure
from qlog import rotations as rot
from qlog.dynamics.nominal import rotor_forces_n
from qlog.errors import MissingDataError
from qlog.flight import Flight, Stream, kind_of
from qlog.timebase import estimate_rate
from qlog.timebase import resample as timebase_resample
from qlog.units import G0_M_S2
from qlog.vehicle import Vehicle

# -- stream lookup -----------------------------------------------------------------------------------------

def find_stream(flight: Flight, kind: str, fieldname: str) -> tuple[str, Stream] | None:
    """The stream of ``kind`` holding ``fieldname``: the plain name first, then suffixed ones."""
    names = sorted((n for n in flight.streams if kind_of(n) == kind), key=lambda n: (n != kind, n))
    for n in names:
        s = flight.streams[n]
        if len(s) >= 2 and getattr(s, fieldname, None) is not None:
            return n, s
    return None


def array_of(stream: Stream, fieldname: str) -> np.ndarray:
    """The array field ``fieldname`` of a stream :func:`find_stream` returned (it is present there)."""
    a = getattr(stream, fieldname, None)
    if a is None:
        raise MissingDataError(f"stream {stream.kind} has no {fieldname}; it has {', '.join(stream.arrays())}")
    return np.asarray(a)


def inventory(flight: Flight) -> str:
    parts = [f"{n}({', '.join(s.arrays())})" for n, s in flight.streams.items()]
    return "; ".join(parts) or "no streams"


def missing_data(what: str, needs: str, flight: Flight) -> MissingDataError:
    return MissingDataError(f"{what} needs {needs}; flight {flight.meta.name or '<unnamed>'} has "
                            f"{inventory(flight)}")


# -- signal helpers (thin adapters of qlog.measure, on the signal's own stamps) --------------------------

def lowpass(t_s: np.ndarray, x: np.ndarray, cutoff_hz: float, zero_phase: bool = True) -> np.ndarray:
    """:func:`qlog.measure.lowpass` at the rate of the stamps ``t_s``."""
    return measure.lowpass(x, estimate_rate(t_s), cutoff_hz, zero_phase)


def resample(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """:func:`qlog.timebase.resample` holding the end values: a target's grid may reach a little past a
    stream's span (the streams of one flight start and stop at slightly different stamps)."""
    return timebase_resample(t_src, x, t_dst, outside="hold")


to_grid = measure.to_grid
hold_last = measure.hold_last


def savgol_window_s(t_s: np.ndarray, window_s: float, polyorder: int) -> float:
    """The window savgol_derivative actually uses (odd, > polyorder samples), s."""
    dt = 1.0 / estimate_rate(t_s)
    w = max(round(window_s / dt), polyorder + 2)
    w += 1 - w % 2
    return min(w, t_s.size - 1 + t_s.size % 2) * dt


def white_noise_std(x: np.ndarray) -> float:
    """White-noise std from the median absolute third difference (var of diff3 of white noise = 20 s^2)."""
    d3 = np.diff(x, n=3, axis=0)
    return max(float(np.median(np.abs(d3))) * 1.4826 / math.sqrt(20.0), 1e-9)


EDGE_S = 2.0
"""Trim at each end of a take-off..landing segment, s: land detectors declare take-off while the
thrust is still spooling up on the ground and landing after touch-down (PX4 SITL: ~1.9 s each)."""

MIN_THRUST_G = 0.5
"""Inside segments, samples with a thrust below this fraction of the weight count as ground-supported."""


def in_air_mask(flight: Flight, t_s: np.ndarray, trim_s: float, enabled: bool) -> tuple[np.ndarray, str]:
    """Mask of samples inside take-off..landing segments, max(trim_s, EDGE_S) away from each end.

    Without segments: the whole log less ``trim_s / 2`` at each end (where a smoothing window is one-sided).
    """
    segs = tuple(flight.meta.segments) if enabled else ()
    if not segs:
        h = 0.5 * trim_s
        inner = (t_s >= t_s[0] + h) & (t_s <= t_s[-1] - h) if t_s.size else np.ones(0, dtype=bool)
        return inner, f"whole log (no take-off/landing segments), {h:.3g} s trimmed at each end"
    trim = max(trim_s, EDGE_S)
    mask = np.zeros(t_s.size, dtype=bool)
    for a, b in segs:
        mask |= (t_s >= a + trim) & (t_s <= b - trim)
    return mask, (f"in-air segments {[list(map(float, s)) for s in segs]}, trimmed {trim:.3g} s at each end, "
                  f"samples with thrust < {MIN_THRUST_G:g} g dropped")


def thrust_floor(flight: Flight, u: np.ndarray, enabled: bool) -> np.ndarray:
    """Samples whose mass-normalised thrust can carry MIN_THRUST_G of the weight (all without segments)."""
    if not (enabled and flight.meta.segments):
        return np.ones(u.size, dtype=bool)
    return u >= MIN_THRUST_G * G0_M_S2


def attitude_at(flight: Flight, t_s: np.ndarray) -> tuple[np.ndarray, str] | None:
    found = find_stream(flight, "odometry", "q_wb")
    if found is None:
        return None
    name, s = found
    return rot.slerp(t_s, s.t_s, array_of(s, "q_wb")), name


# -- thrust ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ThrustSource:
    t_s: np.ndarray
    u: np.ndarray            # (M,) m/s^2 mass-normalised thrust, or raw thrust_norm when calibrate
    calibrate: bool
    rpm: tuple[np.ndarray, np.ndarray] | None  # rotor speeds (t, (M, n)) the vehicle turns at
    info: dict[str, Any]


def rotor_rpm(flight: Flight, vehicle: Vehicle | None) -> tuple[np.ndarray, np.ndarray, dict] | None:
    found = find_stream(flight, "motors", "rpm")
    if found is None:
        return None
    name, m = found
    src = str(m.attrs.get("rpm_source", "unknown"))
    tau = float(vehicle.time_constant_s) if vehicle is not None else 0.0
    lagged = src == "commanded" and tau > 0
    rpm = measure.rotor_speeds_rpm(m.t_s, array_of(m, "rpm"), tau, commanded=lagged)
    info = {"stream": name, "rpm_source": src,
            "rotor_lag": f"first-order lag tau = {tau:g} s applied to the commands" if lagged else "none"}
    return m.t_s, rpm, info


def thrust_source(flight: Flight, vehicle: Vehicle | None, thrust: str,
                  hover_thrust: float | None) -> ThrustSource:
    rotors = rotor_rpm(flight, vehicle)
    if thrust == "auto":
        if vehicle is not None and rotors is not None:
            thrust = "rotors"
        elif vehicle is not None and find_stream(flight, "thrust", "thrust_n") is not None:
            thrust = "thrust_n"
        else:
            thrust = "thrust_norm"
    rpm = None if rotors is None else (rotors[0], rotors[1])
    if thrust == "rotors":
        if vehicle is None or rotors is None:
            raise missing_data("thrust from the rotors", "a motors stream with rpm and a vehicle", flight)
        if rotors[1].shape[1] != vehicle.n_rotors:
            raise MissingDataError(f"motors stream {rotors[2]['stream']} has {rotors[1].shape[1]} rotors; "
                                   f"the vehicle {vehicle.name} has {vehicle.n_rotors}")
        u = rotor_forces_n(vehicle, rotors[1]).sum(axis=1) / vehicle.mass_kg
        return ThrustSource(rotors[0], u, False, rpm, {"thrust": "rotors: sum of thrust curve (2.7) / mass",
                                                  **rotors[2], "mass_kg": float(vehicle.mass_kg)})
    if thrust == "thrust_n":
        found = find_stream(flight, "thrust", "thrust_n")
        if vehicle is None or found is None:
            raise missing_data("thrust_n", "a thrust stream with thrust_n and a vehicle (mass)", flight)
        return ThrustSource(found[1].t_s, array_of(found[1], "thrust_n") / vehicle.mass_kg, False, rpm,
                       {"thrust": f"{found[0]}.thrust_n / mass", "mass_kg": float(vehicle.mass_kg)})
    if thrust == "thrust_norm":
        found = find_stream(flight, "thrust", "thrust_norm")
        if found is None:
            raise missing_data("the thrust term", "motors rpm + a vehicle, thrust_n + a vehicle, or a thrust "
                               "stream with thrust_norm", flight)
        s = found[1]
        if hover_thrust is not None:
            if not 0 < hover_thrust <= 1:
                raise ValueError(f"hover_thrust must be in (0, 1], got {hover_thrust}")
            return ThrustSource(s.t_s, array_of(s, "thrust_norm") * (G0_M_S2 / hover_thrust), False, rpm,
                           {"thrust": f"{found[0]}.thrust_norm * G0 / hover_thrust (given)",
                            "hover_thrust": float(hover_thrust)})
        return ThrustSource(s.t_s, np.asarray(array_of(s, "thrust_norm"), dtype=float), True, rpm,
                       {"thrust": f"{found[0]}.thrust_norm * k, k estimated by least squares on the in-air "
                                  "samples (hover_thrust = G0 / k)"})
    raise ValueError(f"thrust must be 'auto', 'rotors', 'thrust_n' or 'thrust_norm', got {thrust!r}")


def calibrate_hover(th: ThrustSource, along: np.ndarray, tn: np.ndarray, mask: np.ndarray) -> float:
    """k of u = k thrust_norm minimising |along - k tn| over the mask (along: measured thrust accel).

    Refitted once without the samples whose k tn is below MIN_THRUST_G (ground contact).
    """
    k = 0.0
    for _ in range(2):
        den = float(np.sum(tn[mask] ** 2))
        if den <= 0:
            raise MissingDataError("thrust_norm is zero over the in-air part; cannot calibrate the hover "
                                   "thrust")
        k = float(np.sum(along[mask] * tn[mask]) / den)
        mask = mask & (k * tn >= MIN_THRUST_G * G0_M_S2)
    th.info.update({"k_m_s2": k, "hover_thrust": G0_M_S2 / k if k > 0 else None})
    return k


def notch_filter(t_s: np.ndarray, x: np.ndarray, rpm: tuple[np.ndarray, np.ndarray], zero_phase: bool,
                 harmonics: int = 6, q: float = 5.0, *, band_hz: float,
                 split_hz: float | None = None) -> tuple[np.ndarray, str]:
    """Rotor-harmonic notch cascade of :func:`qlog.measure.notch_rotor_harmonics`, aliased lines folded.

    Parameters
    ----------
    t_s : (N,) s, uniform;  x : (N, 3) samples;  rpm : rotor stamps (M,) s and speeds (M, n) RPM
    zero_phase : forward-backward on the part above ``2 band_hz``, else one causal pass (as onboard)
    harmonics, q : lines per rotor, quality factor
    band_hz : the target's pass band, Hz (folded lines below ``2 band_hz`` are left alone)
    split_hz : notch only the part above this (default ``2 band_hz``; :mod:`qlog.measure.notch`)

    Returns
    -------
    (N, 3) filtered samples and a note for ``Targets.method``
    """
    fs = estimate_rate(t_s)
    y = measure.notch_rotor_harmonics(x, fs, t_s, rpm[0], rpm[1], harmonics=harmonics, q=q, band_hz=band_hz,
                                      zero_phase=zero_phase, split_hz=split_hz)
    split = 2.0 * band_hz if split_hz is None else split_hz
    kind = f"zero-phase (forward-backward, on the part above {split:.3g} Hz)" if zero_phase else "causal"
    note = (f"{kind} rotor-harmonic notch cascade, {harmonics} harmonics per rotor, Q {q:g}, aliased lines "
            f"notched at their folded frequency when >= {2 * band_hz:.3g} Hz")
    return y, note
