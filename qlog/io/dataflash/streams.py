"""ArduPilot DataFlash messages -> stream data.

ArduPilot's body frame is FRD and its navigation frame NED (as PX4's); every change goes through
:mod:`qlog.rotations` (``schemas/conventions.md``, "ArduPilot DataFlash"). Stamps stay in µs since boot
(float64) until the importer fixes the time origin.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeGuard

import numpy as np

from qlog import rotations as rot
from qlog.io.px4.topics import Series, make_series
from qlog.io.report import ImportReport
from qlog.units import DEG_PER_RAD

WANTED = frozenset({"IMU", "IMU2", "IMU3", "ISBH", "ISBD", "RCOU", "ESC", "XKF1", "NKF1", "EKF1", "ATT", "CTUN",
                    "BAT", "CURR", "EV", "MODE", "MSG", "VER"})
MOTOR_FUNCTIONS = range(33, 41)
"""SERVOn_FUNCTION values Motor1..Motor8."""
ROTORS_BY_FRAME_CLASS = {1: 4, 2: 6, 3: 8, 4: 8, 5: 6, 7: 3, 10: 1, 12: 4, 13: 6, 14: 4, 15: 2}
EV_ARMED, EV_DISARMED, EV_LAND_COMPLETE, EV_NOT_LANDED = 10, 11, 18, 28
BATCH_GYRO, BATCH_ACCEL = 1, 0


def _time(cols: Mapping[str, Any]) -> tuple[np.ndarray | None, str]:
    if "TimeUS" in cols:
        return cols["TimeUS"], "TimeUS"
    if "TimeMS" in cols:
        return cols["TimeMS"] * 1000.0, "TimeMS"
    return None, ""


def _instance(cols: Mapping[str, Any], field: str = "I") -> np.ndarray | None:
    for f in (field, "C", "Inst", "Instance"):
        if f in cols and not isinstance(cols[f], list):
            return cols[f]
    return None


def _vec(cols: Mapping[str, Any], names: str) -> np.ndarray:
    return np.stack([cols[n] for n in names.split(",")], axis=1)


def _has(cols: Mapping[str, Any] | None, names: str) -> TypeGuard[Mapping[str, Any]]:
    return cols is not None and all(n in cols for n in names.split(","))


def series(msgs: Mapping[str, Mapping[str, Any]], params: Any, rep: ImportReport) -> dict[str, Series]:
    out: dict[str, Series] = {}
    _imu(msgs, rep, out)
    _batch(msgs, params, rep, out)
    _odometry(msgs, rep, out)
    _motors(msgs, params, rep, out)
    _thrust(msgs, rep, out)
    _battery(msgs, rep, out)
    return out


def _put(out: dict[str, Series], name: str, what: str, t: np.ndarray, fields: dict[str, np.ndarray],
         attrs: dict[str, Any], rep: ImportReport, keep: np.ndarray | None = None) -> None:
    s = make_series(what, t, fields, attrs, rep, keep=keep)
    if s is not None and len(s):
        out[name] = s


def _imu(msgs: Mapping[str, Mapping[str, Any]], rep: ImportReport, out: dict[str, Series]) -> None:
    """IMU (instance field I, or the older IMU2/IMU3 types) -> imu, imu_2, ... (FRD -> FLU)."""
    parts: list[tuple[str, Mapping[str, Any], np.ndarray | None]] = []
    cols = msgs.get("IMU")
    if _has(cols, "GyrX,GyrY,GyrZ,AccX,AccY,AccZ"):
        inst = _instance(cols)
        for k in (sorted(set(inst.astype(int))) if inst is not None else [0]):
            parts.append((f"IMU[{k}]", cols, None if inst is None else inst == k))
    for extra in ("IMU2", "IMU3"):
        if _has(msgs.get(extra), "GyrX,GyrY,GyrZ,AccX,AccY,AccZ"):
            parts.append((extra, msgs[extra], None))
    for n, (src, c, sel) in enumerate(parts):
        t, tf = _time(c)
        if t is None:
            continue
        g = rot.frd_to_flu(_vec(c, "GyrX,GyrY,GyrZ"))
        a = rot.frd_to_flu(_vec(c, "AccX,AccY,AccZ"))
        name = "imu" if n == 0 else f"imu_{n + 1}"
        _put(out, name, src, t, {"gyro_b_rad_s": g, "accel_b_m_s2": a},
             {"source": src, "time_field": tf, "role": "filtered"}, rep, keep=sel)
    if parts:
        rep.conversions.append("IMU GyrX/Y/Z, AccX/Y/Z FRD -> FLU: (x, y, z) -> (x, -y, -z)")


def _batch(msgs: Mapping[str, Mapping[str, Any]], params: Any, rep: ImportReport, out: dict[str, Series]) -> None:
    """ISBH/ISBD batch-sampler fragments -> imu_raw (gyro) and imu_raw_accel, one row per sample.

    Sample k of ISBD message seqno s in batch N is at ISBH[N].SampleUS + (32 s + k) / smp_rate; values are
    int16 / ISBH.mul (rad/s or m/s^2), FRD -> FLU.
    """
    h, d = msgs.get("ISBH"), msgs.get("ISBD")
    if not (_has(h, "N,type,instance,mul,SampleUS,smp_rate") and _has(d, "N,seqno,x,y,z")):
        return
    head = {int(n): i for i, n in enumerate(h["N"])}
    opt = int(params.get("INS_LOG_BAT_OPT", 0) or 0)
    for sensor, name, field in ((BATCH_GYRO, "imu_raw", "gyro_b_rad_s"), (BATCH_ACCEL, "imu_raw_accel", "accel_b_m_s2")):
        rows = [j for j, n in enumerate(d["N"]) if int(n) in head and int(h["type"][head[int(n)]]) == sensor]
        if not rows:
            continue
        insts = sorted({int(h["instance"][head[int(d["N"][j])]]) for j in rows})
        inst = insts[0]
        rows = [j for j in rows if int(h["instance"][head[int(d["N"][j])]]) == inst]
        hi = np.array([head[int(d["N"][j])] for j in rows])
        width = d["x"].shape[1]
        k = np.arange(width)
        rate = h["smp_rate"][hi]
        ok = rate > 0
        t = h["SampleUS"][hi, None] + (d["seqno"][rows, None] * width + k[None, :]) * 1e6 / np.where(ok, rate, 1)[:, None]
        mul = np.where(h["mul"][hi] > 0, h["mul"][hi], 1.0)[:, None]
        xyz = np.stack([d[a][rows].astype(np.float64) / mul for a in "xyz"], axis=-1)
        keep = np.repeat(ok, width)
        rep.skip(f"ISBD {name}: batch with sample rate 0", int(np.count_nonzero(~ok)) * width)
        role = "filtered" if opt & 2 and not opt & 4 else "raw"
        _put(out, name, "ISBD", t.reshape(-1), {field: rot.frd_to_flu(xyz.reshape(-1, 3))},
             {"source": f"ISBH/ISBD instance {inst}", "time_field": "ISBH.SampleUS + index / smp_rate",
              "role": role, "batches": len(set(hi.tolist())), "sample_rate_hz": float(np.median(rate[ok]))
              if np.any(ok) else 0.0}, rep, keep=keep)
        if len(insts) > 1:
            rep.notes.append(f"batch sampler {name}: instances {insts} logged; instance {inst} imported")
        rep.conversions.append(f"ISBD {name}: int16 / ISBH.mul, FRD -> FLU; {width} samples per message "
                               f"stamped from ISBH.SampleUS and smp_rate")


def _odometry(msgs: Mapping[str, Mapping[str, Any]], rep: ImportReport, out: dict[str, Series]) -> None:
    for typ in ("XKF1", "NKF1", "EKF1"):
        c = msgs.get(typ)
        if not _has(c, "Roll,Pitch,Yaw,VN,VE,VD,PN,PE,PD"):
            continue
        t, tf = _time(c)
        if t is None:
            continue
        core = _instance(c, "C")
        sel = None if core is None else core == np.min(core)
        q = rot.q_ned_frd_to_enu_flu(rot.from_euler_zyx(c["Yaw"] / DEG_PER_RAD, c["Pitch"] / DEG_PER_RAD,
                                                        c["Roll"] / DEG_PER_RAD))
        fields = {"pos_w_m": rot.ned_to_enu(_vec(c, "PN,PE,PD")), "vel_w_m_s": rot.ned_to_enu(_vec(c, "VN,VE,VD")),
                  "q_wb": q}
        _put(out, "odometry", typ, t, fields, {"source": typ + ("" if core is None else f" core {int(np.min(core))}"),
                                               "time_field": tf, "vel_derived": False}, rep, keep=sel)
        rep.conversions.append(f"{typ} PN/PE/PD, VN/VE/VD NED -> ENU; Roll/Pitch/Yaw (deg, ZYX, NED<-FRD) -> q_wb "
                               f"(ENU<-FLU) via q_ned_frd_to_enu_flu")
        break
    c = msgs.get("ATT")
    if _has(c, "Roll,Pitch,Yaw"):
        t, tf = _time(c)
        if t is not None:
            q = rot.q_ned_frd_to_enu_flu(rot.from_euler_zyx(c["Yaw"] / DEG_PER_RAD, c["Pitch"] / DEG_PER_RAD,
                                                            c["Roll"] / DEG_PER_RAD))
            _put(out, "odometry_att" if "odometry" in out else "odometry", "ATT", t, {"q_wb": q},
                 {"source": "ATT", "time_field": tf}, rep)


def rotor_channels(params: Any) -> tuple[list[int], str]:
    """1-based RCOU channels of Motor1..n: SERVOn_FUNCTION 33..40, else channels 1..n of the frame class."""
    fn = {}
    for k in range(1, 33):
        v = params.get(f"SERVO{k}_FUNCTION")
        if v is not None and int(v) in MOTOR_FUNCTIONS:
            fn[int(v)] = k
    if fn:
        return [fn[f] for f in sorted(fn)], "SERVOn_FUNCTION 33-40"
    n = ROTORS_BY_FRAME_CLASS.get(int(params.get("FRAME_CLASS", 0) or 0))
    if n is None and params.get("FRAME") is not None and params.get("FRAME_CLASS") is None \
            and params.get("RC3_MIN") is not None and params.get("SERVO1_FUNCTION") is None:
        n = 4  # ArduCopter <= 3.4 quad builds: FRAME (orientation) without FRAME_CLASS; motors on 1..4
    return (list(range(1, n + 1)), "FRAME_CLASS" if params.get("FRAME_CLASS") else "FRAME") if n else ([], "")


def pwm_range(params: Any) -> tuple[float, float, str]:
    lo, hi = params.get("MOT_PWM_MIN", 0) or 0, params.get("MOT_PWM_MAX", 0) or 0
    if lo > 0 and hi > lo:
        return float(lo), float(hi), "MOT_PWM_MIN/MAX"
    lo, hi = params.get("RC3_MIN", 0) or 0, params.get("RC3_MAX", 0) or 0
    if lo > 0 and hi > lo:
        return float(lo), float(hi), "RC3_MIN/MAX (MOT_PWM_MIN/MAX 0: throttle channel range)"
    return 1000.0, 2000.0, "default 1000-2000 us"


def _motors(msgs: Mapping[str, Mapping[str, Any]], params: Any, rep: ImportReport, out: dict[str, Series]) -> None:
    chans, how = rotor_channels(params)
    cmd = None
    c = msgs.get("RCOU")
    if c is not None and chans:
        names = [f"C{k}" if f"C{k}" in c else f"Ch{k}" for k in chans]
        t, tf = _time(c)
        if t is not None and all(n in c for n in names):
            lo, hi, src = pwm_range(params)
            pwm = _vec(c, ",".join(names))
            cmd = (t, np.clip((pwm - lo) / (hi - lo), 0.0, 1.0), {"source": "RCOU " + ",".join(names),
                   "time_field": tf, "pwm_range": f"{lo:.0f}-{hi:.0f} us ({src})", "motor_channels": how,
                   "rpm_source": "commanded"})
            rep.conversions.append(f"RCOU {','.join(names)} (motor channels by {how}) -> command_norm: "
                                   f"clip((pwm - {lo:.0f}) / ({hi:.0f} - {lo:.0f}), 0, 1)")
    elif c is not None:
        rep.unavailable["motors"] = "no motor outputs: no SERVOn_FUNCTION 33-40 (Motor1-8) and no FRAME_CLASS"
    rpm = _esc(msgs.get("ESC"), len(chans), rep)
    if rpm is not None:
        _put(out, "motors", "ESC", rpm[0], {"rpm": rpm[1]}, rpm[2], rep)
        if cmd is not None:
            _put(out, "motors_command", "RCOU", cmd[0], {"command_norm": cmd[1]}, cmd[2], rep)
    elif cmd is not None:
        _put(out, "motors", "RCOU", cmd[0], {"command_norm": cmd[1]}, cmd[2], rep)
        rep.unavailable.setdefault("motors.rpm", "no ESC telemetry (ESC messages) is logged")


def _esc(c: Mapping[str, Any] | None, n: int, rep: ImportReport) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """ESC telemetry RPM: every instance interpolated to instance 0's stamps (inside their common span)."""
    if not _has(c, "RPM"):
        return None
    t_all, tf = _time(c)
    inst_col = _instance(c)
    if inst_col is None or t_all is None:
        return None
    inst = inst_col.astype(int)
    ids = sorted(set(inst.tolist()))[: n or None]
    ts = [np.unique(t_all[inst == k], return_index=True) for k in ids]
    series = [(tk, np.abs(c["RPM"][inst == k][ix])) for k, (tk, ix) in zip(ids, ts)]
    if not series or min(len(tk) for tk, _ in series) < 2:
        return None
    t0 = series[0][0]
    inside = np.ones(t0.size, dtype=bool)
    for tk, _ in series:
        inside &= (t0 >= tk[0]) & (t0 <= tk[-1])
    rpm = np.stack([np.interp(t0, tk, vk) for tk, vk in series], axis=1)
    rep.skip("ESC: stamps outside the common span of all ESCs", int(np.count_nonzero(~inside)))
    rep.conversions.append(f"ESC RPM of instances {ids} linearly interpolated to instance {ids[0]}'s stamps")
    return t0[inside], rpm[inside], {"source": f"ESC {ids}", "time_field": tf, "rpm_source": "measured"}


