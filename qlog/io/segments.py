"""Multi-flight detection: the take-off to landing segments of a log.

Evidence, best first:

1. the log's landed state (PX4 vehicle_land_detected.landed, passed by the importer): airborne from the
   first not-landed sample to the next landed one. The land detector already debounces, so only segments
   shorter than ``MIN_LANDED_FLIGHT_S`` are ignored.
2. motors (mean RPM, else mean normalised command), else the thrust stream: airborne above a threshold set
   relative to the log's own range (hysteresis: take-off above 50 %, landing below 30 % of the way from
   the 1st to the 99th percentile). A log that never varies is airborne throughout if its level is
   clearly above idle (normalised >= 0.2, or RPM > 0), else on the ground. Where odometry exists, a
   candidate with less than ``MIN_CLIMB_M`` of height change and ``MIN_SPEED_M_S`` of speed is a bench
   run-up, not a flight, and is ignored.
3. odometry alone: height above the log's lowest point or horizontal speed.
4. the IMU alone: accelerometer vibration (RMS of sample-to-sample change over 0.5 s windows), only when
   it is clearly bimodal.

With heuristics (2-4), runs separated by less than ``MERGE_GAP_S`` are one flight and runs shorter than
``MIN_FLIGHT_S`` are ignored. A log that starts or ends airborne gives a segment starting (ending) at the
log's first (last) stamp. Every segment found and every run ignored is reported as an Issue.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qlog.errors import Issue, QlogError
from qlog.flight import Flight

MIN_FLIGHT_S = 1.5
MIN_LANDED_FLIGHT_S = 0.5
MERGE_GAP_S = 1.5
MIN_CLIMB_M = 0.3
MIN_SPEED_M_S = 0.5
TAKEOFF_LEVEL = 0.5
LANDING_LEVEL = 0.3
VIBRATION_WINDOW_S = 0.5


@dataclass(frozen=True)
class Segmentation:
    """Segments (t_start_s, t_end_s), the evidence used, and the issues to report."""

    segments: tuple[tuple[float, float], ...]
    method: str
    issues: tuple[Issue, ...]


def find_segments(flight: Flight, landed: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> tuple[tuple[float, float], ...]:
    """Take-off to landing intervals (t_s of the flight), in time order.

    Parameters
    ----------
    flight : the flight
    landed : optional (t_s (M,), landed (M,) bool) of the log's own landed state, held between samples
    """
    return detect_segments(flight, landed).segments


def detect_segments(flight: Flight, landed: tuple[np.ndarray, np.ndarray] | None = None) -> Segmentation:
    """:func:`find_segments` with the method used and the issues (one per segment and per ignored run)."""
    t_lo, t_hi = flight.t_range_s
    issues: list[Issue] = []
    if landed is not None and len(landed[0]):
        t, flag = np.asarray(landed[0], dtype=float), np.asarray(landed[1], dtype=bool)
        runs = _runs(t, ~flag, t_lo, t_hi, hold=True)
        return _finish(runs, "landed state", MIN_LANDED_FLIGHT_S, 0.0, t_lo, t_hi, issues)
    sig = _motor_signal(flight)
    if sig is not None:
        t, active, what = sig
        runs = _confirm_motion(flight, _runs(t, active, t_lo, t_hi), issues)
        return _finish(runs, what, MIN_FLIGHT_S, MERGE_GAP_S, t_lo, t_hi, issues)
    for detector in (_motion_signal, _vibration_signal):
        sig = detector(flight)
        if sig is not None:
            t, active, what = sig
            return _finish(_runs(t, active, t_lo, t_hi), what, MIN_FLIGHT_S, MERGE_GAP_S, t_lo, t_hi, issues)
    issues.append(Issue("segment", "flights not determined: no landed state, motors, thrust or odometry, and the "
                                   "IMU vibration does not separate ground from air; use the whole log", "log"))
    return Segmentation((), "none", tuple(issues))


def with_segments(flight: Flight, landed: tuple[np.ndarray, np.ndarray] | None = None) -> Flight:
    """The flight with ``meta.segments`` set (unless already set or already searched) and the issues added."""
    if flight.meta.segments or "segmentation" in flight.meta.report:
        return flight
    seg = detect_segments(flight, landed)
    report = {**flight.meta.report, "segmentation": {"method": seg.method, "segments": len(seg.segments)}}
    return flight.with_meta(segments=seg.segments, report=report).add_issues(*seg.issues)


def select_segment(flight: Flight, n: int) -> Flight:
    """Flight ``n`` (1-based) of the log: all streams windowed to it, ``meta.segments`` = that one.

    Raises
    ------
    QlogError
        ``n`` is not between 1 and the number of segments.
    """
    segs = flight.meta.segments or with_segments(flight).meta.segments
    if not 1 <= n <= len(segs):
        have = (f"it has {len(segs)}: " + ", ".join(f"{i + 1} ({a:.1f}-{b:.1f} s)" for i, (a, b) in enumerate(segs))
                if segs else "no flight segments were found in it")
        raise QlogError(f"segment {n} does not exist in {flight.meta.name or 'this log'}; {have}")
    a, b = segs[n - 1]
    part = flight.window(a, float(np.nextafter(b, np.inf)))
    return part.with_meta(segments=((a, b),), name=f"{flight.meta.name}#{n}" if flight.meta.name else f"#{n}")


# --- evidence ----------------------------------------------------------------------------------------------

def _hysteresis(x: np.ndarray, on: float, off: float) -> np.ndarray:
    """State that turns on above ``on`` and off below ``off`` (off until the first crossing)."""
    event = np.full(x.size, -1, dtype=np.int8)
    event[x > on] = 1
    event[x < off] = 0
    idx = np.where(event >= 0, np.arange(x.size), -1)
    last = np.maximum.accumulate(idx)
    state = np.where(last >= 0, event[np.maximum(last, 0)], 0)
    return state.astype(bool)


def _levels(x: np.ndarray, normalised: bool) -> np.ndarray | None:
    """Airborne state from a thrust-like signal relative to its own range; None when it does not vary."""
    lo, hi = np.percentile(x, [1, 99])
    span = hi - lo
    varies = span >= 0.1 if normalised else (hi > 0 and span >= 0.25 * hi)
    if not varies:
        return None
    return _hysteresis(x, lo + TAKEOFF_LEVEL * span, lo + LANDING_LEVEL * span)


def _motor_signal(flight: Flight) -> tuple[np.ndarray, np.ndarray, str] | None:
    m, th = flight.get("motors"), flight.get("thrust")
    if m is not None:
        rpm = m.rpm is not None
        sig = m.rpm if m.rpm is not None else m.command_norm
        if sig is None:
            return None
        x = np.mean(sig, axis=1)
        t, what, normalised = m.t_s, "motors (mean RPM)" if rpm else "motors (mean command)", not rpm
    elif th is not None and th.thrust_norm is not None:
        t, x, what, normalised = th.t_s, th.thrust_norm, "thrust", True
    else:
        return None
    if x.size < 3:
        return None
    active = _levels(x, normalised)
    if active is None:
        level = float(np.median(x))
        on = level >= 0.2 if normalised else level > 0
        active = np.full(x.size, on)
    return t, active, what


def _confirm_motion(flight: Flight, runs: list[tuple[float, float]], issues: list[Issue]) -> list[tuple[float, float]]:
    o = flight.get("odometry")
    if o is None or o.pos_w_m is None or len(o) < 3:
        return runs
    kept = []
    for a, b in runs:
        w = (o.t_s >= a) & (o.t_s <= b)
        if np.count_nonzero(w) < 3:
            kept.append((a, b))
            continue
        climb = float(np.ptp(o.pos_w_m[w, 2]))
        v = o.vel_w_m_s[w] if o.vel_w_m_s is not None else np.gradient(o.pos_w_m[w], o.t_s[w], axis=0)
        speed = float(np.max(np.linalg.norm(v, axis=1)))
        if climb < MIN_CLIMB_M and speed < MIN_SPEED_M_S:
            issues.append(Issue("segment_ignored", f"motors active {a:.2f}-{b:.2f} s but height changes only "
                                                   f"{climb:.2f} m and speed peaks at {speed:.2f} m/s: "
                                                   f"a ground run, not a flight", f"{a:.3f}..{b:.3f} s"))
        else:
            kept.append((a, b))
    return kept


def _motion_signal(flight: Flight) -> tuple[np.ndarray, np.ndarray, str] | None:
    o = flight.get("odometry")
    if o is None or o.pos_w_m is None or len(o) < 3:
        return None
    z = o.pos_w_m[:, 2]
    v = o.vel_w_m_s if o.vel_w_m_s is not None else np.gradient(o.pos_w_m, o.t_s, axis=0)
    h = z - np.percentile(z, 1)
    speed = np.linalg.norm(v[:, :2], axis=1)
    if np.ptp(z) < 2 * MIN_CLIMB_M and np.max(speed) < MIN_SPEED_M_S:
        return o.t_s, np.zeros(len(o), dtype=bool), "odometry (no motion)"
    active = _hysteresis(h, 2 * MIN_CLIMB_M, MIN_CLIMB_M) | (speed > 2 * MIN_SPEED_M_S)
    return o.t_s, active, "odometry (height, speed)"


def _vibration_signal(flight: Flight) -> tuple[np.ndarray, np.ndarray, str] | None:
    imu = flight.get("imu")
    if imu is None or imu.accel_b_m_s2 is None or len(imu) < 10 or imu.rate_hz < 100:
        return None
    d = np.linalg.norm(np.diff(imu.accel_b_m_s2, axis=0), axis=1)
    win = max(int(VIBRATION_WINDOW_S * imu.rate_hz), 2)
    n = d.size // win
    if n < 4:
        return None
    rms = np.sqrt(np.mean(d[: n * win].reshape(n, win) ** 2, axis=1))
    t = imu.t_s[1:][: n * win].reshape(n, win)[:, 0]
    lo, hi = np.percentile(rms, [5, 95])
    if hi < 3 * lo + 1e-9:
        return None
    return t, _hysteresis(rms, lo + TAKEOFF_LEVEL * (hi - lo), lo + LANDING_LEVEL * (hi - lo)), "IMU vibration"


# --- runs --------------------------------------------------------------------------------------------------

def _runs(t: np.ndarray, active: np.ndarray, t_lo: float, t_hi: float, hold: bool = False
          ) -> list[tuple[float, float]]:
    """Intervals where ``active`` holds: from the first active sample to the next inactive one.

    Active at the first (last) sample extends the run to ``t_lo`` (``t_hi``): the log starts (ends) airborne.
    ``hold``: a state holds until the next sample (a change-published topic), so it extends to ``t_hi``.
    """
    if t.size == 0:
        return []
    a = np.asarray(active, dtype=np.int8)
    edges = np.diff(np.concatenate([[0], a, [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    runs = []
    for s, e in zip(starts, ends):
        t0 = min(t_lo, t[0]) if s == 0 else t[s]
        if e < t.size:
            t1 = t[e]
        else:
            t1 = max(t_hi, t[-1]) if (hold or t[-1] >= t_hi - 1.0) else t[-1]
        runs.append((float(t0), float(t1)))
    return runs


def _finish(runs: list[tuple[float, float]], method: str, min_s: float, merge_s: float, t_lo: float,
            t_hi: float, issues: list[Issue]) -> Segmentation:
    merged: list[list[float]] = []
    for a, b in runs:
        if merged and a - merged[-1][1] < merge_s:
            merged[-1][1] = b
            merged[-1][2] += 1
        else:
            merged.append([a, b, 1])
    segs, parts = [], []
    for a, b, n in merged:
        a, b = max(a, t_lo), min(b, t_hi)
        if b <= a:
            continue
        if b - a < min_s:
            issues.append(Issue("segment_ignored", f"airborne {a:.2f}-{b:.2f} s by {method} is shorter than "
                                                   f"{min_s:g} s: ignored as a blip", f"{a:.3f}..{b:.3f} s"))
        else:
            segs.append((a, b))
            parts.append(n)
    for k, ((a, b), n) in enumerate(zip(segs, parts), 1):
        edge = "; the log starts airborne" if a <= t_lo else ""
        edge += "; the log ends airborne" if b >= t_hi else ""
        edge += f"; {n} runs less than {merge_s:g} s apart merged" if n > 1 else ""
        issues.append(Issue("segment", f"flight {k}: {a:.2f}-{b:.2f} s ({b - a:.1f} s) from {method}{edge}",
                            f"{a:.3f}..{b:.3f} s"))
    if not segs:
        issues.append(Issue("segment", f"no flight found ({method})", "log"))
    return Segmentation(tuple(segs), method, tuple(issues))
