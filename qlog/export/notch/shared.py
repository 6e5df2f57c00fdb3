"""What every notch export shares: the firmware-independent :class:`NotchSettings` and text helpers."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from qlog._version import __version__
from qlog.atomic import write_text_atomic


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


def clamp(v: float, lo: float | None, hi: float | None) -> float:
    """``v`` limited to ``[lo, hi]`` (a None bound is open)."""
    if lo is not None:
        v = max(lo, v)
    if hi is not None:
        v = min(hi, v)
    return v


def width_hz_rbj(f0_hz: float, fs_hz: float, q: float) -> float:
    """-3 dB width of the RBJ / Betaflight notch (alpha = sin(w0) / 2Q), Hz."""
    return fs_hz / math.pi * math.atan(math.sin(2.0 * math.pi * f0_hz / fs_hz) / (2.0 * q))


def static_slots(s: NotchSettings, n: int, limit_hz: float) -> list[tuple[int, float]]:
    """The n static (harmonic, f0) to use where a firmware has only n static notches: strongest first."""
    cand = [(k, f) for k, f in enumerate(s.static_f0_hz, start=1) if 0 < f < min(limit_hz, 0.5 * s.fs_hz)]
    energy = s.harmonic_energy_db
    if energy is not None:
        cand.sort(key=lambda kf: -energy[kf[0] - 1] if kf[0] <= len(energy) else 0.0)
    return cand[:n]


def header(s: NotchSettings, firmware: str, version: str, notes: list[str]) -> list[str]:
    """Comment lines opening a firmware file: qlog version, firmware, what the bank was designed from, notes."""
    made = (f"designed from {s.source or 'unspecified data'}: fs {s.fs_hz:g} Hz, Q {s.q:g}, {s.harmonics} "
            f"harmonics x {s.n_motors} motors, mode {s.mode}, RPM smoothing tau {s.rpm_smoothing_tau_s:g} s")
    return [f"qlog {__version__} notch export for {firmware} ({version})", made, *notes]


def fmt_value(v: Any) -> str:
    """A parameter value as the firmware files write it: integers bare, floats to 6 decimals."""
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
