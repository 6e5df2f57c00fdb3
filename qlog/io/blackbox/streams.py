"""Blackbox fields -> stream data: gyro, accelerometer, motors, eRPM, throttle, battery.

Betaflight's body axes are already FLU (x forward, y left, z up; roll right, pitch nose-down and yaw left
are positive rates; the accelerometer reads +1 g on z when level): no frame change is needed (see
``schemas/conventions.md``, "Betaflight blackbox", for the evidence). Scales come from the header:
``gyro_scale`` (deg/s per LSB, an IEEE float in hex), ``acc_1G`` (LSB per g), ``motor_poles``,
``blackbox_high_resolution``, ``motorOutput``, ``vbatref`` and the firmware version.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qlog.io.blackbox.header import Header, hex_float
from qlog.io.px4.topics import Series, make_series
from qlog.io.report import ImportReport
from qlog.units import DEG_PER_RAD, G0_M_S2

DSHOT_MIN, DSHOT_MAX = 48, 2047
"""DShot throttle values: 48 is zero throttle, 2047 full (0 stops the motor, 1-47 are commands)."""
PWM_MIN_US = 1000.0
DIGITAL_FIRST_PROTOCOL = 5
"""motor_pwm_protocol index of DSHOT150; this and above are digital (DShot, ProShot)."""

_DEBUG_3_3 = ["NONE", "CYCLETIME", "BATTERY", "GYRO", "ACCELEROMETER", "MIXER", "AIRMODE", "PIDLOOP", "NOTCH",
              "RC_INTERPOLATION", "VELOCITY", "DTERM_FILTER", "ANGLERATE", "ESC_SENSOR", "SCHEDULER", "STACK",
              "ESC_SENSOR_RPM", "ESC_SENSOR_TMP", "ALTITUDE", "FFT", "FFT_TIME", "FFT_FREQ", "RX_FRSKY_SPI",
              "GYRO_RAW", "DUAL_GYRO", "DUAL_GYRO_RAW", "DUAL_GYRO_COMBINED", "DUAL_GYRO_DIFF", "MAX7456_SIGNAL",
              "MAX7456_SPICLOCK", "SBUS", "FPORT", "RANGEFINDER", "RANGEFINDER_QUALITY", "LIDAR_TF",
              "ADC_INTERNAL", "RUNAWAY_TAKEOFF", "SDIO", "CURRENT_SENSOR", "USB", "SMARTAUDIO", "RTH",
              "ITERM_RELAX", "ACRO_TRAINER", "RC_SMOOTHING", "RX_SIGNAL_LOSS", "RC_SMOOTHING_RATE",
              "ANTI_GRAVITY", "DYN_LPF", "RX_SPECTRUM_SPI", "DSHOT_RPM_TELEMETRY", "RPM_FILTER", "D_MIN",
              "AC_CORRECTION", "AC_ERROR", "DUAL_GYRO_SCALED", "DSHOT_RPM_ERRORS"]
"""debug_mode names as blackbox-log-viewer lists them (flightlog_fielddefs.js), adjusted per version below."""


def debug_mode_name(h: Header) -> str | None:
    """Name of the header's debug_mode for its firmware version (Betaflight's enum changed over versions)."""
    try:
        value = int(h.values.get("debug_mode", ""))
    except ValueError:
        return None
    fam, ver = h.version()
    names = list(_DEBUG_3_3)
    if fam == "betaflight" and ver >= (3, 3, 0):
        for gone in ("MIXER", "AIRMODE", "VELOCITY", "DTERM_FILTER"):
            names.remove(gone)
        if ver >= (3, 4, 0):
            names[names.index("GYRO")] = "GYRO_FILTERED"
            names[names.index("NOTCH")] = "GYRO_SCALED"
        if ver >= (4, 0, 0):
            names.insert(names.index("GYRO_RAW"), "RX_SFHSS_SPI")
        if ver >= (4, 1, 0):
            names.remove("DUAL_GYRO")
            names.remove("DUAL_GYRO_COMBINED")
        if ver >= (2025, 12, 0):
            names.remove("GYRO_SCALED")
    return names[value] if 0 <= value < len(names) else f"debug mode {value}"


class Columns:
    """Named access to a log's decoded main frames (M, nI) int64."""

    def __init__(self, names: list[str], main: np.ndarray):
        self.index = {n: i for i, n in enumerate(names)}
        self.main = main

    def has(self, *names: str) -> bool:
        return all(n in self.index for n in names)

    def get(self, name: str) -> np.ndarray:
        return self.main[:, self.index[name]].astype(np.float64)

    def vec(self, fmt: str, n: int = 3) -> np.ndarray:
        return np.stack([self.get(fmt % i) for i in range(n)], axis=1)

    def count(self, fmt: str, limit: int = 8) -> int:
        k = 0
        while k < limit and (fmt % k) in self.index:
            k += 1
        return k


