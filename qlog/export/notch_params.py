"""Notch settings in each firmware's own terms: PX4, ArduPilot, Betaflight, and qlog JSON.

:class:`NotchSettings` is what qlog's notch design hands over (Q, harmonics, rates,
frequencies); :func:`export_notch` writes it, atomically, as

- ``px4``: a QGroundControl parameter file (``.params``: ``1<TAB>1<TAB>NAME<TAB>VALUE<TAB>TYPE``,
  MAV_PARAM_TYPE 6 = INT32, 9 = REAL32; load with Parameters > Tools > Load from file) or, with
  ``style="nsh"``, ``param set NAME VALUE`` lines for the MAVLink/NSH console. Targets PX4 v1.14+
  (``imu_gyro_parameters.yaml``: ``IMU_GYRO_DNF_*``, ``IMU_GYRO_NF0/1_*``); v1.12 and older
  name the single static notch ``IMU_GYRO_NF_FREQ``/``IMU_GYRO_NF_BW`` and have no ESC-RPM notch.
- ``ardupilot``: a Mission Planner / MAVProxy ``.param`` file (``NAME,VALUE``), harmonic notch
  ``INS_HNTCH_*`` (second bank ``INS_HNTC2_*`` for the static notch in mode ``both``); ArduPilot
  4.5 / 4.6 (``HarmonicNotchFilter.cpp``: 16-bit HMNCS, OPTS bits 0-6, FM_RAT).
- ``betaflight``: CLI ``set`` lines ending in ``save``; Betaflight 4.5 and 2025.12 (identical
  ``rpm_filter_*`` names and ranges; ``rpm_filter_weights`` is new in 4.5).
- ``json``: everything above plus the per-harmonic Q and -3 dB widths (schemas/notch.schema.json).

Q <-> bandwidth rules (f1 = median rotor frequency, k = harmonic)
-----------------------------------------------------------------
- PX4 ``NotchFilter`` is ``scipy.signal.iirnotch`` with Q = f0 / BW: its -3 dB width is exactly
  BW at every f0. The ESC-RPM bank has one ``IMU_GYRO_DNF_BW`` for all notches, so qlog sets
  BW = f1 / Q (clamped to the documented 5..30 Hz) and the notch of harmonic k has Q_k = k f1 / BW.
  Static notches: ``IMU_GYRO_NFn_BW`` = f0 / Q.
- ArduPilot derives one Q from FREQ and BW (``NotchFilter::calculate_A_and_Q``): with
  r = FREQ / (FREQ - BW/2), Q = r / (r^2 - 1), and keeps it for every harmonic and centre.
  Inverting, r = (1 + sqrt(1 + 4 Q^2)) / (2 Q) and BW = 2 FREQ (1 - 1/r) (Q 5: BW = 0.1905 FREQ;
  ArduPilot's advice BW = FREQ/2 gives Q 1.71). Double / triple notches divide BW by 2 / 3 first.
- Betaflight takes Q directly, in hundredths: ``rpm_filter_q`` = 100 Q. Its notch (thesis A.4) has
  a -3 dB width fs/pi atan(sin(w0) / 2Q), which collapses towards Nyquist; the JSON lists it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from qlog._version import __version__
from qlog.atomic import write_text_atomic
from qlog.signal import notch as _notch

NAME = "notch_params"
TARGETS = ("px4", "ardupilot", "betaflight", "json")
SCHEMA = "qlog.notch"
VERSION = 1

PX4_VERSION = "PX4 v1.14+ (imu_gyro_parameters.yaml)"
ARDUPILOT_VERSION = "ArduPilot 4.5 / 4.6 (HarmonicNotchFilter.cpp)"
BETAFLIGHT_VERSION = "Betaflight 4.5 / 2025.12 CLI"

PX4_PARAMS: dict[str, tuple[str, float | None, float | None]] = {
    "IMU_GYRO_DNF_EN": ("INT32", 0, 3),
    "IMU_GYRO_DNF_BW": ("REAL32", 5.0, 30.0),
    "IMU_GYRO_DNF_HMC": ("INT32", 1, 7),
    "IMU_GYRO_DNF_MIN": ("REAL32", 0.0, None),
    "IMU_GYRO_NF0_FRQ": ("REAL32", 0.0, 1000.0),
    "IMU_GYRO_NF0_BW": ("REAL32", 0.0, 100.0),
    "IMU_GYRO_NF1_FRQ": ("REAL32", 0.0, 1000.0),
    "IMU_GYRO_NF1_BW": ("REAL32", 0.0, 100.0),
}
"""PX4 parameter -> (type, documented min, documented max)."""

ARDUPILOT_RANGES: dict[str, tuple[float, float]] = {
    "ENABLE": (0, 1), "MODE": (0, 5), "FREQ": (10.0, 495.0), "BW": (5.0, 250.0), "ATT": (5.0, 50.0),
    "HMNCS": (0, 65535), "REF": (0.0, 1.0), "OPTS": (0, 127), "FM_RAT": (0.1, 1.0),
}
"""ArduPilot ``INS_HNTCH_`` suffix -> documented range."""

BETAFLIGHT_RANGES: dict[str, tuple[int, int]] = {
    "rpm_filter_harmonics": (0, 3), "rpm_filter_q": (250, 3000), "rpm_filter_min_hz": (30, 200),
    "rpm_filter_fade_range_hz": (0, 1000), "rpm_filter_lpf_hz": (100, 500), "rpm_filter_weights": (0, 100),
    "motor_poles": (4, 255), "gyro_notch1_hz": (0, 1000), "gyro_notch1_cutoff": (0, 1000),
    "gyro_notch2_hz": (0, 1000), "gyro_notch2_cutoff": (0, 1000),
}
"""Betaflight CLI setting -> allowed range (``rpm_filter_weights``: each element)."""

_MAV_TYPE = {"INT32": 6, "REAL32": 9}
_AP_OPT_DOUBLE, _AP_OPT_MULTI_SOURCE, _AP_OPT_LOOP_RATE, _AP_OPT_TRIPLE = 1, 2, 4, 16


@dataclass(frozen=True)
class NotchSettings:
    """A designed notch bank, independent of firmware.

    Attributes
    ----------
    fs_hz : float
        Rate the notches run at (the IMU rate qlog analysed), Hz.
    q : float
        Quality factor of every notch (thesis A.2-A.5).
    harmonics : int
        Harmonics 1..harmonics of each motor's rotation frequency.
    n_motors : int
        Motors, each with its own notches (one per harmonic).
    mode : {"dynamic", "static", "both"}
        RPM-tracking notches, fixed notches at ``static_f0_hz``, or both.
    formula : {"px4", "betaflight"}
        Biquad form of qlog's own kernel and of the C export.
    rpm_smoothing_tau_s : float
        Time constant of the exponential smoothing of the RPMs, s (0: none).
    rotor_hz_median : float or None
        Median rotor rotation frequency (harmonic 1) over the flight, Hz; the reference for
        firmware that takes a bandwidth instead of a Q.
    min_hz : float
        Lowest centre frequency of a dynamic notch, Hz.
    static_f0_hz : tuple of float
        Static notch centres, one per harmonic (k times the mean rotor frequency), Hz.
    bandwidth_hz : float, tuple of float or None
        Explicit -3 dB widths (one for the base harmonic, or one per harmonic), Hz; None: from ``q``.
    attenuation_db : float
        Notch depth where the firmware takes one (ArduPilot ``ATT``), dB.
    harmonic_weights : tuple of float or None
        Relative weight 0..1 per harmonic (Betaflight ``rpm_filter_weights``); None: all 1.
    harmonic_energy_db : tuple of float or None
        Noise above background per harmonic; ranks the two static slots PX4 and Betaflight have.
    motor_poles : int
        Magnets on a motor bell (Betaflight ``motor_poles``; eRPM = RPM x poles / 2).
    fade_range_hz : float
        Betaflight ``rpm_filter_fade_range_hz``.
    composite_notches : {1, 2, 3}
        ArduPilot single, double or triple notch per harmonic.
    source : str
        What the settings were designed from (flight name, file), for the file headers.
    """

    fs_hz: float
    q: float = 5.0
    harmonics: int = 6
    n_motors: int = 4
    mode: str = "dynamic"
    formula: str = "px4"
    rpm_smoothing_tau_s: float = 0.0
    rotor_hz_median: float | None = None
    min_hz: float = 25.0
    static_f0_hz: tuple[float, ...] = ()
    bandwidth_hz: float | tuple[float, ...] | None = None
    attenuation_db: float = 40.0
    harmonic_weights: tuple[float, ...] | None = None
    harmonic_energy_db: tuple[float, ...] | None = None
    motor_poles: int = 14
    fade_range_hz: float = 50.0
    composite_notches: int = 1
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("fs_hz", "q", "rpm_smoothing_tau_s", "min_hz", "attenuation_db", "fade_range_hz"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.rotor_hz_median is not None:
            object.__setattr__(self, "rotor_hz_median", float(self.rotor_hz_median))
        if isinstance(self.bandwidth_hz, (int, float)):
            object.__setattr__(self, "bandwidth_hz", float(self.bandwidth_hz))
        for name in ("static_f0_hz", "harmonic_weights", "harmonic_energy_db"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, tuple(float(x) for x in v))
        if isinstance(self.bandwidth_hz, Sequence):
            object.__setattr__(self, "bandwidth_hz", tuple(float(x) for x in self.bandwidth_hz))
        if not (self.fs_hz > 0 and math.isfinite(self.fs_hz)):
            raise ValueError(f"fs_hz must be positive, got {self.fs_hz}")
        if not (self.q > 0 and math.isfinite(self.q)):
            raise ValueError(f"q must be positive, got {self.q}")
        if not 1 <= self.harmonics <= 16 or not 1 <= self.n_motors <= 16:
            raise ValueError(f"need 1..16 harmonics and motors, got {self.harmonics} and {self.n_motors}")
        if self.mode not in ("dynamic", "static", "both"):
            raise ValueError(f"mode must be dynamic, static or both, got {self.mode!r}")
        if self.formula not in ("px4", "betaflight"):
            raise ValueError(f"formula must be px4 or betaflight, got {self.formula!r}")
        if self.rpm_smoothing_tau_s < 0 or self.min_hz < 0:
            raise ValueError("rpm_smoothing_tau_s and min_hz must be >= 0")
        if self.mode != "dynamic" and not self.static_f0_hz:
            raise ValueError(f"mode {self.mode!r} needs static_f0_hz")
        if self.composite_notches not in (1, 2, 3):
            raise ValueError(f"composite_notches must be 1, 2 or 3, got {self.composite_notches}")
        for name in ("harmonic_weights", "harmonic_energy_db", "bandwidth_hz"):
            v = getattr(self, name)
            if isinstance(v, tuple) and len(v) != self.harmonics:
                raise ValueError(f"{name} needs {self.harmonics} values, got {len(v)}")
        if self.harmonic_weights is not None and not all(0.0 <= w <= 1.0 for w in self.harmonic_weights):
            raise ValueError(f"harmonic_weights must lie in [0, 1], got {self.harmonic_weights}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NotchSettings:
        """Settings from a plain mapping (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown notch settings {sorted(extra)}; expected some of {sorted(known)}")
        return cls(**dict(d))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able mapping (tuples as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @property
    def f1_ref_hz(self) -> float:
        """Fundamental used for bandwidth <-> Q: the median rotor frequency, else the static one, else min_hz."""
        if self.rotor_hz_median:
            return float(self.rotor_hz_median)
        if self.static_f0_hz:
            return self.static_f0_hz[0]
        return float(self.min_hz)

    def width_hz(self, k: int) -> float:
        """Wanted -3 dB width of harmonic k's notch, Hz: ``bandwidth_hz`` if given, else k f1 / q."""
        bw = self.bandwidth_hz
        if isinstance(bw, tuple):
            return bw[k - 1]
        if bw is not None:
            return float(bw) * k
        return k * self.f1_ref_hz / self.q


def _clamp(v: float, lo: float | None, hi: float | None) -> float:
    if lo is not None:
        v = max(lo, v)
    if hi is not None:
        v = min(hi, v)
    return v


def ardupilot_q(freq_hz: float, bw_hz: float) -> float:
    """ArduPilot's Q from FREQ and BW (``NotchFilter::calculate_A_and_Q``); 0 if FREQ <= BW/2."""
    return float(_notch.ardupilot_q(freq_hz, bw_hz))


def ardupilot_bw_for_q(freq_hz: float, q: float) -> float:
    """The BW that gives ArduPilot's notch quality ``q`` at base frequency FREQ (inverse of :func:`ardupilot_q`)."""
    r = (1.0 + math.sqrt(1.0 + 4.0 * q * q)) / (2.0 * q)
    return 2.0 * freq_hz * (1.0 - 1.0 / r)


def width_hz_rbj(f0_hz: float, fs_hz: float, q: float) -> float:
    """-3 dB width of the RBJ / Betaflight notch (alpha = sin(w0) / 2Q), Hz."""
    return fs_hz / math.pi * math.atan(math.sin(2.0 * math.pi * f0_hz / fs_hz) / (2.0 * q))


def _static_slots(s: NotchSettings, n: int, limit_hz: float) -> list[tuple[int, float]]:
    """The n static (harmonic, f0) to use where a firmware has only n static notches: strongest first."""
    cand = [(k, f) for k, f in enumerate(s.static_f0_hz, start=1) if 0 < f < min(limit_hz, 0.5 * s.fs_hz)]
    if s.harmonic_energy_db is not None:
        cand.sort(key=lambda kf: -s.harmonic_energy_db[kf[0] - 1] if kf[0] <= len(s.harmonic_energy_db) else 0.0)
    return cand[:n]


def px4_params(s: NotchSettings) -> tuple[dict[str, int | float], list[str]]:
    """PX4 parameters and the notes explaining them.

    Returns
    -------
    params : dict
        Name -> value, within the documented min/max of :data:`PX4_PARAMS`.
    notes : list of str
    """
    p: dict[str, int | float] = {}
    notes: list[str] = []
    f1 = s.f1_ref_hz
    if s.mode in ("dynamic", "both"):
        hmc = min(s.harmonics, 7)
        bw = round(_clamp(s.width_hz(1), 5.0, 30.0), 1)
        p.update({"IMU_GYRO_DNF_EN": 1, "IMU_GYRO_DNF_BW": bw, "IMU_GYRO_DNF_HMC": hmc,
                  "IMU_GYRO_DNF_MIN": round(max(s.min_hz, 0.0), 1)})
        qs = ", ".join(f"h{k} {k * f1 / bw:.1f}" for k in range(1, hmc + 1))
        notes += [("IMU_GYRO_DNF_EN=1: bit 0, ESC RPM notches (esc_status must carry RPM: DShot telemetry / "
                   "bidirectional DShot / DroneCAN ESCs, correct MOT_POLE_COUNT)"),
                  (f"IMU_GYRO_DNF_BW={bw} Hz for every notch (PX4 takes a width, Q = f0/BW): wanted Q {s.q:g} "
                   f"at the median fundamental {f1:.1f} Hz; resulting Q per harmonic: {qs}"),
                  "PX4 parks low notches at max(DNF_MIN, BW) + (k-1) BW/2 instead of disabling them"]
        if s.harmonics > 7:
            notes.append(f"IMU_GYRO_DNF_HMC is at most 7; harmonics 8..{s.harmonics} are not filtered")
    if s.mode in ("static", "both"):
        for slot, (k, f0) in enumerate(_static_slots(s, 2, 1000.0)):
            bw = round(_clamp(f0 / s.q, 0.0, 100.0), 1)
            p[f"IMU_GYRO_NF{slot}_FRQ"] = round(f0, 1)
            p[f"IMU_GYRO_NF{slot}_BW"] = bw
            notes.append(f"IMU_GYRO_NF{slot}: static notch at harmonic {k}, {f0:.1f} Hz, BW {bw} Hz (Q {f0 / bw:.2f})")
        if len(s.static_f0_hz) > 2:
            notes.append("PX4 has two static gyro notches; the other static harmonics are left to the dynamic notch")
    return p, notes


def ardupilot_params(s: NotchSettings) -> tuple[dict[str, int | float], list[str]]:
    """ArduPilot harmonic-notch parameters (``INS_HNTCH_*``, ``INS_HNTC2_*``) and notes."""
    p: dict[str, int | float] = {}
    notes: list[str] = [("INS_HNTCH_ENABLE / INS_HNTC2_ENABLE need a reboot before the other parameters "
                         "appear: load this file, reboot, load it again")]
    opts = {1: 0, 2: _AP_OPT_DOUBLE, 3: _AP_OPT_TRIPLE}[s.composite_notches]
    hmncs = (1 << min(s.harmonics, 16)) - 1
    att = round(_clamp(s.attenuation_db, 5.0, 50.0), 1)

    def bank(prefix: str, mode: int, ref: float, freq: float, options: int) -> None:
        freq = round(_clamp(freq, 10.0, min(495.0, 0.48 * s.fs_hz)), 1)
        bw = round(_clamp(s.composite_notches * ardupilot_bw_for_q(freq, s.q), 5.0, 250.0), 2)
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


def betaflight_settings(s: NotchSettings) -> tuple[dict[str, Any], list[str]]:
    """Betaflight CLI settings (name -> value as the CLI prints it) and notes."""
    p: dict[str, Any] = {}
    notes: list[str] = []
    if s.mode in ("dynamic", "both"):
        h = min(s.harmonics, 3)
        w = s.harmonic_weights or (1.0,) * s.harmonics
        weights = [round(_clamp(100.0 * w[k], 0, 100)) if k < h else 0 for k in range(3)]
        lpf = 500.0 if s.rpm_smoothing_tau_s == 0 else 1.0 / (2.0 * math.pi * s.rpm_smoothing_tau_s)
        p.update({"dshot_bidir": "ON", "motor_poles": int(_clamp(s.motor_poles, 4, 255)),
                  "rpm_filter_harmonics": h, "rpm_filter_weights": ",".join(map(str, weights)),
                  "rpm_filter_q": round(_clamp(100.0 * s.q, 250, 3000)),
                  "rpm_filter_min_hz": round(_clamp(s.min_hz, 30, 200)),
                  "rpm_filter_fade_range_hz": round(_clamp(s.fade_range_hz, 0, 1000)),
                  "rpm_filter_lpf_hz": round(_clamp(lpf, 100, 500))})
        notes.append(f"rpm_filter_q={p['rpm_filter_q']} is Q {p['rpm_filter_q'] / 100:g} (hundredths); Betaflight's "
                     f"notch narrows towards Nyquist at fixed Q (-3 dB width fs/pi atan(sin(w0)/2Q))")
        if s.harmonics > 3:
            notes.append(f"Betaflight filters 3 harmonics at most; harmonics 4..{s.harmonics} are not filtered")
        notes.append(f"rpm_filter_lpf_hz={p['rpm_filter_lpf_hz']}: PT1 on the RPM; qlog's smoothing "
                     f"tau {s.rpm_smoothing_tau_s:g} s is a {lpf:.0f} Hz cutoff (range 100..500)")
        notes.append("rpm_filter_weights is new in 4.5: drop that line for 4.3 / 4.4")
    if s.mode in ("static", "both"):
        for slot, (k, f0) in enumerate(_static_slots(s, 2, 1000.0), start=1):
            hz = round(f0)
            cut = round(hz * (math.sqrt(1.0 + 4.0 * s.q * s.q) - 1.0) / (2.0 * s.q))
            p[f"gyro_notch{slot}_hz"], p[f"gyro_notch{slot}_cutoff"] = hz, cut
            notes.append(f"gyro_notch{slot}: harmonic {k} at {hz} Hz, lower cutoff {cut} Hz "
                         f"(Q = f c/(f^2 - c^2) = {hz * cut / (hz * hz - cut * cut):.2f})")
    return p, notes


def notch_table(s: NotchSettings) -> list[dict[str, Any]]:
    """Per-harmonic centre at the median fundamental, aliasing, and each firmware's Q and -3 dB width."""
    f1 = s.f1_ref_hz
    px4, _ = px4_params(s) if s.mode != "static" else ({}, [])
    ap, _ = ardupilot_params(s)
    bw_ap = ap.get("INS_HNTCH_BW", 0.0) / s.composite_notches
    q_ap = ardupilot_q(ap.get("INS_HNTCH_FREQ", 1.0), bw_ap) if bw_ap else None
    rows = []
    for k in range(1, s.harmonics + 1):
        f = k * f1
        aliased = f >= 0.5 * s.fs_hz
        bw_px4 = px4.get("IMU_GYRO_DNF_BW")
        rows.append({
            "harmonic": k, "f_hz": f, "aliased": aliased,
            "f_alias_hz": abs(f - round(f / s.fs_hz) * s.fs_hz),
            "q": s.q, "width_hz_px4_form": None if aliased else f / s.q,
            "width_hz_betaflight_form": None if aliased else width_hz_rbj(f, s.fs_hz, s.q),
            "px4_q": None if (aliased or not bw_px4 or k > 7) else f / bw_px4,
            "ardupilot_q": None if (aliased or k > 16) else q_ap,
            "in_betaflight": (k <= 3 and not aliased),
        })
    return rows


def _header(s: NotchSettings, firmware: str, version: str, notes: list[str]) -> list[str]:
    made = (f"designed from {s.source or 'unspecified data'}: fs {s.fs_hz:g} Hz, Q {s.q:g}, {s.harmonics} "
            f"harmonics x {s.n_motors} motors, mode {s.mode}, RPM smoothing tau {s.rpm_smoothing_tau_s:g} s")
    return [f"qlog {__version__} notch export for {firmware} ({version})", made, *notes]


def render_px4(s: NotchSettings, style: str = "params", sysid: int = 1, compid: int = 1) -> str:
    """PX4 text: a QGroundControl ``.params`` file (style "params") or ``param set`` lines ("nsh")."""
    params, notes = px4_params(s)
    head = _header(s, "PX4", PX4_VERSION, notes)
    if style == "nsh":
        return "".join(f"# {ln}\n" for ln in head) + "".join(f"param set {k} {_fmt(v)}\n" for k, v in params.items())
    if style != "params":
        raise ValueError(f"style must be params or nsh, got {style!r}")
    lines = [f"# Onboard parameters for Vehicle {sysid}", "#", "# Stack: PX4 Pro", "# Vehicle: Multi-Rotor", "#"]
    lines += [f"# {ln}" for ln in head] + ["#", "# Vehicle-Id Component-Id Name Value Type"]
    lines += [f"{sysid}\t{compid}\t{k}\t{_fmt(v)}\t{_MAV_TYPE[PX4_PARAMS[k][0]]}" for k, v in params.items()]
    return "\n".join(lines) + "\n"


def render_ardupilot(s: NotchSettings) -> str:
    """ArduPilot ``.param`` text (``NAME,VALUE`` lines, ``#`` comments)."""
    params, notes = ardupilot_params(s)
    head = _header(s, "ArduPilot", ARDUPILOT_VERSION, notes)
    return "".join(f"# {ln}\n" for ln in head) + "".join(f"{k},{_fmt(v)}\n" for k, v in params.items())


def render_betaflight(s: NotchSettings) -> str:
    """Betaflight CLI text: ``set name = value`` lines and ``save``."""
    params, notes = betaflight_settings(s)
    head = _header(s, "Betaflight", BETAFLIGHT_VERSION, notes)
    return ("".join(f"# {ln}\n" for ln in head) + "".join(f"set {k} = {v}\n" for k, v in params.items())
            + "save\n")


def notch_document(s: NotchSettings) -> dict[str, Any]:
    """The JSON export (schema ``qlog.notch`` version 1)."""
    px4, px4_notes = px4_params(s)
    ap, ap_notes = ardupilot_params(s)
    bf, bf_notes = betaflight_settings(s)
    return {
        "schema": SCHEMA, "version": VERSION, "qlog_version": __version__,
        "settings": s.to_dict(),
        "notches": notch_table(s),
        "firmware": {
            "px4": {"version": PX4_VERSION, "params": px4,
                    "types": {k: PX4_PARAMS[k][0] for k in px4}, "notes": px4_notes},
            "ardupilot": {"version": ARDUPILOT_VERSION, "params": ap, "notes": ap_notes},
            "betaflight": {"version": BETAFLIGHT_VERSION, "settings": bf, "notes": bf_notes},
        },
        "c": {"num_axes": 6, "num_motors": s.n_motors, "num_harmonics": s.harmonics,
              "num_notches": s.n_motors * s.harmonics, "order": "motor-major", "formula": s.formula,
              "trig": "fast", "dtype": "float32"},
    }


def _fmt(v: Any) -> str:
    if isinstance(v, (bool, int)):
        return str(int(v))
    if isinstance(v, float):
        return repr(round(v, 6))
    return str(v)


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    return write_text_atomic(path, text)


def as_settings(settings: NotchSettings | Mapping[str, Any]) -> NotchSettings:
    """A :class:`NotchSettings` from itself or a plain mapping."""
    if isinstance(settings, NotchSettings):
        return settings
    if isinstance(settings, Mapping):
        return NotchSettings.from_dict(settings)
    raise TypeError(f"settings must be NotchSettings or a mapping, got {type(settings).__name__}")


def export_notch(settings: NotchSettings | Mapping[str, Any], target: str, out_path: str | Path,
                 **options: Any) -> Path:
    """Write the notch settings for one firmware (or as JSON), atomically.

    Parameters
    ----------
    settings : NotchSettings or mapping
        The designed bank.
    target : {"px4", "ardupilot", "betaflight", "json"}
        Output flavour; ``px4`` takes ``style="params"`` (QGroundControl file, default) or ``"nsh"``,
        and ``sysid`` / ``compid`` for the ``.params`` columns.
    out_path : path
        File to write (parents created).

    Returns
    -------
    Path
        ``out_path``.
    """
    s = as_settings(settings)
    if target == "px4":
        text = render_px4(s, **options)
    elif target == "ardupilot":
        text = render_ardupilot(s)
    elif target == "betaflight":
        text = render_betaflight(s)
    elif target in ("json", "notch_json"):
        text = json.dumps(notch_document(s), indent=1, allow_nan=False) + "\n"
    else:
        raise ValueError(f"unknown notch export target {target!r}; expected one of {', '.join(TARGETS)}")
    return write_atomic(out_path, text)


def export(settings: NotchSettings | Mapping[str, Any], path: str | Path, *, target: str,
           **options: Any) -> list[Path]:
    """Registry entry point (:data:`qlog.export.EXPORTERS`): :func:`export_notch` with ``target``."""
    return [export_notch(settings, target, path, **options)]


__all__ = [
    "ARDUPILOT_RANGES",
    "BETAFLIGHT_RANGES",
    "PX4_PARAMS",
    "TARGETS",
    "NotchSettings",
    "ardupilot_bw_for_q",
    "ardupilot_params",
    "ardupilot_q",
    "betaflight_settings",
    "export_notch",
    "notch_document",
    "notch_table",
    "px4_params",
    "width_hz_rbj",
    "write_atomic",
]
