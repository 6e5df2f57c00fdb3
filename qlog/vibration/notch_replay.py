"""Replays of RPM notch banks on logged IMU data: qlog's ideal notch and each firmware's rules.

Motor speeds are brought to the IMU clock in two ways: linear interpolation for qlog's own
notch, and "last value received" (zero-order hold) for the firmware replays, since a firmware
only ever holds the latest telemetry.

Stale ESC telemetry (a channel holding its value while the others change, found by
:func:`qlog.io.report.stale_channels`) is never allowed to freeze notches silently. From the
start of a stale run each consumer falls back as its firmware does:

- qlog ideal: the stale motor's RPM is predicted from the healthy motors by a regression fitted
  on the seconds before the run (see :func:`ideal_rpm`).
- PX4 (v1.14+): the ESC's notches are disabled 3 s after its last report
  (``DYNAMIC_NOTCH_FITLER_TIMEOUT``).
- Betaflight (4.4-4.5): bidirectional DShot keeps the last eRPM; the notches stay frozen (the
  replay reproduces this and the report says so).
- ArduPilot (4.5+): ESC telemetry older than 1 s (``ESC_RPM_DATA_TIMEOUT_US``) reads as 0 Hz, and
  ``update_dynamic_notch`` floors each motor at INS_HNTCH_FREQ, so its notches park there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.flight import Motors
from qlog.io.report import STALE_MIN_S, stale_channels
from qlog.signal.notch_firmware import ardupilot_harmonic_bank, betaflight_rpm_bank, px4_dnf_bank

__all__ = [
    "ARDUPILOT_DEFAULTS",
    "BETAFLIGHT_DEFAULTS",
    "FIRMWARES",
    "PX4_DEFAULTS",
    "StaleRun",
    "detect_stale",
    "firmware_settings_like",
    "ideal_rpm",
    "replay_firmware",
    "rpm_on",
]

FIRMWARES = ("px4", "betaflight", "ardupilot")
PX4_DEFAULTS: dict[str, Any] = {"IMU_GYRO_DNF_EN": 1, "IMU_GYRO_DNF_HMC": 3, "IMU_GYRO_DNF_BW": 15.0,
                                "IMU_GYRO_DNF_MIN": 25.0}
BETAFLIGHT_DEFAULTS: dict[str, Any] = {"rpm_filter_harmonics": 3, "rpm_filter_q": 500, "rpm_filter_min_hz": 100,
                                       "rpm_filter_fade_range_hz": 50, "rpm_filter_lpf_hz": 150,
                                       "rpm_filter_weights": (100, 100, 100)}
ARDUPILOT_DEFAULTS: dict[str, Any] = {"INS_HNTCH_ENABLE": 1, "INS_HNTCH_MODE": 3, "INS_HNTCH_FREQ": 80.0,
                                      "INS_HNTCH_BW": 40.0, "INS_HNTCH_ATT": 40.0, "INS_HNTCH_HMNCS": 3,
                                      "INS_HNTCH_OPTS": 2, "INS_HNTCH_FM_RAT": 1.0, "INS_HNTCH_REF": 1.0}
STALE_TIMEOUT_S = {"px4": 3.0, "ardupilot": 1.0, "betaflight": None}
"""Seconds after the last report at which each firmware stops trusting an ESC (None: never)."""


@dataclass(frozen=True)
class StaleRun:
    """One stale interval of one motor channel (1-based), seconds in the flight's clock."""

    channel: int
    t_start_s: float
    t_end_s: float

    def to_dict(self) -> dict[str, float | int]:
        return {"motor": self.channel, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
                "length_s": self.t_end_s - self.t_start_s}


def detect_stale(motors: Motors, min_s: float = STALE_MIN_S) -> list[StaleRun]:
    """Stale RPM channels of ``motors`` (see :func:`qlog.io.report.stale_channels`).

    Rows identical to the previous one (a stream resampled faster than its source) are dropped
    first, so that the runs are judged on the instants where telemetry actually changed.
    """
    if motors.rpm is None or len(motors.t_s) < 3:
        return []
    changed = np.concatenate([[True], np.any(np.diff(motors.rpm, axis=0) != 0, axis=1)])
    m = motors.take(np.flatnonzero(changed)) if not changed.all() else motors
    if not isinstance(m, Motors):
        raise TypeError(f"Stream.take turned Motors into {type(m).__name__}")
    runs = []
    for r in stale_channels(m, min_s):
        # the run lasts until the channel changes again (or the stream ends)
        j = r["channel"] - 1
        after = np.flatnonzero((motors.t_s > r["t_s"]) & (motors.rpm[:, j] != motors.rpm[np.searchsorted(
            motors.t_s, r["t_s"]), j]))
        end = float(motors.t_s[after[0]]) if len(after) else float(motors.t_s[-1])
        runs.append(StaleRun(int(r["channel"]), float(r["t_s"]), end))
    return runs