def _thrust(msgs: Mapping[str, Mapping[str, Any]], rep: ImportReport, out: dict[str, Series]) -> None:
    c = msgs.get("CTUN")
    if c is None:
        return
    t, tf = _time(c)
    if t is None:
        return
    if "ThO" in c:
        th, how = c["ThO"], "ThO (0-1)"
    elif "ThrOut" in c:
        raw = c["ThrOut"]
        scale = 1000.0 if np.nanmax(raw) > 100 or "ThrIn" in c else 100.0
        th, how = raw / scale, f"ThrOut / {scale:.0f}"
    else:
        return
    _put(out, "thrust", "CTUN", t, {"thrust_norm": np.clip(th, 0.0, 1.0)}, {"source": f"CTUN {how}", "time_field": tf},
         rep)
    rep.conversions.append(f"CTUN {how} -> thrust.thrust_norm, clipped to [0, 1]")


def _battery(msgs: Mapping[str, Mapping[str, Any]], rep: ImportReport, out: dict[str, Series]) -> None:
    for typ in ("BAT", "CURR"):
        c = msgs.get(typ)
        if not _has(c, "Volt"):
            continue
        t, tf = _time(c)
        if t is None:
            continue
        inst = _instance(c, "Inst")
        sel = None if inst is None else inst == np.min(inst)
        scale = 100.0 if typ == "CURR" and np.nanmax(c["Volt"]) > 100 else 1.0
        v = c["Volt"] / scale
        keep = v > 0 if sel is None else (v > 0) & sel
        if not np.any(keep):
            rep.unavailable["battery"] = f"{typ}.Volt is zero throughout (no voltage sensor)"
            continue
        fields = {"voltage_v": v}
        if "Curr" in c and np.any(c["Curr"] != 0):
            fields["current_a"] = c["Curr"] / scale
        elif "Curr" in c:
            rep.unavailable["battery.current_a"] = f"{typ}.Curr is zero throughout (no current sensor)"
        _put(out, "battery", typ, t, fields, {"source": typ, "time_field": tf}, rep, keep=keep)
        return


