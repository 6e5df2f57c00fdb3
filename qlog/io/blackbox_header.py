"""Blackbox log headers: splitting a file into logs, the ``H name:value`` lines, and the decode plan.

A file (an SD-card ``.bbl`` or a flash dump) holds one or more logs, each starting with the line
``H Product:Blackbox flight data recorder by Nicholas Sherlock``. The header lines define the fields of the
I, P, G, H and S frames (names, signedness, predictors, encodings) and the constants the predictors use.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import blackbox_decode as dec
from . import blackbox_fields as bf

LOG_START = b"H Product:Blackbox flight data recorder by Nicholas Sherlock\n"
MAGIC = b"H Product:Blackbox flight data recorder"
MAX_HEADER_LINE = 1024
ENCODINGS = {0: "signed VB", 1: "unsigned VB", 3: "negative 14-bit", 6: "tag8_8svb", 7: "tag2_3s32",
             8: "tag8_4s16", 9: "null", 10: "tag2_3svariable"}
PREDICTORS = set(range(12))
_INT = re.compile(r"^-?\d+$")
_INTS = re.compile(r"^-?\d+(,-?\d+)+$")
_FLOAT = re.compile(r"^-?\d+\.\d*$")


class HeaderError(ValueError):
    """A log's header cannot drive the decoder (the message says what is missing or unsupported)."""


@dataclass
class Header:
    """One log's header.

    start, data_start, end : byte offsets in the file of the log, its first data frame and its end
    values : header name -> raw value string (all lines other than the field definitions)
    frames : frame type letter -> {"name": [...], "signed": [...], "predictor": [...], "encoding": [...]}
    """

    start: int
    data_start: int
    end: int
    values: dict[str, str] = field(default_factory=dict)
    frames: dict[str, dict[str, list]] = field(default_factory=dict)

    def get_int(self, name: str, default: int) -> int:
        try:
            return int(str(self.values.get(name, default)).split(",")[0])
        except ValueError:
            return default

    @property
    def firmware(self) -> str:
        return self.values.get("Firmware revision", "")

    def version(self) -> tuple[str, tuple[int, int, int]]:
        """Firmware family (betaflight, inav, cleanflight, baseflight) and (major, minor, patch)."""
        rev = self.firmware
        m = re.search(r"(\w*flight|INAV)\D*?(\d+)\.(\d+)(?:\.(\d+))?", rev, re.IGNORECASE)
        fam = "cleanflight" if self.values.get("Firmware type") == "Cleanflight" else "baseflight"
        if not m:
            return fam, (0, 0, 0)
        name = m.group(1).lower()
        fam = "betaflight" if name == "betaflight" else "inav" if name == "inav" else fam
        return fam, (int(m.group(2)), int(m.group(3)), int(m.group(4) or 0))


def split_logs(data: bytes) -> list[tuple[int, int]]:
    """(start, end) byte offsets of every log in the file, in order."""
    starts = [m.start() for m in re.finditer(re.escape(LOG_START), data)]
    return [(s, e) for s, e in zip(starts, starts[1:] + [len(data)])]


def parse_header(data: bytes, start: int, end: int) -> Header:
    """Read the header lines of the log at [start, end) up to its first data frame.

    ``data_start`` is ``end`` when no data frame follows the header.
    """
    h = Header(start, end, end)
    p = start
    while p < end:
        c = data[p]
        if c == 0x48 and p + 1 < end and data[p + 1] == 0x20:  # "H "
            nl = data.find(b"\n", p + 2, min(end, p + 2 + MAX_HEADER_LINE))
            if nl < 0:
                p += 2
                continue
            line = data[p + 2:nl]
            p = nl + 1
            if b"\0" in line or b":" not in line:
                continue
            name, _, value = line.decode("latin-1").partition(":")
            m = re.match(r"^Field (.) (name|signed|predictor|encoding)$", name)
            if m:
                d = h.frames.setdefault(m.group(1), {})
                if m.group(2) == "name":
                    d["name"] = [re.sub(r"^gyroData", "gyroADC", x) for x in value.split(",")]
                else:
                    d[m.group(2)] = [_to_int(x) for x in value.split(",")]
            else:
                h.values[name] = value
            continue
        if chr(c) in "IPGHSE":
            h.data_start = p
            break
        p += 1
    return h


def _to_int(s: str) -> int:
    try:
        return int(s)
    except ValueError:
        return -1