def _stale_mask(t_s: np.ndarray, runs: list[StaleRun], n_motors: int, delay_s: float = 0.0) -> np.ndarray:
    mask = np.zeros((len(t_s), n_motors), dtype=bool)
    for r in runs:
        mask[:, r.channel - 1] |= (t_s >= r.t_start_s + delay_s) & (t_s <= r.t_end_s)
    return mask


def rpm_on(t_s: np.ndarray, motors: Motors, hold: bool = False) -> np.ndarray:
    """Motor RPM (N, M) at times ``t_s``: linear interpolation, or the last sample at or before
    each time (``hold=True``, what firmware sees). Outside the motor stream the end values hold."""
    if motors.rpm is None:
        raise ValueError("the motors stream has no rpm")
    if not hold:
        return np.stack([np.interp(t_s, motors.t_s, motors.rpm[:, m]) for m in range(motors.rpm.shape[1])], 1)
    i = np.clip(np.searchsorted(motors.t_s, t_s, side="right") - 1, 0, len(motors.t_s) - 1)
    return np.asarray(motors.rpm[i], dtype=np.float64)


def ideal_rpm(t_s: np.ndarray, motors: Motors, runs: list[StaleRun], fit_s: float = 20.0) -> np.ndarray:
    """Interpolated RPM (N, M) with each stale run predicted from the healthy motors.

    The stale motor's RPM is regressed (least squares with intercept) on the healthy motors over
    up to ``fit_s`` seconds before the run; with less than 0.5 s of history it follows the healthy
    mean plus its offset from that mean at the start of the run. The frozen value is the
    regression's constant-only special case, so in-sample the fit never does worse.
    """
    rpm = rpm_on(t_s, motors)
    stale = _stale_mask(t_s, runs, rpm.shape[1])
    out = rpm.copy()
    for r in runs:
        j = r.channel - 1
        run = (t_s >= r.t_start_s) & (t_s <= r.t_end_s)
        others = [k for k in range(rpm.shape[1]) if k != j]
        ok = ~stale[:, others].any(axis=1)
        use = run & ok
        if not use.any() or not others:
            continue
        hist = (t_s < r.t_start_s) & (t_s >= r.t_start_s - fit_s) & ok
        a_all = np.column_stack([np.ones(len(t_s)), rpm[:, others]])
        if t_s[hist].size > 1 and t_s[hist][-1] - t_s[hist][0] >= 0.5:
            coef, *_ = np.linalg.lstsq(a_all[hist], rpm[hist, j], rcond=None)
            out[use, j] = a_all[use] @ coef
        else:
            mean_ok = rpm[:, others].mean(axis=1)
            i0 = int(np.argmax(use))
            out[use, j] = mean_ok[use] + (rpm[i0, j] - mean_ok[i0])
    return out


def firmware_settings_like(q: float, harmonics: int, f1_hz: float, firmware: str) -> dict[str, Any]:
    """Firmware parameters closest to qlog's design (Q ``q``, ``harmonics``, fundamental ``f1_hz``).

    PX4's DNF bandwidth is one width in Hz for every harmonic: BW = f1 / q. Betaflight takes
    Q in hundredths and at most 3 harmonics; its minimum is lowered to 0.5 f1 if the default
    (100 Hz) would fade the fundamental. ArduPilot: FREQ (the floor) = 0.5 f1, BW = FREQ / q,
    one notch set per motor (OPTS bit 1).
    """
    if firmware == "px4":
        return {**PX4_DEFAULTS, "IMU_GYRO_DNF_HMC": int(min(harmonics, 7)), "IMU_GYRO_DNF_BW": round(f1_hz / q, 1)}
    if firmware == "betaflight":
        return {**BETAFLIGHT_DEFAULTS, "rpm_filter_harmonics": int(min(harmonics, 3)),
                "rpm_filter_q": round(q * 100),
                "rpm_filter_min_hz": int(min(100, max(30, round(0.5 * f1_hz))))}
    if firmware == "ardupilot":
        freq = round(0.5 * f1_hz, 1)
        return {**ARDUPILOT_DEFAULTS, "INS_HNTCH_FREQ": freq, "INS_HNTCH_BW": round(freq / q, 1),
                "INS_HNTCH_HMNCS": (1 << int(min(harmonics, 16))) - 1}
    raise ValueError(f"firmware must be one of {FIRMWARES}, got {firmware!r}")


