"""PX4 uORB topics -> vehicle-state stream data: odometry, motors, thrust, battery, landed state.

Frame changes (all through :mod:`qlog.rotations`, listed in ``schemas/conventions.md``, "PX4 ULog"):
vehicle_local_position NED -> ENU, body rates FRD -> FLU, vehicle_attitude ``q_(NED<-FRD) -> q_(ENU<-FLU)``,
actuator_outputs PWM -> [0, 1], collective thrust ``-z`` of the FRD thrust setpoint.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.io.px4.topics import Series, Topics, f64, has, make_series, source_attrs, stamps, vec
from qlog.io.report import ImportReport, sanitize_time

ATTITUDE_MAX_GAP_S = 0.25
"""Attitude and body rates are interpolated to another stamp only inside an interval at most this long."""

MOTOR_FUNCTION_1 = 101
"""``esc[i].actuator_function`` (and CA_*_FUNC) value of Motor 1; Motor k is 100 + k."""

ROTORS_BY_MAV_TYPE = {2: 4, 3: 2, 13: 6, 14: 8, 15: 3, 20: 4, 22: 4, 29: 12}
"""MAVLink MAV_TYPE -> rotor count, used when CA_ROTOR_COUNT is not logged."""

PWM_DEFAULT_US = (1000.0, 2000.0)
PWM_PLAUSIBLE_MAX_US = 2500.0
"""actuator_outputs above this are not PWM microseconds (UAVCAN raw commands, DShot values)."""
PWM_MIN_SPAN_US = 20.0
"""An actuator_outputs instance whose channels move less than this is not driving motors (disarmed, AUX)."""


def _bracketed(t_new: np.ndarray, t: np.ndarray, max_gap_us: float) -> np.ndarray:
    """True where t_new lies inside [t[0], t[-1]] in an interval of t at most max_gap_us long."""
    if t.size == 0:
        return np.zeros(t_new.size, dtype=bool)
    if t.size == 1:
        return np.abs(t_new - t[0]) <= max_gap_us / 2
    i = np.clip(np.searchsorted(t, t_new, side="right"), 1, t.size - 1)
    inside = (t_new >= t[0]) & (t_new <= t[-1])
    return inside & ((t[i] - t[i - 1]) <= max_gap_us)


def _interp(t_new: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_new, t, x[:, j]) for j in range(x.shape[1])], 1)


def odometry(tp: Topics, rep: ImportReport, suffix: str = "") -> dict[str, Series]:
    """``odometry`` at the vehicle_local_position stamps (attitude slerped, rates interpolated to them) and
    ``odometry_att`` at the vehicle_attitude rate (attitude and body rates only).

    suffix : topic and stream name suffix; ``"_groundtruth"`` reads PX4 SITL's vehicle_*_groundtruth topics
        into ``odometry_groundtruth`` and ``odometry_groundtruth_att``
    """
    out: dict[str, Series] = {}
    base = "odometry" + suffix
    att_topic, lp_topic = "vehicle_attitude" + suffix, "vehicle_local_position" + suffix
    att = _attitude(tp.pick(att_topic), rep)
    rates = _rates(tp, suffix, rep)
    gap = ATTITUDE_MAX_GAP_S * 1e6
    lp = tp.pick(lp_topic)
    pos = None
    if has(lp, "x", "y", "z", "vx", "vy", "vz"):
        t, tf = stamps(lp)
        fields = {"pos_w_m": rot.ned_to_enu(vec(lp, "x,y,z")), "vel_w_m_s": rot.ned_to_enu(vec(lp, "vx,vy,vz"))}
        pos = make_series(lp_topic, t, fields, source_attrs(lp, tf), rep)
        if pos is not None:
            rep.conversions.append(f"{lp_topic} x, y, z, vx, vy, vz NED -> ENU: (n, e, d) -> (e, n, -d)")
            for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"):
                if flag in lp.data:
                    frac = float(np.mean(lp.data[flag] != 0))
                    pos.attrs[f"{flag}_fraction"] = round(frac, 4)
                    if frac < 1.0:
                        rep.notes.append(f"{lp_topic}: {flag} false in {100 * (1 - frac):.1f} % of "
                                         f"samples (kept; see {base} attrs)")
    if pos is not None:
        keep = np.ones(len(pos), dtype=bool)
        extra: dict[str, np.ndarray] = {}
        for what, src, key in (("attitude", att, "q_wb"), ("body rates", rates, "rate_b_rad_s")):
            if src is None:
                continue
            ok = _bracketed(pos.t_us, src.t_us, gap)
            if np.mean(ok) < 0.5:
                rep.notes.append(f"{base}: {what} covers only {100 * np.mean(ok):.0f} % of the position stamps; "
                                 f"left out of '{base}' (see '{base}_att')")
                continue
            keep &= ok
            extra[key] = (rot.slerp(pos.t_us, src.t_us, src.fields[key]) if key == "q_wb"
                          else _interp(pos.t_us, src.t_us, src.fields[key]))
        rep.skip(f"{lp_topic}: no attitude/rates within {ATTITUDE_MAX_GAP_S} s", int(np.count_nonzero(~keep)))
        if np.any(keep):
            fields = {k: v[keep] for k, v in {**pos.fields, **extra}.items()}
            attrs = {**pos.attrs, "vel_derived": False, "rate_derived": False, "stamps": lp_topic}
            if att is not None:
                attrs["attitude_source"] = att.attrs["source"]
            if rates is not None:
                attrs["rate_source"] = rates.attrs["source"]
            out[base] = Series(pos.t_us[keep], fields, attrs, pos.duplicates, pos.out_of_order)
            if "q_wb" in extra:
                rep.conversions.append(f"{base}: {att_topic} slerped to the {lp_topic} stamps")
    if att is not None:
        fields = {"q_wb": att.fields["q_wb"]}
        keep = np.ones(len(att), dtype=bool)
        if rates is not None:
            ok = _bracketed(att.t_us, rates.t_us, gap)
            if np.mean(ok) >= 0.5:
                keep = ok
                fields["rate_b_rad_s"] = _interp(att.t_us, rates.t_us, rates.fields["rate_b_rad_s"])
                rep.skip(f"{att_topic}: no body rates within {ATTITUDE_MAX_GAP_S} s", int(np.count_nonzero(~ok)))
        if np.any(keep):
            attrs = {**att.attrs, "rate_derived": False, "stamps": att_topic}
            if rates is not None and "rate_b_rad_s" in fields:
                attrs["rate_source"] = rates.attrs["source"]
            name = f"{base}_att" if base in out else base
            out[name] = Series(att.t_us[keep], {k: v[keep] for k, v in fields.items()}, attrs,
                               att.duplicates, att.out_of_order)
    return out


def _attitude(d: Any, rep: ImportReport) -> Series | None:
    if not has(d, "q[0]", "q[1]", "q[2]", "q[3]"):
        return None
    t, tf = stamps(d)
    q = vec(d, "q[%d]", 4)
    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(norm) & (norm > 0.5) & (norm < 1.5)
    rep.skip(f"{d.name}: not a unit quaternion", int(np.count_nonzero(~ok & np.isfinite(norm))))
    q = np.where(ok[:, None], q, np.array([1.0, 0, 0, 0]))
    s = make_series(d.name, t, {"q_wb": rot.q_ned_frd_to_enu_flu(q)}, source_attrs(d, tf), rep, keep=ok)
    if s is not None:
        rep.conversions.append(f"{d.name} q (NED<-FRD) -> q_wb (ENU<-FLU): Q_ENU_NED * q * Q_FRD_FLU")
    return s


def _rates(tp: Topics, suffix: str, rep: ImportReport) -> Series | None:
    """Body rates FLU: vehicle_angular_velocity, else the rollspeed/pitchspeed/yawspeed of old vehicle_attitude."""
    d = tp.pick("vehicle_angular_velocity" + suffix)
    if has(d, "xyz[0]"):
        t, tf = stamps(d)
        return make_series(d.name, t, {"rate_b_rad_s": rot.frd_to_flu(vec(d, "xyz[%d]"))},
                           source_attrs(d, tf), rep)
    d = tp.pick("vehicle_attitude" + suffix)
    if has(d, "rollspeed", "pitchspeed", "yawspeed"):
        t, tf = stamps(d)
        return make_series(f"{d.name} rates", t,
                           {"rate_b_rad_s": rot.frd_to_flu(vec(d, "rollspeed,pitchspeed,yawspeed"))},
                           source_attrs(d, tf), rep)
    return None


# --- motors, thrust, battery -------------------------------------------------------------------------------

def rotor_count(params: Mapping[str, Any], rep: ImportReport) -> int | None:
    """CA_ROTOR_COUNT, else the rotor count of MAV_TYPE; None when neither says."""
    n = params.get("CA_ROTOR_COUNT")
    if isinstance(n, int) and n > 0:
        return n
    mt = params.get("MAV_TYPE")
    if mt in ROTORS_BY_MAV_TYPE:
        rep.notes.append(f"rotor count {ROTORS_BY_MAV_TYPE[mt]} from MAV_TYPE {mt}")
        return ROTORS_BY_MAV_TYPE[mt]
    return None


def esc_rpm(tp: Topics, rep: ImportReport) -> Series | None:
    """esc_status esc[i].esc_rpm, motor order by esc[i].actuator_function where logged; |rpm|."""
    d = tp.pick("esc_status", score=lambda d: float(np.count_nonzero(d.data.get("esc_count", 0))))
    if not has(d, "esc_count", "esc[0].esc_rpm"):
        rep.unavailable["motors.rpm"] = "no esc_status topic with esc_rpm is logged"
        return None
    slots = sorted(int(m.group(1)) for k in d.data if (m := re.match(r"esc\[(\d+)\]\.esc_rpm$", k)))
    count = int(np.max(d.data["esc_count"]))
    rpm_all = np.stack([f64(d.data[f"esc[{i}].esc_rpm"]) for i in slots], 1)
    if count == 0 or not np.any(rpm_all):
        rep.unavailable["motors.rpm"] = (f"esc_status reports esc_count {count} and "
                                         f"{'all esc_rpm are zero' if not np.any(rpm_all) else 'no ESC'} "
                                         f"(no ESC RPM telemetry in this log)")
        return None
    chans = [i for i in slots if i < count]
    order = "esc index"
    if f"esc[{slots[0]}].actuator_function" in d.data:
        func = {i: int(d.data[f"esc[{i}].actuator_function"].max()) for i in slots}
        motors = sorted((f, i) for i, f in func.items() if MOTOR_FUNCTION_1 <= f < MOTOR_FUNCTION_1 + 12)
        if motors:
            chans = [i for _, i in motors]
            order = "esc[i].actuator_function (Motor1..)"
    rpm = rpm_all[:, [slots.index(i) for i in chans]]
    if np.any(rpm < 0):
        rep.notes.append("esc_status: negative esc_rpm (reversed rotation) taken as magnitude")
    t, tf = stamps(d)
    rep.conversions.append(f"esc_status esc[{chans}].esc_rpm -> motors.rpm (measured, |rpm|, order by {order})")
    return make_series("esc_status", t, {"rpm": np.abs(rpm)},
                       {**source_attrs(d, tf), "rpm_source": "measured", "channel_order": order}, rep)


def motor_commands(tp: Topics, params: Mapping[str, Any], n_rotors: int | None, rep: ImportReport) -> Series | None:
    """actuator_motors control[] (already [0, 1]; NaN = disabled -> 0), else actuator_outputs PWM normalised."""
    d = tp.pick("actuator_motors")
    if has(d, "control[0]"):
        width = sum(1 for k in d.data if k.startswith("control["))
        c = vec(d, "control[%d]", width)
        used = [j for j in range(width) if np.any(np.isfinite(c[:, j]))]
        if n_rotors:
            used = used[:n_rotors]
        if used:
            c = c[:, used]
            nan = int(np.count_nonzero(np.isnan(c)))
            if nan:
                rep.notes.append(f"actuator_motors: {nan} NaN value(s) (motor disabled) taken as 0")
            if np.nanmin(c) < 0:
                rep.notes.append("actuator_motors: negative (reversible) commands clipped to 0")
            c = np.clip(np.nan_to_num(c, nan=0.0), 0.0, 1.0)
            t, tf = stamps(d)
            rep.conversions.append(f"actuator_motors control[0..{len(used) - 1}] -> motors command_norm "
                                   f"(already [0, 1], NaN -> 0)")
            return make_series("actuator_motors", t, {"command_norm": c}, source_attrs(d, tf), rep)
    return _pwm_commands(tp, params, n_rotors, rep)


def _pwm_range(params: Mapping[str, Any], multi_id: int, ch: int) -> tuple[float, float, str]:
    group = "MAIN" if multi_id == 0 else "AUX"
    for lo_key, hi_key in ((f"PWM_{group}_MIN{ch + 1}", f"PWM_{group}_MAX{ch + 1}"),
                           (f"PWM_{group}_MIN", f"PWM_{group}_MAX"), ("PWM_MIN", "PWM_MAX")):
        lo, hi = params.get(lo_key), params.get(hi_key)
        if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0 < lo < hi:
            return float(lo), float(hi), f"{lo_key}/{hi_key}"
    return PWM_DEFAULT_US[0], PWM_DEFAULT_US[1], "default 1000-2000 us"


def _pwm_commands(tp: Topics, params: Mapping[str, Any], n_rotors: int | None, rep: ImportReport) -> Series | None:
    cands = []
    for d in tp.by_name.get("actuator_outputs", []):
        if not has(d, "output[0]"):
            continue
        n = n_rotors or 4
        o = vec(d, "output[%d]", min(n, sum(1 for k in d.data if k.startswith("output["))))
        finite = o[np.all(np.isfinite(o), axis=1)]
        if finite.size == 0 or not np.any(finite):
            why = "all zero"
        elif finite.max() > PWM_PLAUSIBLE_MAX_US:
            why = f"values up to {finite.max():.0f} are not PWM microseconds (UAVCAN or DShot raw?)"
        elif np.median(np.ptp(finite, axis=0)) < PWM_MIN_SPAN_US:
            why = f"(nearly) constant (median channel range < {PWM_MIN_SPAN_US:g} us)"
        else:
            cands.append((len(o), -d.multi_id, d, o))
            continue
        rep.notes.append(f"actuator_outputs[{d.multi_id}]: {why}; not used as motor commands")
    if not cands:
        rep.unavailable["motors.command_norm"] = ("neither actuator_motors nor a varying PWM actuator_outputs "
                                                  "instance is logged")
        return None
    _, _, d, o = max(cands, key=lambda c: c[:2])
    ranges = [_pwm_range(params, d.multi_id, j) for j in range(o.shape[1])]
    lo = np.array([r[0] for r in ranges])
    hi = np.array([r[1] for r in ranges])
    c = np.clip((o - lo) / (hi - lo), 0.0, 1.0)
    used = sorted({r[2] for r in ranges})
    rep.conversions.append(f"actuator_outputs[{d.multi_id}] output[0..{o.shape[1] - 1}] PWM us -> command_norm = "
                           f"clip((pwm - min) / (max - min), 0, 1) with {', '.join(used)}")
    t, tf = stamps(d)
    return make_series("actuator_outputs", t, {"command_norm": c},
                       {**source_attrs(d, tf), "pwm_range": "; ".join(used)}, rep)


def thrust(tp: Topics, rep: ImportReport) -> Series | None:
    """vehicle_thrust_setpoint (FRD, collective = -z), else actuator_controls_0 control[3]; clipped to [0, 1]."""
    d = tp.pick("vehicle_thrust_setpoint")
    if has(d, "xyz[2]"):
        x, what = -f64(d.data["xyz[2]"]), "vehicle_thrust_setpoint -xyz[2] (FRD z is down)"
    else:
        d = tp.pick("actuator_controls_0")
        if not has(d, "control[3]"):
            return None
        x, what = f64(d.data["control[3]"]), "actuator_controls_0 control[3]"
    clipped = int(np.count_nonzero((x < 0) | (x > 1)))
    t, tf = stamps(d)
    rep.conversions.append(f"{what} -> thrust_norm, clipped to [0, 1]")
    s = make_series(d.name, t, {"thrust_norm": np.clip(x, 0.0, 1.0)}, source_attrs(d, tf), rep)
    if s is not None and clipped:
        s.attrs["clipped"] = clipped
    return s


def battery(tp: Topics, rep: ImportReport) -> Series | None:
    """battery_status voltage_v (> 0) and current_a (left out when never measured, i.e. -1)."""
    d = tp.pick("battery_status")
    if not has(d, "voltage_v"):
        return None
    t, tf = stamps(d)
    v = f64(d.data["voltage_v"])
    fields = {"voltage_v": v}
    keep = v > 0
    rep.skip("battery_status: voltage not measured (<= 0)", int(np.count_nonzero(~keep)))
    if "current_a" in d.data:
        i = f64(d.data["current_a"])
        if np.any(i[keep] >= 0):
            fields["current_a"] = i
            rep.skip("battery_status: current not measured (< 0)", int(np.count_nonzero(keep & (i < 0))))
            keep &= i >= 0
        else:
            rep.unavailable["battery.current_a"] = "battery_status current_a is -1 (not measured) throughout"
    return make_series("battery_status", t, fields, source_attrs(d, tf), rep, keep=keep)


def landed(tp: Topics) -> tuple[np.ndarray, np.ndarray] | None:
    """vehicle_land_detected.landed as (t_us, bool), or None."""
    d = tp.pick("vehicle_land_detected")
    if not has(d, "landed"):
        return None
    t, _ = stamps(d)
    ok = t > 0
    if not np.any(ok):
        return None
    t, flag = t[ok], d.data["landed"][ok] != 0
    idx, _, _ = sanitize_time(t)
    return t[idx], flag[idx]
