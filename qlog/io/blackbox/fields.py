"""Blackbox field decoding: the variable-byte and tagged group encodings and the predictors.

Pure integer functions over a byte buffer (``bytes`` or an int64 array) and small integer arrays, written so
that numba can compile them (:mod:`qlog.io.blackbox.decode` registers them as jitable); the layouts follow
blackbox-tools ``decoders.c`` / blackbox-log-viewer ``decoders.js`` and the firmware's encoders.
"""

from __future__ import annotations

U32 = 0xFFFFFFFF

# cfg slots
C_DATA_VERSION, C_MINTHROTTLE, C_MOTOR_LOW, C_VBATREF, C_INT_I, C_P_NUM, C_P_DENOM, C_MOTOR0 = range(8)
C_HOME0, C_HOME1, C_GPS_TIME = range(8, 11)
N_CFG = 11


def _uvb(buf, p):
    result = 0
    shift = 0
    for _ in range(5):
        b = buf[p]
        p += 1
        result |= (b & 0x7F) << shift
        if b < 128:
            return result & U32, p
        shift += 7
    return 0, p


def _svb(buf, p):
    u, p = _uvb(buf, p)
    return (u >> 1) ^ -(u & 1), p


def _sx(v, bits):
    return v - (1 << bits) if v & (1 << (bits - 1)) else v


def _read_wide(buf, p, lead, values):
    """tag2_3s32 / tag2_3svariable selector 3: three fields of 8, 16, 24 or 32 bits, sizes in lead's low bits."""
    for i in range(3):
        size = lead & 0x03
        if size == 0:
            values[i] = _sx(buf[p], 8)
            p += 1
        elif size == 1:
            values[i] = _sx(buf[p] | (buf[p + 1] << 8), 16)
            p += 2
        elif size == 2:
            values[i] = _sx(buf[p] | (buf[p + 1] << 8) | (buf[p + 2] << 16), 24)
            p += 3
        else:
            values[i] = _sx(buf[p] | (buf[p + 1] << 8) | (buf[p + 2] << 16) | (buf[p + 3] << 24), 32)
            p += 4
        lead >>= 2
    return p


def _tag2_3s32(buf, p, values):
    lead = buf[p]
    p += 1
    sel = lead >> 6
    if sel == 0:
        values[0] = _sx((lead >> 4) & 0x03, 2)
        values[1] = _sx((lead >> 2) & 0x03, 2)
        values[2] = _sx(lead & 0x03, 2)
    elif sel == 1:
        values[0] = _sx(lead & 0x0F, 4)
        b = buf[p]
        p += 1
        values[1] = _sx(b >> 4, 4)
        values[2] = _sx(b & 0x0F, 4)
    elif sel == 2:
        values[0] = _sx(lead & 0x3F, 6)
        values[1] = _sx(buf[p] & 0x3F, 6)
        values[2] = _sx(buf[p + 1] & 0x3F, 6)
        p += 2
    else:
        p = _read_wide(buf, p, lead, values)
    return p


def _tag2_3svariable(buf, p, values):
    """Bit layouts of the firmware's blackboxWriteTag2_3SVariable: 2/2/2, 5/5/4, 8/7/7 or wide."""
    lead = buf[p]
    p += 1
    sel = lead >> 6
    if sel == 0:
        values[0] = _sx((lead >> 4) & 0x03, 2)
        values[1] = _sx((lead >> 2) & 0x03, 2)
        values[2] = _sx(lead & 0x03, 2)
    elif sel == 1:
        b = buf[p]
        p += 1
        values[0] = _sx((lead >> 1) & 0x1F, 5)
        values[1] = _sx(((lead & 0x01) << 4) | (b >> 4), 5)
        values[2] = _sx(b & 0x0F, 4)
    elif sel == 2:
        b, c = buf[p], buf[p + 1]
        p += 2
        values[0] = _sx(((lead & 0x3F) << 2) | (b >> 6), 8)
        values[1] = _sx(((b & 0x3F) << 1) | (c >> 7), 7)
        values[2] = _sx(c & 0x7F, 7)
    else:
        p = _read_wide(buf, p, lead, values)
    return p