def replay_firmware(
    firmware: str,
    x: np.ndarray,
    t_s: np.ndarray,
    fs_hz: float,
    motors: Motors,
    settings: Mapping[str, Any],
    stale: list[StaleRun] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Run ``firmware``'s RPM notch bank with ``settings`` on IMU samples ``x`` (N, C) at ``t_s``.

    Parameters
    ----------
    firmware : {"px4", "betaflight", "ardupilot"}
    settings : mapping
        The firmware's own parameter names (see ``*_DEFAULTS``; missing keys take defaults).
    stale : stale runs of ``motors`` (default: detected).

    Returns
    -------
    y : (N, C) filtered samples.
    info : JSON-able dict: the settings used, the firmware's stale-ESC behaviour and what it did.
    """
    if firmware not in FIRMWARES:
        raise ValueError(f"firmware must be one of {FIRMWARES}, got {firmware!r}")
    stale = detect_stale(motors) if stale is None else stale
    rpm = rpm_on(t_s, motors, hold=True)
    hz = np.abs(rpm) / 60.0
    n_mot = rpm.shape[1]
    timeout = STALE_TIMEOUT_S[firmware]
    lost = _stale_mask(t_s, stale, n_mot, delay_s=timeout) if timeout is not None else np.zeros_like(hz, bool)
    info: dict[str, Any] = {"firmware": firmware, "stale_runs": [r.to_dict() for r in stale]}
    if firmware == "px4":
        s = {**PX4_DEFAULTS, **{k: v for k, v in settings.items() if k in PX4_DEFAULTS}}
        y, resets = px4_dnf_bank(x, hz, ~lost, fs_hz, int(s["IMU_GYRO_DNF_HMC"]), float(s["IMU_GYRO_DNF_BW"]),
                                 float(s["IMU_GYRO_DNF_MIN"]))
        info["state_resets"] = int(resets.sum())
        info["stale_behaviour"] = f"notches of a silent ESC disabled {timeout:g} s after its last report"
    elif firmware == "betaflight":
        s = {**BETAFLIGHT_DEFAULTS, **{k: v for k, v in settings.items() if k in BETAFLIGHT_DEFAULTS}}
        w = s["rpm_filter_weights"]
        w = tuple(int(v) for v in (w.split(",") if isinstance(w, str) else w))
        y = betaflight_rpm_bank(x, hz, fs_hz, int(s["rpm_filter_harmonics"]), int(s["rpm_filter_q"]),
                                float(s["rpm_filter_min_hz"]), float(s["rpm_filter_fade_range_hz"]),
                                float(s["rpm_filter_lpf_hz"]), w)
        info["stale_behaviour"] = "last eRPM kept: the notches of a silent ESC stay frozen (no timeout)"
    else:
        s = {**ARDUPILOT_DEFAULTS, **{k: v for k, v in settings.items() if k in ARDUPILOT_DEFAULTS}}
        opts = int(s["INS_HNTCH_OPTS"])
        freq = float(s["INS_HNTCH_FREQ"])
        hz = np.where(lost, 0.0, hz)
        if opts & 2:
            centres = np.maximum(freq, hz)
        else:
            ok = hz > 0
            avg = np.where(ok.any(1), (hz * ok).sum(1) / np.maximum(ok.sum(1), 1), 0.0)
            centres = np.maximum(freq, avg * float(s["INS_HNTCH_REF"]))[:, None]
        bits = int(s["INS_HNTCH_HMNCS"])
        harmonics = tuple(i + 1 for i in range(16) if bits >> i & 1)
        composite = 2 if opts & 1 else 3 if opts & 16 else 1
        y = ardupilot_harmonic_bank(x, centres, fs_hz, freq, float(s["INS_HNTCH_BW"]), float(s["INS_HNTCH_ATT"]),
                                    harmonics, composite, float(s["INS_HNTCH_FM_RAT"]), bool(opts & 32),
                                    None if opts & 4 else 200.0)
        info["stale_behaviour"] = (f"telemetry older than {timeout:g} s reads 0 Hz; the notches park at "
                                   f"INS_HNTCH_FREQ = {freq:g} Hz x harmonic")
    info["settings"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in s.items()}
    return y, info