def landed(msgs: Mapping[str, Mapping[str, Any]], t0_us: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Landed state from the land detector's events (EV), held between events; None without them."""
    c = msgs.get("EV")
    if c is None or "Id" not in c:
        return None
    ids = c["Id"].astype(int)
    t = c["TimeUS"] if "TimeUS" in c else c["_boot_us"]
    use = np.isin(ids, (EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED)) & np.isfinite(t)
    if not np.any(ids[use] == EV_NOT_LANDED):
        return None
    t, ids = t[use], ids[use]
    order = np.argsort(t, kind="stable")
    t_s = np.concatenate([[-1e9], (t[order] - t0_us) * 1e-6])
    flag = np.concatenate([[True], ids[order] != EV_NOT_LANDED])
    return t_s, flag


def info(msgs: Mapping[str, Mapping[str, Any]], t0_us: float) -> dict[str, Any]:
    """Firmware messages (MSG), version (VER) and flight-mode changes (MODE) for meta.params["info"]."""
    out: dict[str, Any] = {}
    if "MSG" in msgs and "Message" in msgs["MSG"]:
        out["messages"] = list(dict.fromkeys(msgs["MSG"]["Message"]))[:50]
        fw = [m for m in out["messages"] if "Ardu" in m or "Copter" in m or "Plane" in m or "Rover" in m]
        if fw:
            out["firmware"] = fw[0]
    c = msgs.get("MODE")
    if c is not None:
        t = c["TimeUS"] if "TimeUS" in c else c["_boot_us"]
        mode = c.get("ModeNum", c.get("Mode"))
        if mode is not None and not isinstance(mode, list):
            out["modes"] = [[None if not np.isfinite(a) else round((a - t0_us) * 1e-6, 3), int(b)]
                            for a, b in zip(t, mode)]
    return out


def nominal(params: Any, streams: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    s = streams.get("imu_raw")
    if s is not None and s.attrs.get("sample_rate_hz"):
        out["imu_raw"] = float(s.attrs["sample_rate_hz"])
    return out