def _tag8_4s16(buf, p, values, version):
    sel = buf[p]
    p += 1
    if version < 2:
        i = 0
        while i < 4:
            s = sel & 0x03
            if s == 0:
                values[i] = 0
            elif s == 1:
                b = buf[p]
                p += 1
                values[i] = _sx(b & 0x0F, 4)
                i += 1
                sel >>= 2
                if i < 4:
                    values[i] = _sx(b >> 4, 4)
            elif s == 2:
                values[i] = _sx(buf[p], 8)
                p += 1
            else:
                values[i] = _sx(buf[p] | (buf[p + 1] << 8), 16)
                p += 2
            sel >>= 2
            i += 1
        return p
    nibble = 0
    held = 0
    for i in range(4):
        s = sel & 0x03
        if s == 0:
            values[i] = 0
        elif s == 1:
            if nibble == 0:
                held = buf[p]
                p += 1
                values[i] = _sx(held >> 4, 4)
                nibble = 1
            else:
                values[i] = _sx(held & 0x0F, 4)
                nibble = 0
        elif s == 2:
            if nibble == 0:
                values[i] = _sx(buf[p], 8)
                p += 1
            else:
                c1 = (held & 0x0F) << 4
                held = buf[p]
                p += 1
                values[i] = _sx(c1 | (held >> 4), 8)
        else:
            if nibble == 0:
                values[i] = _sx((buf[p] << 8) | buf[p + 1], 16)
                p += 2
            else:
                c1, c2 = buf[p], buf[p + 1]
                p += 2
                values[i] = _sx(((held & 0x0F) << 12) | (c1 << 4) | (c2 >> 4), 16)
                held = c2
        sel >>= 2
    return p


def _predict(pred, i, v, cur, prev, prev2, have_prev, cfg, home, prev_time):
    if pred == 0:
        return v
    if pred == 1:
        return v + prev[i] if have_prev else v
    if pred == 2:
        return v + 2 * prev[i] - prev2[i] if have_prev else v
    if pred == 3:
        if not have_prev:
            return v
        s = prev[i] + prev2[i]
        return v + (s // 2 if s >= 0 else -((-s) // 2))  # C division truncates toward zero
    if pred == 4:
        return v + cfg[C_MINTHROTTLE]
    if pred == 5:
        return v + cur[cfg[C_MOTOR0]]
    if pred == 7:
        return v + home[0]
    if pred == 256:
        return v + home[1]
    if pred == 8:
        return v + 1500
    if pred == 9:
        return v + cfg[C_VBATREF]
    if pred == 10:
        return v + prev_time
    if pred == 11:
        return v + cfg[C_MOTOR_LOW]
    return v


def _parse_fields(buf, p, nf, enc, pred, sgn, cur, prev, prev2, have_prev, skipped, cfg, home, prev_time, values):
    """Decode one frame's fields into cur; returns the position after the frame."""
    version = cfg[C_DATA_VERSION]
    i = 0
    while i < nf:
        if pred[i] == 6:  # increment: nothing stored in the frame
            cur[i] = skipped + 1 + (prev[i] if have_prev else 0)
            i += 1
            continue
        e = enc[i]
        n = 1
        if e == 0:
            values[0], p = _svb(buf, p)
        elif e == 1:
            values[0], p = _uvb(buf, p)
        elif e == 3:
            u, p = _uvb(buf, p)
            if u & 0x2000:  # sign-extend 14 bits (parser.c signExtend14Bit)
                u = ((u | 0xFFFFC000) & U32) - 0x100000000
            values[0] = -u
        elif e == 6:
            j = i + 1
            while j < i + 8 and j < nf and enc[j] == 6:
                j += 1
            n = j - i
            if n == 1:
                values[0], p = _svb(buf, p)
            else:
                head = buf[p]
                p += 1
                for k in range(8):
                    if head & 1:
                        values[k], p = _svb(buf, p)
                    else:
                        values[k] = 0
                    head >>= 1
        elif e == 7:
            p = _tag2_3s32(buf, p, values)
            n = 3
        elif e == 8:
            p = _tag8_4s16(buf, p, values, version)
            n = 4
        elif e == 10:
            p = _tag2_3svariable(buf, p, values)
            n = 3
        else:  # 9: null
            values[0] = 0
        for k in range(n):
            if i + k >= nf:
                break
            v = _predict(pred[i + k], i + k, values[k], cur, prev, prev2, have_prev, cfg, home, prev_time)
            v &= U32
            if sgn[i + k] and v >= 0x80000000:
                v -= 0x100000000
            cur[i + k] = v
        i += n
    return p


def _is_marker(c):
    return c == 73 or c == 80 or c == 71 or c == 72 or c == 83 or c == 69


def _should_have_frame(index, cfg):
    return (index % cfg[C_INT_I] + cfg[C_P_NUM] - 1) % cfg[C_P_DENOM] < cfg[C_P_NUM]