def plan(h: Header) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Decoder tables (enc, pred, sgn, nfields, cfg) of a header.

    Raises
    ------
    HeaderError
        Missing or inconsistent I/P definitions, or an encoding/predictor the decoder does not know.
    """
    fr = h.frames
    main = fr.get("I", {})
    names = main.get("name", [])
    n = len(names)
    if n == 0:
        raise HeaderError("no I-frame field definitions in the header")
    if n > dec.MAX_FIELDS:
        raise HeaderError(f"{n} main fields; at most {dec.MAX_FIELDS} are supported")
    if names[:2] != ["loopIteration", "time"]:
        raise HeaderError(f"main fields start with {names[:2]}; expected loopIteration, time")
    if "P" not in fr:
        raise HeaderError("no P-frame field definitions in the header")
    fr["P"]["name"] = names
    fr["P"]["signed"] = main.get("signed", [0] * n)
    enc = np.zeros((5, dec.MAX_FIELDS), dtype=np.int64)
    pred = np.zeros((5, dec.MAX_FIELDS), dtype=np.int64)
    sgn = np.zeros((5, dec.MAX_FIELDS), dtype=np.int64)
    nf = np.zeros(5, dtype=np.int64)
    for slot, letter in enumerate(dec.FRAME_TYPES):
        d = fr.get(letter)
        if not d or "name" not in d:
            continue
        k = len(d["name"])
        for what in ("predictor", "encoding"):
            if len(d.get(what, [])) != k:
                if letter in "IP":
                    raise HeaderError(f"{letter}-frame {what} list has {len(d.get(what, []))} entries for "
                                      f"{k} fields")
                break
        else:
            if k > dec.MAX_FIELDS:
                continue
            signed = (list(d.get("signed", [])) + [0] * k)[:k]
            bad_e = sorted({e for e in d["encoding"] if e not in ENCODINGS})
            bad_p = sorted({q for q in d["predictor"] if q not in PREDICTORS})
            if bad_e or bad_p:
                what = (f"encoding(s) {bad_e}" if bad_e else "") + (" and " if bad_e and bad_p else "") + \
                       (f"predictor(s) {bad_p}" if bad_p else "")
                raise HeaderError(f"{letter}-frame fields use unsupported {what}")
            p = list(d["predictor"])
            if letter == "G":
                for i in range(1, k):
                    if p[i - 1] == 7 and p[i] == 7:
                        p[i] = 256
            enc[slot, :k] = d["encoding"]
            pred[slot, :k] = p
            sgn[slot, :k] = signed
            nf[slot] = k
    if nf[0] == 0 or nf[1] == 0:
        raise HeaderError("incomplete I/P frame definitions")
    cfg = np.zeros(bf.N_CFG, dtype=np.int64)
    cfg[bf.C_DATA_VERSION] = h.get_int("Data version", 1)
    minthrottle = h.get_int("minthrottle", 1150)
    cfg[bf.C_MINTHROTTLE] = minthrottle
    cfg[bf.C_MOTOR_LOW] = h.get_int("motorOutput", minthrottle)
    cfg[bf.C_VBATREF] = h.get_int("vbatref", 4095)
    cfg[bf.C_INT_I] = max(h.get_int("I interval", 32), 1)
    num, den = p_interval(h)
    cfg[bf.C_P_NUM], cfg[bf.C_P_DENOM] = num, den
    motor0 = names.index("motor[0]") if "motor[0]" in names else -1
    if motor0 < 0 and (5 in pred[0, :n] or 5 in pred[1, :n]):
        raise HeaderError("predictor 5 (motor[0]) used but there is no motor[0] field")
    cfg[bf.C_MOTOR0] = max(motor0, 0)
    home = fr.get("H", {}).get("name", [])
    cfg[bf.C_HOME0] = home.index("GPS_home[0]") if "GPS_home[0]" in home else -1
    cfg[bf.C_HOME1] = home.index("GPS_home[1]") if "GPS_home[1]" in home else -1
    return enc, pred, sgn, nf, cfg


def p_interval(h: Header) -> tuple[int, int]:
    """(numerator, denominator) of the logged fraction of loop iterations ("P interval" "1/8" or "8")."""
    v = h.values.get("P interval", "1")
    m = re.match(r"^\s*(\d+)\s*/\s*(\d+)\s*$", v)
    try:
        num, den = (int(m.group(1)), int(m.group(2))) if m else (1, int(v))
    except ValueError:
        num, den = 1, 1
    return max(num, 1), max(den, 1)


def hex_float(s: str) -> float | None:
    """A float stored as the hex of its IEEE-754 bits ("0x3f800000" -> 1.0)."""
    try:
        return struct.unpack("<f", struct.pack("<I", int(s, 16) & 0xFFFFFFFF))[0]
    except (ValueError, struct.error):
        return None


def params_of(h: Header) -> dict[str, Any]:
    """All header values, parsed: integers, integer lists, floats, hex floats (gyro_scale) and strings."""
    out: dict[str, Any] = {}
    for k, v in h.values.items():
        s = v.strip()
        if k in ("gyro_scale", "gyro.scale") and s.lower().startswith("0x"):
            out[k] = hex_float(s)
            out[k + "_hex"] = s
        elif _INT.match(s):
            out[k] = int(s)
        elif _INTS.match(s):
            out[k] = [int(x) for x in s.split(",")]
        elif _FLOAT.match(s):
            out[k] = float(s)
        else:
            out[k] = s
    out["frame_fields"] = {k: list(d.get("name", [])) for k, d in h.frames.items() if k != "P"}
    rpm = {key: out[name] for key, names in RPM_FILTER_NAMES.items() for name in names if name in out}
    if rpm:
        out["rpm_filter"] = rpm
    return out


RPM_FILTER_NAMES = {"harmonics": ("rpm_filter_harmonics", "gyro_rpm_notch_harmonics"),
                    "q": ("rpm_filter_q", "gyro_rpm_notch_q"),
                    "min_hz": ("rpm_filter_min_hz", "gyro_rpm_notch_min"),
                    "lpf_hz": ("rpm_filter_lpf_hz", "rpm_notch_lpf"),
                    "fade_range_hz": ("rpm_filter_fade_range_hz",)}
"""The gyro RPM filter's settings under one set of names: Betaflight 4.3+ headers say rpm_filter_*,
4.1-4.2 gyro_rpm_notch_* / rpm_notch_lpf (the names blackbox-log-viewer translates)."""
