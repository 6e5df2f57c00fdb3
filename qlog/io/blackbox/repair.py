"""Blackbox logs with damaged headers: a header completed from another log of the same file.

Betaflight writes the same header for every log of a session, except the start time and the battery
reference; a log whose header lost a line (or whose field definitions no longer drive the decoder) is
decoded with the lines of a log whose header agrees with it on every other line, as far as that goes.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from qlog.io.blackbox import header as bh


def plan_of(h: bh.Header) -> tuple[np.ndarray, ...] | str:
    """The decode plan of a header, or why there is none."""
    try:
        return bh.plan(copy.deepcopy(h))
    except bh.HeaderError as e:
        return str(e)


def padding(b: bytes) -> bool:
    """Erased flash (0xFF) or zero fill only."""
    return not b.strip(b"\x00\xff")


def donor(k: int, headers: list[bh.Header], plans: list[Any]) -> int | None:
    """Index of an intact log whose header agrees with log k's on every field definition log k parsed and on
    all but a few other lines (the start time and battery reference differ between arming)."""
    h = headers[k]
    best, best_agree = None, -1
    for j, g in enumerate(headers):
        if j == k or g.damaged or isinstance(plans[j], str):
            continue
        differ = sum(g.frames.get(t, {}).get(w) != v for t, d in h.frames.items() for w, v in d.items()
                     if f"Field {t} {w}" in h.lines)
        if differ > (1 if isinstance(plans[k], str) else 0):
            continue  # one differing definition is taken as the damage only when it makes the header unusable
        agree = sum(g.values.get(key) == v for key, v in h.values.items())
        if len(h.values) - agree <= max(3, len(h.values) // 20) and agree > best_agree:
            best, best_agree = j, agree
    return best


def merged(h: bh.Header, g: bh.Header, g_index: int) -> bh.Header:
    """h's own lines, completed by g's for the lines h lacks."""
    frames = copy.deepcopy(g.frames)
    damaged = list(h.damaged)
    for t, d in h.frames.items():
        for w, v in d.items():
            key = f"Field {t} {w}"
            if key not in h.lines:
                continue
            if g.frames.get(t, {}).get(w, v) != v:
                why = f"field definition '{key}' differs from log {g_index}'s and makes the header unusable"
                damaged.append((*h.lines[key], why))
            else:
                frames.setdefault(t, {})[w] = list(v)
    return bh.Header(h.start, h.data_start, h.end, values={**g.values, **h.values}, frames=frames,
                     lines=dict(h.lines), damaged=damaged)


def recover(k: int, headers: list[bh.Header], plans: list[Any], notes: list[str]) -> tuple[bh.Header, Any]:
    """Log k's header and plan, completed from a donor log when it is damaged or unusable."""
    h, plan = headers[k], plans[k]
    if not h.damaged and not isinstance(plan, str):
        return h, plan
    j = donor(k, headers, plans)
    if j is None:
        return h, plan
    m = merged(h, headers[j], j + 1)
    mp = plan_of(m)
    if isinstance(mp, str):
        return h, plan
    missing = sorted(set(headers[j].lines) - set(h.lines))
    what = (f"line(s) {', '.join(missing[:6])}" + (" ..." if len(missing) > 6 else "") + " taken" if missing
            else "decoded with the definitions")
    notes.append(f"log {k + 1}: header damaged; {what} from log {j + 1}, whose header agrees on the other lines")
    return m, mp
