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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from qlog._version import __version__
from qlog.export.notch.ardupilot import (
    ARDUPILOT_RANGES,
    ARDUPILOT_VERSION,
    ardupilot_bw_for_q,
    ardupilot_params,
    ardupilot_q,
    render_ardupilot,
)
from qlog.export.notch.betaflight import (
    BETAFLIGHT_RANGES,
    BETAFLIGHT_VERSION,
    betaflight_settings,
    render_betaflight,
)
from qlog.export.notch.px4 import PX4_PARAMS, PX4_VERSION, px4_params, render_px4
from qlog.export.notch.shared import NotchSettings, as_settings, width_hz_rbj, write_atomic

NAME = "notch_params"
TARGETS = ("px4", "ardupilot", "betaflight", "json")
SCHEMA = "qlog.notch"
VERSION = 1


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
    "as_settings",
    "betaflight_settings",
    "export",
    "export_notch",
    "notch_document",
    "notch_table",
    "px4_params",
    "render_ardupilot",
    "render_betaflight",
    "render_px4",
    "width_hz_rbj",
    "write_atomic",
]
