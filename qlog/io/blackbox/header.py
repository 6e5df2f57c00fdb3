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

from qlog.io.blackbox import decode as dec
from qlog.io.blackbox import fields as bf

LOG_START = b"H Product:Blackbox flight data recorder by Nicholas Sherlock\n"
MAGIC = b"H Product:Blackbox flight data recorder"
DATA_VERSION = b"\nH Data version:"
MAX_HEADER_LINE = 1024
ENCODINGS = {0: "signed VB", 1: "unsigned VB", 3: "negative 14-bit", 6: "tag8_8svb", 7: "tag2_3s32",
             8: "tag8_4s16", 9: "null", 10: "tag2_3svariable"}
PREDICTORS = set(range(12))
_INT = re.compile(r"^-?\d+$")
_INTS = re.compile(r"^-?\d+(,-?\d+)+$")
_FLOAT = re.compile(r"^-?\d+\.\d*$")
_FIELD = re.compile(r"^Field ([IPGHS]) (name|signed|predictor|encoding)$")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?$")
_PADDING = re.compile(rb"[\x00\xff]+")
_MERGED = re.compile(r"H [A-Za-z][\w .]*:")
FIELD_KEYS = tuple(f"Field {t} {w}" for t in "IPGHS" for w in ("name", "signed", "predictor", "encoding"))
DECODE_KEYS = ("Data version", "I interval", "P interval", "P ratio", "minthrottle", "maxthrottle", "vbatref",
               "motorOutput", "Firmware type", "Firmware revision", "gyro_scale", "gyro.scale", "acc_1G",
               "looptime", "pid_process_denom", "motor_pwm_protocol", "fast_pwm_protocol", "motor_poles",
               "debug_mode", "blackbox_high_resolution", "vbat_scale")
"""Header names the decoder or the stream conversion reads: a line one byte away from one is repaired."""
KNOWN_KEYS = FIELD_KEYS + DECODE_KEYS
_NEVER_WRITTEN = ("Field P name", "Field P signed")
_FIELD_LIKE = re.compile(r"^\W?[Ff]\w{3,5} \w \w{3,9}$")


class HeaderError(ValueError):
    """A log's header cannot drive the decoder (the message says what is missing or unsupported)."""


@dataclass
class Header:
    """One log's header.

    start, data_start, end : byte offsets in the file of the log, its first data frame and its end
    values : header name -> raw value string (all lines other than the field definitions)
    frames : frame type letter -> {"name": [...], "signed": [...], "predictor": [...], "encoding": [...]}
    lines : header name (``Field I name`` for definitions) -> byte range of its line
    damaged : (start, stop, reason) of every header byte range that did not parse cleanly
    """

    start: int
    data_start: int
    end: int
    values: dict[str, str] = field(default_factory=dict)
    frames: dict[str, dict[str, list]] = field(default_factory=dict)
    lines: dict[str, tuple[int, int]] = field(default_factory=dict)
    damaged: list[tuple[int, int, str]] = field(default_factory=list)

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
    """(start, end) byte offsets of every log in the file, in order.

    A log starts at its ``H Product:`` line; a log whose product line is damaged starts at its
    ``H Data version:`` line (the second line of every header) when that line is not preceded by a
    product line. The damaged product line is then left outside every log (the caller reports it).
    """
    starts = [m.start() for m in re.finditer(re.escape(LOG_START), data)]
    for m in re.finditer(re.escape(DATA_VERSION), data):
        at = m.start() + 1
        if data[max(0, at - len(LOG_START)):at] != LOG_START:
            starts.append(at)
    starts.sort()
    return [(s, e) for s, e in zip(starts, starts[1:] + [len(data)])]


def parse_header(data: bytes, start: int, end: int) -> Header:
    """Read the header lines of the log at [start, end) up to its first data frame.

    ``data_start`` is ``end`` when no data frame follows the header. Lines that do not parse (not
    printable text, no ``name:value``, a field definition that is not a list of names or integers) are
    recorded in ``damaged`` with their byte range; a field-definition line whose name is one byte away
    from a known one (``H Field I nXme:``) is read under the known name and also recorded.
    """
    h = Header(start, end, end)
    garbage = -1
    p = start
    while p < end:
        c = data[p]
        is_line = c == 0x48 and p + 1 < end and data[p + 1] == 0x20  # "H "
        nl = data.find(b"\n", p + 1, min(end, p + 2 + MAX_HEADER_LINE))
        if not is_line and nl >= 0 and _looks_like_line(data, p, nl, end):
            is_line = True  # a header line whose "H " is damaged
        if is_line:
            if garbage >= 0:
                h.damaged.append((garbage, p, "bytes between header lines that are not a header line"))
                garbage = -1
            if nl < 0:
                if end - p <= MAX_HEADER_LINE:  # the log ends inside this line
                    h.damaged.append((p, end, "incomplete header line at the end of the log"))
                    p = end
                    break
                h.damaged.append((p, p + 2, "header line without an end within 1024 bytes"))
                p += 2
                continue
            _header_line(h, data, p, nl)
            p = nl + 1
            continue
        if chr(c) in "IPGHSE":
            h.data_start = p
            break
        if c in (0x00, 0xFF):  # erased flash or SD padding: not data, not damage
            if garbage >= 0:
                h.damaged.append((garbage, p, "bytes between header lines that are not a header line"))
                garbage = -1
            pad = _PADDING.match(data, p)  # matches: data[p] is 0x00 or 0xFF
            p = pad.end() if pad is not None else p + 1
            continue
        if garbage < 0:
            garbage = p
        p += 1
    if garbage >= 0:
        h.damaged.append((garbage, p, "bytes between header lines that are not a header line"))
    return h


