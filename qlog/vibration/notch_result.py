"""Typed, frozen result of ``qlog notch`` (:func:`qlog.vibration.notch_eval.notch_analysis`).

:meth:`NotchReport.to_dict` is the JSON of ``qlog notch --json``: the keys are those of the untyped
report it replaces, plus a top-level ``schema_version``. The sub-tables computed by the DSP layer
(phase lag, complementary filter, design comparison, firmware and onboard replays) stay plain
mappings of numbers, as those functions return them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from qlog.jsonable import to_jsonable
from qlog.signal.notch_optimize import NotchOptimization
from qlog.vibration.notch_replay import StaleRun

__all__ = ["SCHEMA_VERSION", "STALE_FALLBACK", "NotchDesign", "NotchExport", "NotchHarmonic", "NotchReport"]

SCHEMA_VERSION = 1
"""Version of the JSON of :meth:`NotchReport.to_dict`."""
STALE_FALLBACK = ("from the start of a stale run the motor's RPM is predicted from the "
                  "healthy motors (least squares on the 20 s before the run)")


@dataclass(frozen=True)
class NotchDesign:
    """The settings the evaluation used (``report["settings"]``).

    Attributes
    ----------
    q, harmonics, formula : notch quality factor, harmonics per motor, biquad form ("px4" | "betaflight")
    rpm_smoothing_s : exponential RPM smoothing time constant, s
    rpm_source : the motors stream's ``attrs["rpm_source"]``
    mode : "static", "dynamic" or "both"
    imu_stream : IMU stream analysed
    fs_hz : IMU rate, Hz
    window_s : first and last analysed sample time, s (flight clock)
    settle_s : time left out of every statistic at the start, s
    band_half_width_hz : half-width of the in-band energy band around each line, Hz
    fold_aliased, fold_min_hz : aliased harmonics notched at their folded frequency (above fold_min_hz)
    static_rpm : mean RPM over spinning motors and the window (the static notch's fundamental x 60)
    median_rpm : (M,) median RPM of each motor over the window (NaN: no samples)
    aliasing_policy : one sentence describing the aliasing policy
    """

    q: float
    harmonics: int
    formula: str
    rpm_smoothing_s: float
    rpm_source: str
    mode: str
    imu_stream: str
    fs_hz: float
    window_s: tuple[float, float]
    settle_s: float
    band_half_width_hz: float
    fold_aliased: bool
    fold_min_hz: float
    static_rpm: float
    median_rpm: tuple[float, ...]
    aliasing_policy: str

    @property
    def finite_median_rpm(self) -> tuple[float, ...]:
        """The finite entries of ``median_rpm``."""
        return tuple(r for r in self.median_rpm if math.isfinite(r))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class NotchHarmonic:
    """One motor's harmonic: its line, where it is seen and notched, and the attenuation per stage.

    Frequencies are medians over the window, Hz; ``band_energy_raw`` is the raw in-band energy
    relative to the axis variance; ``attenuation_db`` maps each filtered stage to its in-band
    attenuation, dB.
    """

    motor: int
    harmonic: int
    f_hz_median: float
    aliased: bool
    f_seen_hz_median: float
    notch_hz_median: float
    band_energy_raw: float
    attenuation_db: Mapping[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "attenuation_db": dict(self.attenuation_db)}


@dataclass(frozen=True)
class NotchExport:
    """Files the notch settings were exported to (``report["exported"]``); ``settings`` is their JSON."""

    target: str
    files: tuple[str, ...]
    settings: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"target": self.target, "files": list(self.files), "settings": dict(self.settings)}


@dataclass(frozen=True)
class NotchReport:
    """Static and dynamic notch evaluation of a flight; :meth:`to_dict` is the JSON of ``qlog notch``.

    Attributes
    ----------
    settings : what was evaluated
    variance : stage ("raw", "static", "dynamic", firmware, ...) -> axis -> variance after the first settle_s
    harmonics : one row per motor and harmonic, motor-major
    phase_lag_deg : {"static", "dynamic_at_median_rpm"} -> :func:`qlog.signal.notch.bank_metrics`
    complementary_filter : :func:`qlog.signal.notch_bands.complementary_table` (empty without gyro and accel)
    design_comparison : {"bank", "fixed_q_sweep"} -> :func:`qlog.signal.notch.design_comparison`
    stale_runs : stale RPM channels found (the qlog fallback predicts them from the healthy motors)
    firmware : firmware -> replay info (:func:`qlog.vibration.notch_replay.replay_firmware`)
    notes : caveats, one sentence each
    onboard_replay : the PX4 onboard gyro-chain replay, when the flight has ``imu_filtered``
    optimize : the Q x harmonics search, when asked for
    motors_stream, rpm_estimate, exported, rerun : added by the caller (stream the RPM came from, why
        the RPM is estimated, files exported, Rerun recording written)
    """

    settings: NotchDesign
    variance: Mapping[str, Mapping[str, float]]
    harmonics: tuple[NotchHarmonic, ...]
    phase_lag_deg: Mapping[str, Any]
    complementary_filter: Mapping[str, Any]
    design_comparison: Mapping[str, Any]
    stale_runs: tuple[StaleRun, ...]
    firmware: Mapping[str, Mapping[str, Any]]
    notes: tuple[str, ...]
    onboard_replay: Mapping[str, Any] | None = None
    optimize: NotchOptimization | None = None
    motors_stream: str | None = None
    rpm_estimate: str | None = None
    exported: NotchExport | None = None
    rerun: str | None = None

    @property
    def chosen_q(self) -> float:
        """Q of the ``optimize`` choice, else the evaluated Q."""
        c = None if self.optimize is None else self.optimize.choice
        return self.settings.q if c is None else c.q

    @property
    def chosen_harmonics(self) -> int:
        """Harmonic count of the ``optimize`` choice, else the evaluated one."""
        c = None if self.optimize is None else self.optimize.choice
        return self.settings.harmonics if c is None else c.harmonics

    def to_dict(self) -> dict[str, Any]:
        """Strict JSON values (NaN -> None) with the keys of ``qlog notch --json``."""
        out: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "settings": self.settings.to_dict(),
            "variance": {k: dict(v) for k, v in self.variance.items()},
            "harmonics": [h.to_dict() for h in self.harmonics],
            "phase_lag_deg": self.phase_lag_deg,
            "complementary_filter": self.complementary_filter,
            "design_comparison": self.design_comparison,
            "stale_esc": {"runs": [r.to_dict() for r in self.stale_runs], "qlog_fallback": STALE_FALLBACK},
            "firmware": {k: dict(v) for k, v in self.firmware.items()},
            "notes": list(self.notes),
        }
        if self.onboard_replay is not None:
            out["onboard_replay"] = self.onboard_replay
        if self.optimize is not None:
            out["optimize"] = self.optimize.to_dict()
        if self.motors_stream is not None:
            out["motors_stream"] = self.motors_stream
        if self.rpm_estimate is not None:
            out["rpm_estimate"] = self.rpm_estimate
        if self.exported is not None:
            out["exported"] = self.exported.to_dict()
        if self.rerun is not None:
            out["rerun"] = self.rerun
        return to_jsonable(out)