def gyro_rad_per_lsb(h: Header) -> float:
    """rad/s per logged gyro LSB: header gyro_scale is deg/s per LSB (Cleanflight family) or rad/us (Baseflight)."""
    scale = hex_float(h.values.get("gyro_scale", h.values.get("gyro.scale", "0x3f800000"))) or 1.0
    if h.values.get("Firmware type") == "Cleanflight":
        return scale / DEG_PER_RAD
    return scale * 1e6


def high_res(h: Header) -> float:
    """blackbox_high_resolution logs gyro, gyroUnfilt, rcCommand and setpoint x 10."""
    return 10.0 if h.get_int("blackbox_high_resolution", 0) > 0 else 1.0


def series(h: Header, cols: Columns, t_us: np.ndarray, rep: ImportReport) -> dict[str, Series]:
    """The stream series of one log (time in µs since boot, float64)."""
    out: dict[str, Series] = {}
    g_lsb = gyro_rad_per_lsb(h)
    hr = high_res(h)
    mode = debug_mode_name(h)
    acc = None
    if cols.has("accSmooth[0]", "accSmooth[1]", "accSmooth[2]"):
        acc_1g = h.get_int("acc_1G", 0)
        if acc_1g > 0:
            acc = cols.vec("accSmooth[%d]") * (G0_M_S2 / acc_1g)
        else:
            rep.unavailable["imu.accel_b_m_s2"] = "the header has no acc_1G scale"
    filt = cols.vec("gyroADC[%d]") * (g_lsb / hr) if cols.has("gyroADC[0]", "gyroADC[1]", "gyroADC[2]") else None
    raw, raw_src = None, ""
    if cols.has("gyroUnfilt[0]", "gyroUnfilt[1]", "gyroUnfilt[2]"):
        raw, raw_src = cols.vec("gyroUnfilt[%d]") * (g_lsb / hr), "gyroUnfilt[0..2]"
    elif mode == "GYRO_SCALED" and cols.has("debug[0]", "debug[1]", "debug[2]"):
        raw, raw_src = cols.vec("debug[%d]") * g_lsb, "debug[0..2] (debug_mode GYRO_SCALED)"
    if raw is not None:
        fields = {"gyro_b_rad_s": raw} | ({"accel_b_m_s2": acc} if acc is not None else {})
        _put(out, "imu", t_us, fields, {"source": raw_src + (" + accSmooth" if acc is not None else ""),
                                        "role": "raw"}, rep)
        if filt is not None:
            _put(out, "imu_filtered", t_us, {"gyro_b_rad_s": filt}, {"source": "gyroADC[0..2]", "role": "filtered"},
                 rep)
    elif filt is not None:
        fields = {"gyro_b_rad_s": filt} | ({"accel_b_m_s2": acc} if acc is not None else {})
        _put(out, "imu", t_us, fields, {"source": "gyroADC[0..2]" + (" + accSmooth" if acc is not None else ""),
                                        "role": "filtered"}, rep)
        rep.notes.append(f"no pre-filter gyro is logged (debug_mode {mode}, no gyroUnfilt): imu holds the "
                         f"filtered gyroADC")
    elif acc is not None:
        _put(out, "imu", t_us, {"accel_b_m_s2": acc}, {"source": "accSmooth"}, rep)
    else:
        rep.unavailable["imu"] = "no gyroADC, gyroUnfilt or accSmooth fields are logged"
    _motors(h, cols, t_us, mode, rep, out)
    _thrust(h, cols, t_us, rep, out)
    _battery(h, cols, t_us, rep, out)
    return out


def _put(out: dict[str, Series], name: str, t_us: np.ndarray, fields: dict[str, np.ndarray],
         attrs: dict[str, Any], rep: ImportReport) -> None:
    s = make_series(name, t_us, fields, attrs, rep)
    if s is not None:
        out[name] = s