def _looks_like_line(data: bytes, p: int, nl: int, end: int) -> bool:
    """data[p:nl] is a header line with a damaged start: text with a ':' followed by a line or a frame."""
    seg = data[p:nl]
    if len(seg) < 6 or b":" not in seg or not (seg[0] == 0x48 or seg[1] == 0x20):
        return False
    if sum(0x20 <= b < 0x7F for b in seg) < 0.9 * len(seg):
        return False
    return nl + 1 >= end or data[nl + 1] in b"IPGHSE"


def _header_line(h: Header, data: bytes, p: int, nl: int) -> None:
    """Parse the line data[p:nl] (``H name:value``) into h, or record it as damaged."""
    raw = data[p:nl]
    line = raw[2:].decode("latin-1")
    damaged = raw[:2] != b"H "
    bad = any(not 0x20 <= b < 0x7F for b in raw[2:])
    name, colon, value = line.partition(":")
    key = None
    if name in FIELD_KEYS:
        key = name
    elif name not in KNOWN_KEYS:
        key = _repair_key(line, h)
        if key is not None:
            value = line[len(key) + 1:]
            damaged = True
            if key not in FIELD_KEYS:
                h.damaged.append((p, nl + 1, f"damaged header line {_show(raw)}; read as 'H {key}:'"))
                h.values[key] = value
                h.lines[key] = (p, nl + 1)
                return
    if key is None and (bad or not colon or _MERGED.search(value) or _FIELD_LIKE.match(name)):
        h.damaged.append((p, nl + 1, f"damaged header line {_show(raw)}"))
        return
    if key is None:
        if damaged:
            h.damaged.append((p, nl + 1, f"damaged header line start {_show(raw)}; read as 'H {name}:'"))
        h.values[name] = value
        h.lines[name] = (p, nl + 1)
        return
    m = _FIELD.match(key)
    if m is None:  # FIELD_KEYS are the names _FIELD matches; a key outside them is a damaged line
        h.damaged.append((p, nl + 1, f"damaged header line {_show(raw)}"))
        return
    frame, what = m.group(1), m.group(2)
    items: list[str] | list[int]
    if what == "name":
        items = [re.sub(r"^gyroData", "gyroADC", x) for x in value.split(",")]
        ok = all(_NAME.match(x) for x in items)
    else:
        items = [_to_int(x) for x in value.split(",")]
        ok = -1 not in items and (what != "encoding" or all(e in ENCODINGS for e in items)) and (
            what != "predictor" or all(q in PREDICTORS for q in items))
    if not ok or (bad and key == name):
        h.damaged.append((p, nl + 1, f"damaged field definition {_show(raw)}"))
        return
    if damaged:
        h.damaged.append((p, nl + 1, f"damaged header line {_show(raw)}; read as 'H {key}:'"))
    h.frames.setdefault(frame, {})[what] = items
    h.lines[key] = (p, nl + 1)


def _repair_key(line: str, h: Header) -> str | None:
    """The one known name not yet read whose ``name:`` is one byte away from the start of ``line``, if any."""
    found = [key for key in KNOWN_KEYS if key not in h.lines and key not in _NEVER_WRITTEN and len(line) > len(key)
             and sum(a != b for a, b in zip(line[:len(key) + 1], key + ":")) == 1]
    if len(found) > 1:  # a flipped case bit ("Field s name") is the likelier damage
        found = [key for key in found if line[:len(key)].lower() == key.lower()]
    return found[0] if len(found) == 1 else None


def _show(raw: bytes) -> str:
    text = raw[:40].decode("latin-1")
    return repr("".join(ch if " " <= ch < "\x7f" else "?" for ch in text) + ("..." if len(raw) > 40 else ""))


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
