"""PX4 v1.14+ gyro notches: ``IMU_GYRO_DNF_*`` (ESC RPM) and ``IMU_GYRO_NF0/1_*`` (static).

PX4 ``NotchFilter`` is ``scipy.signal.iirnotch`` with Q = f0 / BW: its -3 dB width is exactly BW at
every f0. The ESC-RPM bank has one ``IMU_GYRO_DNF_BW`` for all notches, so qlog sets BW = f1 / Q
(clamped to the documented 5..30 Hz) and the notch of harmonic k has Q_k = k f1 / BW. Static
notches: ``IMU_GYRO_NFn_BW`` = f0 / Q.
"""

from __future__ import annotations

from qlog.export.notch.shared import NotchSettings, clamp, fmt_value, header, static_slots

PX4_VERSION = "PX4 v1.14+ (imu_gyro_parameters.yaml)"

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

_MAV_TYPE = {"INT32": 6, "REAL32": 9}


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
        bw = round(clamp(s.width_hz(1), 5.0, 30.0), 1)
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
        for slot, (k, f0) in enumerate(static_slots(s, 2, 1000.0)):
            bw = round(clamp(f0 / s.q, 0.0, 100.0), 1)
            p[f"IMU_GYRO_NF{slot}_FRQ"] = round(f0, 1)
            p[f"IMU_GYRO_NF{slot}_BW"] = bw
            notes.append(f"IMU_GYRO_NF{slot}: static notch at harmonic {k}, {f0:.1f} Hz, BW {bw} Hz (Q {f0 / bw:.2f})")
        if len(s.static_f0_hz) > 2:
            notes.append("PX4 has two static gyro notches; the other static harmonics are left to the dynamic notch")
    return p, notes


def render_px4(s: NotchSettings, style: str = "params", sysid: int = 1, compid: int = 1) -> str:
    """PX4 text: a QGroundControl ``.params`` file (style "params") or ``param set`` lines ("nsh")."""
    params, notes = px4_params(s)
    head = header(s, "PX4", PX4_VERSION, notes)
    if style == "nsh":
        return "".join(f"# {ln}\n" for ln in head) + "".join(f"param set {k} {fmt_value(v)}\n" for k, v in params.items())
    if style != "params":
        raise ValueError(f"style must be params or nsh, got {style!r}")
    lines = [f"# Onboard parameters for Vehicle {sysid}", "#", "# Stack: PX4 Pro", "# Vehicle: Multi-Rotor", "#"]
    lines += [f"# {ln}" for ln in head] + ["#", "# Vehicle-Id Component-Id Name Value Type"]
    lines += [f"{sysid}\t{compid}\t{k}\t{fmt_value(v)}\t{_MAV_TYPE[PX4_PARAMS[k][0]]}" for k, v in params.items()]
    return "\n".join(lines) + "\n"