def _motors(h: Header, cols: Columns, t_us: np.ndarray, mode: str | None, rep: ImportReport,
            out: dict[str, Series]) -> None:
    n = cols.count("motor[%d]")
    fields: dict[str, np.ndarray] = {}
    attrs: dict[str, Any] = {}
    if n:
        m = cols.vec("motor[%d]", n)
        lo: float
        hi: float
        proto = h.get_int("motor_pwm_protocol", h.get_int("fast_pwm_protocol", 0))
        if proto >= DIGITAL_FIRST_PROTOCOL:
            lo, hi, what = DSHOT_MIN, DSHOT_MAX, "DShot 48-2047"
        else:
            lo = PWM_MIN_US
            hi = float(h.get_int("maxthrottle", 2000))
            out_range = h.values.get("motorOutput", "")
            if "," in out_range:
                hi = float(out_range.split(",")[1])
            what = f"PWM {lo:.0f}-{hi:.0f} us"
        fields["command_norm"] = np.clip((m - lo) / (hi - lo), 0.0, 1.0)
        attrs.update(source=f"motor[0..{n - 1}]", command_range=what, motor_pwm_protocol=proto)
        rep.conversions.append(f"motor[] -> motors.command_norm: (value - {lo:g}) / ({hi:g} - {lo:g}), clipped "
                               f"to [0, 1] ({what})")
    poles = h.get_int("motor_poles", 14)
    k = cols.count("eRPM[%d]")
    erpm, src = None, ""
    if k:
        erpm, src = cols.vec("eRPM[%d]", k), f"eRPM[0..{k - 1}]"
    elif mode == "DSHOT_RPM_TELEMETRY" and cols.has("debug[0]") and n:
        erpm, src = cols.vec("debug[%d]", min(n, cols.count("debug[%d]"))), "debug[] (debug_mode DSHOT_RPM_TELEMETRY)"
    if erpm is not None and (not n or erpm.shape[1] == n) and poles > 0:
        fields["rpm"] = np.abs(erpm) * 200.0 / poles
        attrs.update(rpm_source="measured", rpm_field=src, motor_poles=poles)
        rep.conversions.append(f"{src} (eRPM / 100) -> motors.rpm: value * 100 / (motor_poles / 2), "
                               f"motor_poles {poles}")
    elif n:
        attrs["rpm_source"] = "commanded"
        rep.unavailable["motors.rpm"] = "no eRPM fields are logged (bidirectional DShot telemetry needs " \
                                        "Betaflight 4.3+ or debug_mode DSHOT_RPM_TELEMETRY)"
    if fields:
        _put(out, "motors", t_us, fields, attrs, rep)


def _thrust(h: Header, cols: Columns, t_us: np.ndarray, rep: ImportReport, out: dict[str, Series]) -> None:
    if cols.has("setpoint[3]"):
        sp = cols.get("setpoint[3]")
        if sp.min() >= 0 and sp.max() <= 1000:
            _put(out, "thrust", t_us, {"thrust_norm": sp / 1000.0}, {"source": "setpoint[3] (mixer throttle x 1000)"},
                 rep)
            rep.conversions.append("setpoint[3] -> thrust.thrust_norm: value / 1000")
            return
    if cols.has("rcCommand[3]"):
        rc = cols.get("rcCommand[3]") / high_res(h)
        _put(out, "thrust", t_us, {"thrust_norm": np.clip((rc - PWM_MIN_US) / 1000.0, 0.0, 1.0)},
             {"source": "rcCommand[3] (1000-2000)"}, rep)
        rep.conversions.append("rcCommand[3] -> thrust.thrust_norm: (value - 1000) / 1000, clipped to [0, 1]")


def _battery(h: Header, cols: Columns, t_us: np.ndarray, rep: ImportReport, out: dict[str, Series]) -> None:
    if not cols.has("vbatLatest"):
        return
    fam, ver = h.version()
    raw = cols.get("vbatLatest")
    if fam == "betaflight" and ver >= (4, 0, 0):
        volts, how = raw / 100.0, "value / 100"
    elif (fam == "betaflight" and ver >= (3, 1, 0)) or (fam == "cleanflight" and ver >= (2, 0, 0)):
        volts, how = raw / 10.0, "value / 10"
    else:
        volts, how = raw * 3.3 * h.get_int("vbat_scale", 110) / 0xFFF / 10.0, "12-bit ADC x 3.3 V x vbat_scale / 10"
    if not np.any(volts > 0):
        rep.unavailable["battery"] = "vbatLatest is zero throughout (no voltage sensor)"
        return
    fields = {"voltage_v": volts}
    if cols.has("amperageLatest") and fam in ("betaflight", "cleanflight"):
        amps = cols.get("amperageLatest")
        if np.any(amps):
            fields["current_a"] = amps / 100.0
        else:
            rep.unavailable["battery.current_a"] = "amperageLatest is zero throughout (no current sensor)"
    keep = volts > 0
    rep.skip("battery: vbatLatest zero", int(np.count_nonzero(~keep)))
    s = make_series("battery", t_us, fields, {"source": "vbatLatest" + (", amperageLatest" if len(fields) > 1
                                                                         else "")}, rep, keep=keep)
    if s is not None:
        out["battery"] = s
        rep.conversions.append(f"vbatLatest -> battery.voltage_v: {how}" + ("; amperageLatest / 100 -> current_a"
                                                                            if len(fields) > 1 else ""))
