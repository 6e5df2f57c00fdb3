"""ULog message framing with recovery: which bytes are whole, valid messages and which are damage.

pyulog recovers from damage by stepping one byte at a time through the definitions (a stray ``A``, ``L``
or ``C`` byte then ends them early and every later subscription is lost) and by jumping to the next sync
message in the data section. :func:`frame` walks the messages itself, checks each against what the
format allows (the formats, subscriptions and sizes read so far), resynchronises after damage at the
first offset where three valid messages follow each other (dropping the message right before the damage
too unless its check covers all its bytes), and returns a repaired copy that holds only whole, valid
messages, so that pyulog decodes it without needing recovery of its own.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
SYNC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"

BASIC_SIZES = {"int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4,
               "int64_t": 8, "uint64_t": 8, "float": 4, "double": 8, "bool": 1, "char": 1}
"""Field sizes of the basic ULog types (pyulog ``ULog._UNPACK_TYPES``)."""

_MIN_SIZE = {ord("B"): 40, ord("F"): 3, ord("I"): 2, ord("M"): 3, ord("P"): 2, ord("Q"): 3, ord("A"): 4,
             ord("R"): 2, ord("D"): 10, ord("L"): 9, ord("C"): 11, ord("S"): 8, ord("O"): 2}
_FIXED_SIZE = {ord("R"): 2, ord("S"): 8, ord("O"): 2}
_TYPE_LUT = np.zeros(256, dtype=bool)
_TYPE_LUT[list(_MIN_SIZE)] = True
_CHECKED_TO_THE_END = frozenset(b"FAS")
"""Message types whose check covers every byte: damage that starts inside one fails its check."""
_MAX_SOFT = 64
"""A lookahead tolerates this many framed messages it cannot check (data of an unknown id) in a row."""
_WINDOW = 8192

_ID = rb"[A-Za-z_][A-Za-z0-9_]*"
_FORMAT = re.compile(rb"(" + _ID + rb"):((?:" + _ID + rb"(?:\[\d{1,5}\])? " + _ID + rb";)*)")
_KEY = re.compile(rb"(" + _ID + rb")(?:\[(\d{1,5})\])? ([A-Za-z0-9_.\-/]+)")
_NAME = re.compile(_ID)
_LEVELS = frozenset(b"01234567")
_DAMAGED_FORMAT = re.compile(rb"(" + _ID + rb"):" + _ID + rb"(?:\[\d{1,5}\])? ")
_DAMAGED_KEY = re.compile(rb"(?:int32_t|float) ([A-Z][A-Z0-9_]{2,15})")
_DAMAGED_INFO = re.compile(rb"char\[\d{1,5}\] ([a-z][a-z0-9_]{2,})")


@dataclass
class Subscription:
    """A logged topic: its name and the payload sizes (after the 2-byte id) pyulog accepts."""

    name: str
    multi_id: int
    lo: int = 0
    hi: int = 0
    undecodable: str = ""
    messages: int = 0
    bytes: int = 0


@dataclass
class Framing:
    """The result of :func:`frame`.

    formats : format name -> (type, array size, field name) of each field
    data : the repaired file (header plus the whole, valid messages, appended-data flags cleared)
    lost : (start, end, reason) byte ranges of the original that are damaged or cannot be read
    truncated_tail : bytes of an incomplete last message
    appended : offsets of appended data from the flag bits
    definitions_end : offset of the first subscription, logging or data message
    lost_definitions : what the damaged bytes of the definitions section held (names found in them)
    subscriptions : msg_id -> Subscription (including the ones that cannot be decoded)
    skipped : reason -> count of messages left out without their bytes being lost
    unknown_ids : (msg_id, bytes) of each data message whose id has no subscription
    """

    data: bytes
    lost: list[tuple[int, int, str]] = field(default_factory=list)
    truncated_tail: int = 0
    appended: list[int] = field(default_factory=list)
    definitions_end: int = 0
    lost_definitions: list[str] = field(default_factory=list)
    subscriptions: dict[int, Subscription] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    unknown_ids: list[tuple[int, int]] = field(default_factory=list)
    formats: dict[str, list[tuple[str, int, str]]] = field(default_factory=dict)


def frame(buf: bytes) -> Framing:
    """Frame the ULog in ``buf`` (which starts with the 16-byte file header)."""
    return _Framer(buf).run()


def format_sizes(formats: dict[str, list[tuple[str, int, str]]], name: str) -> tuple[int, int] | str:
    """(min, max) payload size of topic ``name`` (trailing padding stripped / kept), or why it has none."""
    def size(n: str, depth: int) -> int:
        if depth > 16:
            raise ValueError(f"format '{n}' nests too deep (a cycle?)")
        if n not in formats:
            raise ValueError(f"format '{n}' is not defined")
        return sum((BASIC_SIZES[t] if t in BASIC_SIZES else size(t, depth + 1)) * max(c, 1)
                   for t, c, _ in formats[n])

    try:
        fields = formats.get(name)
        if fields is None:
            return f"its format definition '{name}' is missing"
        hi = size(name, 0)
    except ValueError as e:
        return str(e)
    if len({f for _, _, f in fields}) < len(fields):
        return "its format repeats a field name"
    if not any(f == ("uint64_t", 0, "timestamp") for f in fields):
        return "its format has no uint64_t timestamp field"
    lo = hi
    for t, c, f in reversed(fields):
        if not f.startswith("_padding"):
            break
        lo -= (BASIC_SIZES[t] if t in BASIC_SIZES else size(t, 1)) * max(c, 1)
    return (lo, hi) if lo >= 8 else "its format is too short to hold a timestamp"


def size_matches(formats: dict[str, list[tuple[str, int, str]]], subscribed: set[str], payload: int) -> list[str]:
    """Formats without a subscription whose payload size is ``payload`` (a lost subscription's candidates)."""
    out = []
    for name in formats:
        sizes = format_sizes(formats, name)
        if name not in subscribed and not isinstance(sizes, str) and sizes[0] <= payload <= sizes[1]:
            out.append(name)
    return sorted(out)


def _key_ok(p: bytes, *, numeric_exact: bool = True) -> bool:
    """An info / parameter payload: key length, ``type name`` key, and a value of the type's size."""
    k = p[0]
    if k == 0 or 1 + k > len(p):
        return False
    m = _KEY.fullmatch(p[1:1 + k])
    if m is None:
        return False
    typ, count = m.group(1).decode(), m.group(2)
    value = len(p) - 1 - k
    if typ == "char":
        return count is not None
    if typ not in BASIC_SIZES:
        return True  # pyulog keeps the raw bytes of other types
    return not numeric_exact or value == BASIC_SIZES[typ] * (int(count) if count else 1)


class _Framer:
    def __init__(self, buf: bytes):
        self.buf = buf
        self.n = len(buf)
        self.out: list[bytes] = [bytes(buf[:16])]
        self.formats: dict[str, list[tuple[str, int, str]]] = {}
        self.subs: dict[int, Subscription] = {}
        self.defs = True
        self.before_data = True
        self.in_appended = False
        self.res = Framing(b"")
        self.defs_lost: list[tuple[int, int]] = []

    # --- checks ------------------------------------------------------------------------------------------

    def check(self, pos: int) -> tuple[str, int]:
        """('ok' | 'soft' | 'bad' | 'tail', end) of the message at ``pos``.

        soft: framed plausibly but not usable (data of an unknown id or the wrong size, damaged content).
        """
        buf = self.buf
        if pos + 3 > self.n:
            return "tail", self.n
        size, typ = struct.unpack_from("<HB", buf, pos)
        end = pos + 3 + size
        lo = _MIN_SIZE.get(typ)
        if lo is None or size < lo or size != _FIXED_SIZE.get(typ, size) or (typ == 66 and pos != 16):
            return "bad", end
        if typ == 68:  # D
            sub = self.subs.get(struct.unpack_from("<H", buf, pos + 3)[0]) if pos + 5 <= self.n else None
            known = sub is not None and not sub.undecodable
            if sub is not None and known and not sub.lo <= size - 2 <= sub.hi:
                return ("bad" if end > self.n else "soft"), end
            return ("tail" if end > self.n else "ok" if known else "soft"), end
        if end > self.n:
            return "tail", end
        p = bytes(buf[pos + 3:end])
        if typ == 83:  # S
            ok = p == SYNC
        elif typ == 70:  # F
            ok = _FORMAT.fullmatch(p) is not None
        elif typ in (73, 80):  # I, P
            ok = _key_ok(p)
        elif typ in (77, 81):  # M, Q
            ok = (p[0] <= 1 if typ == 77 else 0 < p[0] < 4) and _key_ok(p[1:])
        elif typ == 65:  # A
            ok = _NAME.fullmatch(p[3:]) is not None
        elif typ in (76, 67):  # L, C
            ok = p[0] in _LEVELS
        else:  # B, R, O
            ok = True
        return ("ok" if ok else "soft"), end

    def follows(self, p: int, need: int, limit: int, after: int | None = None, lenient: bool = False) -> bool:
        """``need`` valid messages (or the end of the section) follow from ``p`` (the end of the message at
        ``after``); data of ids subscribed on the way count as valid, and with ``lenient`` so does a message
        of a plausible header whose content is damaged (the damage is in it, not before it)."""
        soft = 0
        pending = set()
        if after is not None and self.buf[after + 2] == 65:
            pending.add(struct.unpack_from("<H", self.buf, after + 4)[0])
        while need > 0:
            if p >= limit:
                return p == limit
            kind, end = self.check(p)
            if kind == "tail" or end > limit:
                return True
            if kind == "bad":
                return False
            typ = self.buf[p + 2]
            if kind == "ok" and typ == 65:
                pending.add(struct.unpack_from("<H", self.buf, p + 4)[0])
            if kind == "soft" and lenient and typ != 68:
                return True
            if kind == "soft" and not (typ == 68 and struct.unpack_from("<H", self.buf, p + 3)[0] in pending):
                soft += 1
                if soft > _MAX_SOFT:
                    return False
            else:
                need -= 1
            p = end
        return True

    def resync(self, start: int, limit: int) -> int:
        """First offset >= start where three valid messages follow each other; ``limit`` if none."""
        pos = start
        while pos < limit - 2:
            stop = min(limit, pos + _WINDOW)
            window = np.frombuffer(self.buf, dtype=np.uint8, count=stop - pos, offset=pos)
            for c in (np.flatnonzero(_TYPE_LUT[window[2:]]) + pos).tolist():
                kind, end = self.check(c)
                if kind == "ok" and end <= limit and self.follows(end, 2, limit, after=c):
                    return c
            pos = stop - 2
        return limit

    # --- the walk ----------------------------------------------------------------------------------------

    def lose(self, start: int, end: int, reason: str) -> None:
        if end <= start:
            return
        lost = self.res.lost
        if lost and lost[-1][2] == reason and lost[-1][1] == start:
            lost[-1] = (lost[-1][0], end, reason)
        else:
            lost.append((start, end, reason))
        if self.before_data and not reason.startswith("data message"):
            self.defs_lost.append((start, end))

    def skip(self, reason: str) -> None:
        self.res.skipped[reason] = self.res.skipped.get(reason, 0) + 1

    def run(self) -> Framing:
        res = self.res
        pos = 16
        bounds: list[int] = []
        while pos < self.n:
            if bounds and pos >= bounds[0]:
                pos = bounds.pop(0)
                self.in_appended = True
                continue
            limit = bounds[0] if bounds else self.n
            kind, end = self.check(pos)
            if kind == "tail" and limit == self.n:
                res.truncated_tail = self.n - pos
                break
            if end > limit and kind != "bad":
                self.lose(pos, limit, "incomplete message before appended data")
                pos = limit
                continue
            if kind == "bad":
                q = self.resync(pos + 1, limit)
                self.lose(pos, q, "message framing lost")
                pos = q
                continue
            if self.follows(end, 1, limit, after=pos, lenient=True):
                self.accept(pos, end, kind)
                if pos == 16:
                    bounds = sorted({o for o in res.appended if end < o < self.n})
                pos = end
                continue
            # No valid message follows: this one's size is wrong, or the damage starts right after it. Unless
            # its content check covers every byte (formats, subscriptions, syncs), its last bytes may come from
            # past the damage, so it is dropped with the damaged range.
            q = self.resync(pos + 3, limit)
            if q >= end and kind == "ok" and self.buf[pos + 2] in _CHECKED_TO_THE_END:
                self.accept(pos, end, kind)
                self.lose(end, q, "message framing lost")
            else:
                self.lose(pos, q, "message framing lost")
            pos = q
        res.data = b"".join(self.out)
        res.subscriptions = self.subs
        res.formats = self.formats
        if not res.definitions_end:
            res.definitions_end = pos
        res.lost_definitions = self.damaged_definitions()
        return res

    def accept(self, pos: int, end: int, kind: str) -> None:
        buf, typ = self.buf, self.buf[pos + 2]
        if typ in (65, 76, 67) and self.defs:
            self.defs = False
            self.res.definitions_end = pos
        if typ == 68:
            self.before_data = False
            mid = struct.unpack_from("<H", buf, pos + 3)[0]
            sub = self.subs.get(mid)
            if sub is not None and sub.undecodable:
                sub.messages += 1
                sub.bytes += end - pos
                self.skip(f"{sub.name}: data not decoded, {sub.undecodable}")
            elif kind == "soft":
                if sub is None:
                    self.res.unknown_ids.append((mid, end - pos))
                self.lose(pos, end, "data message for an unknown message id" if sub is None
                          else "data message of the wrong size for its message id")
            elif self.in_appended:
                self.lose(pos, end, "data message in an appended section (not read)")
            else:
                self.out.append(bytes(buf[pos:end]))
            return
        if kind == "soft":
            self.lose(pos, end, f"damaged '{chr(typ)}' message")
            return
        p = bytes(buf[pos + 3:end])
        if typ == 66:  # B: pyulog would split the repaired copy at the original offsets; it is one piece now
            self.res.appended = [o for o in struct.unpack_from("<3Q", p, 16) if o]
            p = p[:8] + bytes([p[8] & ~1]) + p[9:16] + bytes(24) + p[40:]
        elif typ == 70:
            if not self.defs:
                self.skip("format message after the definitions (pyulog ignores it)")
                return
            m = _FORMAT.fullmatch(p)
            if m is None:  # classify() accepted it as a format message; lose it rather than fail
                self.lose(pos, end, "damaged 'F' message")
                return
            fields = []
            for item in filter(None, m.group(2).decode().split(";")):
                t, name = item.split(" ")
                base, _, count = t.partition("[")
                fields.append((base, int(count[:-1]) if count else 0, name))
            self.formats[m.group(1).decode()] = fields
        elif typ == 65:
            multi, mid = struct.unpack_from("<BH", p)
            name = p[3:].decode()
            old = self.subs.get(mid)
            if old is not None:
                if (old.name, old.multi_id) == (name, multi):
                    self.skip("repeated subscription message")
                else:
                    self.lose(pos, end, f"subscription reuses message id {mid} of {old.name}")
                return
            sizes = format_sizes(self.formats, name)
            sub = Subscription(name, multi)
            if isinstance(sizes, str):
                sub.undecodable = sizes
            else:
                sub.lo, sub.hi = sizes
            self.subs[mid] = sub
            if sub.undecodable:
                return
        self.out.append(struct.pack("<HB", len(p), typ) + p)

    def damaged_definitions(self) -> list[str]:
        """Names of the formats, parameters and info keys found in the damaged bytes of the definitions."""
        out = []
        for a, b in self.defs_lost:
            chunk = bytes(self.buf[max(16, a - 2):b])
            fmts = sorted({m.decode() for m in _DAMAGED_FORMAT.findall(chunk)})
            keys = sorted({m.decode() for m in _DAMAGED_KEY.findall(chunk)})
            info = sorted({m.decode() for m in _DAMAGED_INFO.findall(chunk)})
            topics = sorted(n for n in self.formats if n.encode() in chunk and n not in fmts)
            what = "; ".join(f"{label} {', '.join(v)}" for label, v in
                             (("formats", fmts), ("parameters", keys), ("info", info), ("topics", topics)) if v)
            out.append(f"bytes {a}..{b}: " + (what or "no names readable"))
        return out
