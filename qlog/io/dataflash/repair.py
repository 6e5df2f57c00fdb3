"""DataFlash damage handling: a copy pymavlink can index, and messages whose stamps are damage.

pymavlink indexes the whole file before it yields a message, and one damaged format definition (an FMT with
a format character it does not know, an FMTU with fewer unit letters than columns) makes it fail on the
whole file. :func:`sanitized` keeps only the messages the importer's own framing walk accepted, without
such definitions, so the rest of the file can still be read.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from qlog.io.report import ImportReport

HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
MAX_BOOT_US = 30 * 86400 * 1e6
"""A boot-clock stamp beyond 30 days is taken as damage (a message header matched inside damaged bytes)."""
SPIKE_US = 1e6


def _text(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("latin-1")


def _fmt_ok(body: bytes, known: dict[str, Any]) -> bool:
    """An FMT body (Type, Length, Name, Format, Columns) pymavlink can use."""
    length, fmt, cols = body[1], _text(body[6:22]), _text(body[22:86])
    if not fmt or any(c not in known for c in fmt) or len(cols.split(",")) != len(fmt):
        return False
    try:
        size = struct.calcsize("<" + "".join(known[c][0] for c in fmt))
    except struct.error:
        return False
    return size + 3 == length


def sanitized(data: bytes, messages: list[tuple[int, int]]) -> tuple[bytes, np.ndarray, np.ndarray, int]:
    """The accepted messages without unusable FMT/FMTU definitions.

    Returns
    -------
    clean : the bytes pymavlink re-reads
    new_at, old_at : (M,) start of every kept message in ``clean`` and in ``data`` (to map offsets back)
    dropped : number of definitions left out
    """
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    ncols: dict[int, int] = {}
    fmtu = -1
    keep: list[tuple[int, int]] = []
    dropped = 0
    for pos, size in messages:
        typ = data[pos + 2]
        body = data[pos + 3:pos + size]
        if typ == FMT_TYPE:
            if len(body) < 86 or not _fmt_ok(body, FORMAT_TO_STRUCT):
                dropped += 1
                continue
            ncols[body[0]] = len(_text(body[6:22]))
            if _text(body[2:6]) == "FMTU" and _text(body[6:22]) == "QBNN":
                fmtu = body[0]
        elif typ == fmtu:
            ref, units, mults = body[8], _text(body[9:25]), _text(body[25:41])
            if ref not in ncols or len(units) < ncols[ref] or len(mults) < ncols[ref]:
                dropped += 1
                continue
        keep.append((pos, size))
    clean = b"".join(data[p:p + s] for p, s in keep)
    old_at = np.array([p for p, _ in keep], dtype=np.int64)
    new_at = np.concatenate([[0], np.cumsum([s for _, s in keep])[:-1]]).astype(np.int64) if keep else old_at
    return clean, new_at, old_at, dropped


def drop_time_spikes(msgs: dict[str, dict[str, Any]], rep: ImportReport, lose: Any) -> None:
    """Drop messages whose stamp breaks the boot clock's order by more than SPIKE_US against both neighbours
    of their type (worst first), or lies beyond MAX_BOOT_US: pymavlink resynchronises on any a3 95 pair, so
    inside damaged bytes it can decode a message of garbage. ``lose(rep, start, end, reason)`` records them."""
    for name, cols in msgs.items():
        if "TimeUS" in cols:
            t = cols["TimeUS"]
        elif "TimeMS" in cols and name not in ("GPS", "GPS2"):
            t = cols["TimeMS"] * 1000.0
        else:
            continue
        if t is None or len(t) < 2:
            continue
        bad = ~np.isfinite(t) | (t < 0) | (t > MAX_BOOT_US)
        for _ in range(100):  # the worst spike first: its neighbours break the order only against it
            idx = np.flatnonzero(~bad)
            u = t[idx]
            if len(u) < 2:
                break
            prev = np.concatenate([[-np.inf], u[:-1]])
            nxt = np.concatenate([u[1:], [np.inf]])
            worst = np.maximum(np.minimum(u - prev, u - nxt), np.minimum(prev - u, nxt - u))
            j = int(np.argmax(worst))
            if worst[j] <= SPIKE_US:
                break
            bad[idx[j]] = True
        if not bad.any():
            continue
        for at in cols["_start"][bad][:20]:
            lose(rep, int(at), int(at) + cols["_length"], f"{name} message with a stamp out of the boot clock's "
                                                         f"order (damaged)")
        keep = ~bad
        for k, v in cols.items():
            if isinstance(v, np.ndarray):
                cols[k] = v[keep]
            elif isinstance(v, list):
                cols[k] = [x for x, ok in zip(v, keep) if ok]
        rep.skip(f"{name}: stamp out of the boot clock's order (damaged message)", int(bad.sum()))
