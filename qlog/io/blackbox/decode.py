"""Betaflight / INAV / Cleanflight blackbox frame decoder: one log's data section -> integer arrays.

The decoding follows the format's reference decoders (Betaflight blackbox-tools ``src/parser.c`` and
blackbox-log-viewer ``flightlog_parser.js`` / ``decoders.js``): field encodings (signed/unsigned
variable-byte, negated 14-bit, tag8_8svb, tag2_3s32, tag2_3svariable, tag8_4s16 v1/v2, null),
predictors 0-11, I/P main frames with the P-interval skip rule, S/G/H/E frames, a frame is accepted
only when the next byte starts a frame (or the log ends cleanly), and after a corrupt frame the search
restarts one byte after its start. Field values wrap to int32 / uint32 as in parser.c; the 32-bit
``time`` is unwrapped to 64 bits. The loop is written for numba (used when importable); without it
the same function runs as plain Python on ``bytes`` and lists.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from qlog.io.blackbox.fields import (
    C_HOME0,
    C_HOME1,
    U32,
    _is_marker,
    _parse_fields,
    _predict,
    _read_wide,
    _should_have_frame,
    _svb,
    _sx,
    _tag2_3s32,
    _tag2_3svariable,
    _tag8_4s16,
    _uvb,
)

FRAME_TYPES = "IPGHS"
"""Frame definition slots: 0 I (intra), 1 P (inter), 2 G (GPS), 3 H (GPS home), 4 S (slow); E has no fields."""

MAX_FIELDS = 128
PAD = 1024
"""Zero bytes appended after a log so that no frame read can leave the buffer (a frame reads < 800 bytes)."""

# stats slots returned by decode_log
N_MAIN, N_SLOW, N_EVENT, N_LOST, STATUS, END_POS, END_MARKER, TRUNC_AT = range(8)
VALID_I, VALID_P, VALID_G, VALID_H, VALID_S, VALID_E = range(8, 14)
CORRUPT, UNKNOWN_BYTES, DESYNC_I, DESYNC_P, NOREF_P, BAD_EVENT, LOST_DROPPED, RETRACTED = range(14, 22)
N_STATS = 22

LOST_CORRUPT, LOST_GARBAGE, LOST_JUMP, LOST_EVENT, LOST_FALSE_START = 1, 2, 3, 4, 5
LOST_REASONS = {LOST_CORRUPT: "corrupt frame (the next byte does not start a frame, or the frame is too long)",
                LOST_GARBAGE: "bytes that do not start a known frame",
                LOST_JUMP: "main frame rejected: time or loop iteration jumped",
                LOST_EVENT: "event frame of an unknown type",
                LOST_FALSE_START: "frames decoded from a false first frame (damage at the log's start), retracted"}

MAX_TIME_JUMP = 10 * 1000000
MAX_ITER_JUMP = 500 * 10
MAX_FRAME_LENGTH = 256



def _event(buf, p, ev):
    """Parse an E frame body into ev (type, a, b); returns (position, known, end_of_log)."""
    t = buf[p]
    p += 1
    ev[0] = t
    ev[1] = 0
    ev[2] = 0
    if t == 0:  # sync beep
        ev[1], p = _uvb(buf, p)
    elif t == 13:  # in-flight adjustment
        f = buf[p]
        p += 1
        ev[1] = f
        if f > 127:
            p += 4
        else:
            ev[2], p = _svb(buf, p)
    elif t == 14:  # logging resume: iteration, time
        ev[1], p = _uvb(buf, p)
        ev[2], p = _uvb(buf, p)
    elif t == 15:  # disarm: reason
        ev[1], p = _uvb(buf, p)
    elif t == 30:  # flight mode: new flags, old flags
        ev[1], p = _uvb(buf, p)
        ev[2], p = _uvb(buf, p)
    elif t == 40 or t == 10:  # twitch test
        p += 5
    elif t == 11:
        p += 4
    elif t == 12:
        p += 8
    elif t == 20:
        p += 1
        ev[1], p = _svb(buf, p)
        p += 2
    elif t == 255:
        msg = (69, 110, 100, 32, 111, 102, 32, 108, 111, 103, 0)  # "End of log\0"
        for k in range(11):
            if buf[p + k] != msg[k]:
                return p, False, False
        return p + 11, True, True
    else:
        return p, False, False
    return p, True, False


def decode_log(buf, end, enc, pred, sgn, nfields, cfg, main, slow, slow_at, events, lost, stats,
               cur, prev, prev2, scratch, home, values, ev):
    """Decode the data section ``buf[0:end]`` (padded with PAD zero bytes) of one log.

    main (M, nI) int64 receives the accepted main frames; slow (S, nS) / slow_at (S,) the slow frames and
    the number of main frames before each; events (E, 4) (type, main index, a, b); lost (L, 3)
    (start, end, reason). ``stats`` (N_STATS,) receives the counts; STATUS 1 means an output filled up
    (call again with larger arrays).
    """
    for k in range(N_STATS):
        stats[k] = 0
    n_main = 0
    n_slow = 0
    n_ev = 0
    n_lost = 0
    valid = False
    have_prev = False
    last_iter = -1
    last_time = -1
    rollover = 0
    lost_start = -1
    lost_reason = 0
    end_pos = end
    # The first main frame of a log has nothing to be checked against: after damage at the log's start it can
    # be one decoded from misaligned bytes, and every true frame would then look like a jump. It stays
    # unconfirmed until an I-frame agrees with it; two rejected I-frames that agree with each other instead
    # show it was false, and the frames accepted since it are retracted.
    confirmed = False
    anchor_pos = -1
    anchor_i = 0
    anchor_p = 0
    cand_iter = -1
    cand_time = -1
    pos = 0
    while pos < end:
        c = buf[pos]
        ft = -1
        if c == 73:
            ft = 0
        elif c == 80:
            ft = 1
        elif c == 71:
            ft = 2
        elif c == 72:
            ft = 3
        elif c == 83:
            ft = 4
        elif c == 69:
            ft = 5
        if ft < 0 or (ft < 5 and nfields[ft] == 0):
            valid = False
            stats[UNKNOWN_BYTES] += 1
            if lost_start < 0:
                lost_start = pos
                lost_reason = LOST_GARBAGE
            pos += 1
            continue
        start = pos
        p = pos + 1
        known = True
        log_end = False
        skipped = 0
        if ft == 5:
            p, known, log_end = _event(buf, p, ev)
        elif ft <= 1:
            if ft == 1 and last_iter >= 0:
                idx = last_iter + 1
                while not _should_have_frame(idx, cfg) and skipped < 1000000:
                    skipped += 1
                    idx += 1
            prev_time = prev[1] if have_prev else 0
            p = _parse_fields(buf, p, nfields[ft], enc[ft], pred[ft], sgn[ft], cur, prev, prev2,
                              have_prev, skipped, cfg, home, prev_time, values)
        else:
            prev_time = prev[1] if have_prev else 0
            p = _parse_fields(buf, p, nfields[ft], enc[ft], pred[ft], sgn[ft], scratch, prev, prev2,
                              False, 0, cfg, home, prev_time, values)
        if p > end:  # the frame runs past the end of the log: truncated
            stats[TRUNC_AT] = start + 1
            end_pos = start
            break
        complete = (p - start - 1) <= MAX_FRAME_LENGTH and (p == end or _is_marker(buf[p]) or log_end)
        if not complete:
            valid = False
            stats[CORRUPT] += 1
            if lost_start < 0:
                lost_start = start
                lost_reason = LOST_CORRUPT
            pos = start + 1
            continue
        pos = p
        if ft == 5:
            if not known:
                stats[BAD_EVENT] += 1
                if lost_start < 0:
                    lost_start = start
                    lost_reason = LOST_EVENT
                continue
            stats[VALID_E] += 1
            if ev[0] == 14:
                last_iter = ev[1]
                last_time = ev[2] + rollover
            if n_ev < events.shape[0]:
                events[n_ev, 0] = ev[0]
                events[n_ev, 1] = n_main
                events[n_ev, 2] = ev[1]
                events[n_ev, 3] = ev[2]
                n_ev += 1
            if log_end:
                stats[END_MARKER] = 1
                end_pos = p
                break
            continue
        if ft == 2 or ft == 3:
            if ft == 3:
                home[0] = scratch[cfg[C_HOME0]] if cfg[C_HOME0] >= 0 else 0
                home[1] = scratch[cfg[C_HOME1]] if cfg[C_HOME1] >= 0 else 0
            stats[VALID_G + ft - 2] += 1
            continue
        if ft == 4:
            stats[VALID_S] += 1
            if n_slow >= slow.shape[0]:
                stats[STATUS] = 1
                break
            for k in range(nfields[4]):
                slow[n_slow, k] = scratch[k]
            slow_at[n_slow] = n_main
            n_slow += 1
            continue
        # main frame: unwrap the 32-bit time, validate against the last accepted main frame
        t = cur[1] & U32
        t_raw = t
        it_raw = cur[0] & U32
        if last_time >= 0 and t < (last_time & U32) and ((t - (last_time & U32)) & U32) < MAX_TIME_JUMP:
            rollover += 0x100000000
        t += rollover
        cur[1] = t
        it = cur[0] & U32
        ok = (last_iter < 0 or (last_iter <= it < last_iter + MAX_ITER_JUMP
                                and last_time <= t < last_time + MAX_TIME_JUMP))
        if ft == 0 and not ok and not confirmed and n_main > 0 and cand_iter >= 0 and (
                cand_iter < it_raw < cand_iter + MAX_ITER_JUMP and cand_time <= t_raw < cand_time + MAX_TIME_JUMP):
            stats[RETRACTED] += n_main
            stats[VALID_I] -= anchor_i
            stats[VALID_P] -= anchor_p
            for k in range(n_slow):
                slow_at[k] = 0
            for k in range(n_ev):
                events[k, 1] = 0
            n_main = 0
            if n_lost < lost.shape[0]:
                lost[n_lost, 0] = anchor_pos
                lost[n_lost, 1] = start
                lost[n_lost, 2] = LOST_FALSE_START
                n_lost += 1
            lost_start = -1
            rollover = 0
            t = t_raw
            cur[1] = t
            it = it_raw
            ok = True
            confirmed = True
        if ft == 0:
            if not ok:
                valid = False
                stats[DESYNC_I] += 1
                if not confirmed:
                    cand_iter = it_raw
                    cand_time = t_raw
                if lost_start < 0:
                    lost_start = start
                    lost_reason = LOST_JUMP
                continue
            if last_iter >= 0:
                confirmed = True
            valid = True
        else:
            if not valid:
                stats[NOREF_P] += 1
                continue
            if not ok:
                valid = False
                stats[DESYNC_P] += 1
                if lost_start < 0:
                    lost_start = start
                    lost_reason = LOST_JUMP
                continue
        if n_main >= main.shape[0]:
            stats[STATUS] = 1
            break
        stats[VALID_I + ft] += 1
        if anchor_pos < 0:
            anchor_pos = start
        if ft == 0:
            anchor_i += 1
        else:
            anchor_p += 1
        last_iter = it
        last_time = t
        for k in range(nfields[0]):
            main[n_main, k] = cur[k]
        n_main += 1
        if lost_start >= 0:
            if n_lost < lost.shape[0]:
                lost[n_lost, 0] = lost_start
                lost[n_lost, 1] = start
                lost[n_lost, 2] = lost_reason
                n_lost += 1
            else:
                stats[LOST_DROPPED] += 1
            lost_start = -1
        if ft == 0:
            for k in range(nfields[0]):
                prev[k] = cur[k]
                prev2[k] = cur[k]
        else:
            for k in range(nfields[0]):
                prev2[k] = prev[k]
                prev[k] = cur[k]
        have_prev = True
    if lost_start >= 0 and n_lost < lost.shape[0]:
        lost[n_lost, 0] = lost_start
        lost[n_lost, 1] = end_pos
        lost[n_lost, 2] = lost_reason
        n_lost += 1
    stats[N_MAIN] = n_main
    stats[N_SLOW] = n_slow
    stats[N_EVENT] = n_ev
    stats[N_LOST] = n_lost
    stats[END_POS] = end_pos
    return n_main


_PY_FUNCS = (_uvb, _svb, _sx, _read_wide, _tag2_3s32, _tag2_3svariable, _tag8_4s16, _predict, _parse_fields,
             _is_marker, _should_have_frame, _event)


def _jit() -> Callable[..., Any] | None:
    """decode_log compiled with numba, or None when numba is not importable.

    The helpers are registered as jitable (they stay plain Python functions for the fallback path).
    """
    try:
        from numba.extending import register_jitable

        from qlog._numba_cache import njit
    except ImportError:
        return None
    for f in _PY_FUNCS:
        register_jitable(f)
    return njit(cache=True, nogil=True)(decode_log)


DECODER: Callable[..., Any] | Literal[False] | None = None
"""The compiled decoder (set on first use); ``False`` when numba is unavailable."""


def run(data: bytes, enc: np.ndarray, pred: np.ndarray, sgn: np.ndarray, nfields: np.ndarray, cfg: np.ndarray,
        use_numba: bool | None = None) -> dict[str, Any]:
    """Decode one log's data section; grows the output arrays until everything fits.

    Parameters
    ----------
    data : the bytes from the first data frame to the log's end
    enc, pred, sgn : (5, MAX_FIELDS) int64 field encodings, predictors, signedness for I, P, G, H, S
    nfields : (5,) int64 field counts (0 = frame type not defined)
    cfg : (N_CFG,) int64 header constants (see the C_* slots)

    Returns
    -------
    dict with ``main`` (M, nI) int64, ``slow`` (S, nS), ``slow_at`` (S,), ``events`` (E, 4), ``lost`` (L, 3),
    ``stats`` (N_STATS,)
    """
    global DECODER
    if use_numba is None or use_numba:
        if DECODER is None:
            DECODER = _jit() or False
        fast = DECODER or None
    else:
        fast = None
    n = len(data)
    cap = n // 12 + 64
    while True:
        main = np.zeros((cap, max(int(nfields[0]), 1)), dtype=np.int64)
        slow = np.zeros((cap // 4 + 16, max(int(nfields[4]), 1)), dtype=np.int64)
        slow_at = np.zeros(slow.shape[0], dtype=np.int64)
        events = np.zeros((4096, 4), dtype=np.int64)
        lost = np.zeros((4096, 3), dtype=np.int64)
        stats = np.zeros(N_STATS, dtype=np.int64)
        if fast is not None:
            buf = np.zeros(n + PAD, dtype=np.int64)
            buf[:n] = np.frombuffer(data, dtype=np.uint8)
            scratch = [np.zeros(MAX_FIELDS, dtype=np.int64) for _ in range(6)]
            fast(buf, n, enc, pred, sgn, nfields, cfg, main, slow, slow_at, events, lost, stats,
                 scratch[0], scratch[1], scratch[2], scratch[3], scratch[4][:2], scratch[5][:8],
                 np.zeros(3, dtype=np.int64))
        else:
            padded = bytes(data) + bytes(PAD)
            lists = [[0] * MAX_FIELDS for _ in range(4)]
            decode_log(padded, n, enc.tolist(), pred.tolist(), sgn.tolist(), nfields.tolist(), cfg.tolist(), main,
                       slow, slow_at, events, lost, stats, lists[0], lists[1], lists[2], lists[3], [0, 0],
                       [0] * 8, [0, 0, 0])
        if stats[STATUS] == 0 or cap > n + 64:
            break
        cap = n + 64
    return {"main": main[:stats[N_MAIN]], "slow": slow[:stats[N_SLOW]], "slow_at": slow_at[:stats[N_SLOW]],
            "events": events[:stats[N_EVENT]], "lost": lost[:stats[N_LOST]], "stats": stats}
