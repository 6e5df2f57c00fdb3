"""Decode many serialized ROS messages at once: a vectorised CDR / ROS 1 walker with a generic fallback.

A message type's field definitions (from a rosbags ``Typestore``) are compiled
once into a plan of primitive reads. The plan runs over a whole
:class:`RawBatch` with one numpy gather per field: every message has its own
cursor, so variable-length strings (``header.frame_id``) and sequences are
handled per message without a Python loop. CDR alignment is relative to the
byte after the 4-byte encapsulation header, as in the OMG CDR rules; ROS 1
serialization has no alignment and no string terminator.

Messages the plan cannot take (big-endian CDR, bounds failures, a sequence of
structs whose length varies) go through rosbags' own deserializer one by one,
so the values are those rosbags gives in every case.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys.base import normalize_fieldname

from qlog.errors import QlogError
from qlog.io.ros.cdr_plan import Op, compile_plan, outputs


@dataclass(frozen=True)
class RawBatch:
    """Serialized messages of one topic inside one byte buffer.

    data : (B,) uint8; start, size : (N,) int64 byte offsets and lengths into data;
    log_time_ns : (N,) int64 container (receive) time.
    """

    data: np.ndarray
    start: np.ndarray
    size: np.ndarray
    log_time_ns: np.ndarray

    def __len__(self) -> int:
        return int(self.start.size)

    def message(self, i: int) -> bytes:
        s = int(self.start[i])
        return self.data[s:s + int(self.size[i])].tobytes()

    @classmethod
    def from_messages(cls, raws: Sequence[bytes], log_time_ns: Iterable[int]) -> RawBatch:
        """Concatenate separate message buffers (the per-message container paths).

        A log time beyond int64 (a damaged uint64 field, after the year 2262) is clipped to the int64
        maximum: a far-future stamp the time checks then see as a jump.
        """
        size = np.fromiter(map(len, raws), np.int64, len(raws))
        start = np.zeros(len(raws), np.int64)
        np.cumsum(size[:-1], out=start[1:])
        data = np.frombuffer(b"".join(raws), np.uint8)
        big = np.iinfo(np.int64).max
        times = np.fromiter((min(int(t), big) for t in log_time_ns), np.int64, len(raws))
        return cls(data, start, size, times)


@dataclass(frozen=True)
class Strings:
    """A string column: distinct values and, per message, the index of its value."""

    values: tuple[str, ...]
    index: np.ndarray

    def __len__(self) -> int:
        return int(self.index.size)

    def take(self, sel: np.ndarray) -> Strings:
        return Strings(self.values, self.index[sel])

    @property
    def first(self) -> str:
        return self.values[int(self.index[0])] if self.index.size else ""


Column = np.ndarray | Strings


@dataclass(frozen=True)
class Decoded:
    """Requested columns of N messages; rows where ``valid`` is False did not decode."""

    columns: dict[str, Column]
    valid: np.ndarray
    fast: int
    """How many messages the vectorised path decoded."""


class _Unsupported(Exception):
    """The plan meets a construct it cannot vectorise."""


# ----------------------------------------------------------------------------------------------
# vectorised execution

class _Cursor:
    """Per-message read positions over one buffer."""

    def __init__(self, data: np.ndarray, start: np.ndarray, size: np.ndarray, cdr: bool) -> None:
        self.data = data
        self.cdr = cdr
        self.start = start
        self.end = start + size
        self.origin = start + 4 if cdr else start.copy()
        self.pos = self.origin.copy()
        self.bad = np.zeros(start.size, bool)

    def align(self, a: int, where: np.ndarray | None = None) -> None:
        if self.cdr and a > 1:
            new = self.origin + ((self.pos - self.origin + (a - 1)) & -a)
            self.pos = new if where is None else np.where(where, new, self.pos)

    def take(self, dtype: str, count: int = 1) -> np.ndarray:
        """Read ``count`` values of ``dtype`` at every cursor, (N, count), and advance past them."""
        raw = "u1" if dtype == "?" else dtype
        itemsize = np.dtype(raw).itemsize
        self.align(min(itemsize, 8))
        width = itemsize * count
        self.bad |= self.pos + width > self.end
        pos = self.pos
        if self.bad.any():
            pos = np.clip(np.where(self.bad, self.start, pos), 0, max(self.data.size - width, 0))
        values = _gather_typed(self.data, pos, "<" + raw, count)
        self.pos = self.pos + width
        return values != 0 if dtype == "?" else values

    def skip(self, nbytes: np.ndarray | int) -> None:
        self.pos = self.pos + nbytes
        self.bad |= self.pos > self.end


def _gather(data: np.ndarray, pos: np.ndarray, width: int) -> np.ndarray:
    """(N, width) bytes starting at each position: a strided view when the spacing is constant."""
    n = pos.size
    if width == 0 or n == 0 or data.size < width:
        return np.zeros((n, width), np.uint8)
    if n == 1:
        return data[int(pos[0]):int(pos[0]) + width][None, :]
    d = int(pos[1] - pos[0])
    if d > 0 and int(pos[-1] - pos[0]) == d * (n - 1) and np.all(np.diff(pos) == d):
        return np.ndarray((n, width), np.uint8, buffer=data, offset=int(pos[0]), strides=(d, 1))
    return data[pos[:, None] + np.arange(width)]


def _gather_typed(data: np.ndarray, pos: np.ndarray, dtype: str, count: int) -> np.ndarray:
    """(N, count) values of ``dtype`` starting at each byte position.

    Constant spacing gives a strided view; otherwise positions are grouped by their residue
    modulo the item size and read through a typed view of the buffer shifted by that residue,
    so the gather moves whole items rather than bytes.
    """
    dt = np.dtype(dtype)
    size = dt.itemsize
    n = pos.size
    if n == 0 or count == 0 or data.size < size * count:
        return np.zeros((n, count), dt)
    d = int(pos[1] - pos[0]) if n > 1 else 1
    if d > 0 and int(pos[-1] - pos[0]) == d * (n - 1) and (n < 3 or np.all(np.diff(pos) == d)):
        return np.ndarray((n, count), dt, buffer=data, offset=int(pos[0]), strides=(d, size)).copy()
    out = np.empty((n, count), dt)
    residue = pos % size
    shifts = [int(residue[0])] if np.all(residue == residue[0]) else np.unique(residue).tolist()
    for k in shifts:
        view = np.ndarray(((data.size - k) // size,), dt, buffer=data, offset=k)
        sel = slice(None) if len(shifts) == 1 else residue == k
        q = (pos[sel] - k) // size
        out[sel] = view[q[:, None] + np.arange(count)] if count > 1 else view[q][:, None]
    return out


def _strings(cur: _Cursor, n_content: np.ndarray) -> Strings:
    """Decode the strings whose content starts at the cursors (``n_content`` bytes each)."""
    values: list[str] = []
    index = np.zeros(cur.pos.size, np.int64)
    lookup: dict[bytes, int] = {}
    ok = ~cur.bad
    for ln in np.unique(n_content[ok]).tolist():
        sel = np.flatnonzero(ok & (n_content == ln))
        rows = np.ascontiguousarray(_gather(cur.data, cur.pos[sel], ln))
        if ln == 0 or np.all(rows == rows[0]):
            uniq, inv = rows[:1], np.zeros(sel.size, np.int64)
        else:
            u, inv = np.unique(rows.view(f"V{ln}").ravel(), return_inverse=True)
            uniq = u.view(np.uint8).reshape(-1, ln)
        codes = np.empty(len(uniq), np.int64)
        for j, row in enumerate(uniq):
            b = row.tobytes()
            if b not in lookup:
                try:
                    s = b.decode()
                except UnicodeDecodeError:
                    lookup[b] = -1
                else:
                    lookup[b] = len(values)
                    values.append(s)
            codes[j] = lookup[b]
        index[sel] = codes[inv.ravel()]
    cur.bad |= index < 0
    index[index < 0] = 0
    return Strings(tuple(values) or ("",), index)


def _run(cur: _Cursor, ops: Sequence[Op], cols: dict[str, Any]) -> bool:
    """Execute ops, collecting outputs into cols. False if it met a construct it cannot walk."""
    for op in ops:
        if op.kind == "stop":
            return False
        if op.kind == "prim":
            if all(p is None for p in op.paths):
                size = np.dtype(op.dtype).itemsize
                cur.align(min(size, 8))
                cur.skip(size * op.count * len(op.paths))
            elif op.count == 1:
                v = cur.take(op.dtype, len(op.paths))
                for j, p in enumerate(op.paths):
                    if p is not None:
                        _put(cols, p, op.slot, v[:, j])
            elif op.paths[0] is not None:  # an array: one path, and not all paths are None
                _put(cols, op.paths[0], op.slot, cur.take(op.dtype, op.count))
        elif op.kind == "str":
            length = cur.take("u4")[:, 0].astype(np.int64)
            if cur.cdr:
                cur.bad |= length < 1
            cur.bad |= cur.pos + length > cur.end
            length = np.where(cur.bad, 0, length)
            if cur.cdr:
                last = np.where(cur.bad, 0, cur.pos + length - 1)
                cur.bad |= np.where(cur.bad, False, cur.data[np.clip(last, 0, cur.data.size - 1)] != 0)
            if op.paths[0] is not None:
                content = np.maximum(length - 1, 0) if cur.cdr else length
                _put(cols, op.paths[0], op.slot, _strings(cur, content))
            cur.skip(length)
        elif op.kind == "seq":
            count = cur.take("u4")[:, 0].astype(np.int64)
            size = np.dtype(op.dtype).itemsize
            cur.bad |= count * size > cur.end - cur.pos
            count = np.where(cur.bad, 0, count)
            cur.align(min(size, 8), where=count > 0)
            if op.paths[0] is not None:
                n = _constant(count[~cur.bad], op.paths[0])
                here = cur.pos
                _put(cols, op.paths[0], op.slot, cur.take(op.dtype, n) if n else np.zeros((count.size, 0)))
                cur.pos = here
            cur.skip(count * size)
        else:
            count = cur.take("u4")[:, 0].astype(np.int64)
            n = _constant(count[~cur.bad], op.paths[0])
            if n > 4096:
                raise _Unsupported(op.paths[0])
            for k in range(n):
                if not _run(cur, [Op(o.kind, o.paths, k, o.dtype, o.count, o.sub) for o in op.sub], cols):
                    return False
            if n == 0:
                for p in outputs(op.sub)[0]:
                    cols.setdefault(p, {})
    return True


def _constant(count: np.ndarray, path: str | None) -> int:
    if count.size and np.any(count != count[0]):
        raise _Unsupported(path)
    return int(count[0]) if count.size else 0


def _put(cols: dict[str, Any], path: str, slot: int | None, value: Any) -> None:
    if slot is None:
        cols[path] = value
    else:
        cols.setdefault(path, {})[slot] = value


def _normal(a: Any) -> np.ndarray:
    """float64 for floats, int64 for integers, bool for bools: the same dtypes from both paths."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        return a.astype(np.float64, copy=False)
    if a.dtype.kind in "iu":
        return a.astype(np.int64, copy=False)
    if a.dtype.kind == "b":
        return a.astype(bool, copy=False)
    return a.astype(np.float64)


def _fast(batch: RawBatch, idx: np.ndarray, ops: Sequence[Op],
          cdr: bool) -> tuple[dict[str, Column], np.ndarray]:
    cur = _Cursor(batch.data, batch.start[idx], batch.size[idx], cdr)
    cols: dict[str, Any] = {}
    if _run(cur, ops, cols):
        used = cur.pos - cur.start
        size = cur.end - cur.start
        cur.bad |= (used + 3 < size) if cdr else (used != size)
    out: dict[str, Column] = {}
    for path, v in cols.items():
        if isinstance(v, dict) and v and isinstance(next(iter(v.values())), Strings):
            v = _strings_by_slot([v[k] for k in sorted(v)])
        elif isinstance(v, dict):
            v = np.stack([v[k] for k in sorted(v)], axis=1) if v else np.zeros((idx.size, 0))
        out[path] = v if isinstance(v, Strings) else _normal(v)
    return out, ~cur.bad


def _strings_by_slot(slots: list[Strings]) -> Strings:
    """One string column per element of a sequence of structs -> one Strings with an (N, n) index."""
    values: list[str] = []
    index = np.empty((slots[0].index.size, len(slots)), np.int64)
    for k, s in enumerate(slots):
        remap = np.array([_intern(values, v) for v in s.values], np.int64)
        index[:, k] = remap[s.index]
    return Strings(tuple(values) or ("",), index)


# ----------------------------------------------------------------------------------------------
# generic path

_DECODE_ERRORS = (SerdeError, AttributeError, KeyError, IndexError, ValueError, TypeError, OverflowError,
                  MemoryError)


def _extract(msg: Any, path: str) -> Any:
    v = msg
    for part in path.split("."):
        name = normalize_fieldname(part)
        v = [getattr(x, name) for x in v] if isinstance(v, list) else getattr(v, name)
    return v


def _generic(batch: RawBatch, idx: np.ndarray, typestore: Any, msgtype: str, paths: Sequence[str],
             cdr: bool) -> tuple[dict[str, list], np.ndarray]:
    deser = typestore.deserialize_cdr if cdr else typestore.deserialize_ros1
    values: dict[str, list] = {p: [] for p in paths}
    ok = np.zeros(idx.size, bool)
    for j, i in enumerate(idx.tolist()):
        try:
            msg = deser(batch.message(i), msgtype)
            got = [_extract(msg, p) for p in paths]
        except _DECODE_ERRORS:
            continue
        ok[j] = True
        for p, g in zip(paths, got):
            values[p].append(g)
    return values, ok


def _stack(vals: list) -> Column:
    """Column from per-message values (numbers, strings, arrays or lists)."""
    if not vals:
        return np.zeros(0)
    if isinstance(vals[0], str):
        uniq = sorted(set(vals))
        where = {s: k for k, s in enumerate(uniq)}
        return Strings(tuple(uniq), np.fromiter((where[s] for s in vals), np.int64, len(vals)))
    if np.isscalar(vals[0]):
        return _normal(np.asarray(vals))
    rows = [np.asarray(v).ravel() for v in vals]
    width = max(r.size for r in rows)
    if all(r.size == width for r in rows):
        return _normal(np.stack(rows)) if width else np.zeros((len(rows), 0))
    out = np.full((len(rows), width), np.nan)
    for k, r in enumerate(rows):
        out[k, :r.size] = r
    return out


def _merge(n: int, parts: list[tuple[np.ndarray, dict[str, Column]]],
           paths: Sequence[str]) -> dict[str, Column]:
    out: dict[str, Column] = {}
    for p in paths:
        pieces = [(sel, cols[p]) for sel, cols in parts if sel.size and p in cols]
        if not pieces:
            out[p] = np.zeros(n)
        elif len(pieces) == 1 and pieces[0][0].size == n:
            out[p] = pieces[0][1]
        elif isinstance(pieces[0][1], Strings):
            out[p] = _merge_strings(n, p, pieces)
        else:
            out[p] = _merge_arrays(n, p, pieces)
    return out


def _merge_strings(n: int, path: str, pieces: list[tuple[np.ndarray, Column]]) -> Strings:
    """One string column of n messages from the (message indices, column) of each message layout."""
    values: list[str] = []
    index = np.zeros(n, np.int64)
    for sel, c in pieces:
        if not isinstance(c, Strings):
            raise QlogError(f"field {path}: text in one message definition and numbers in another")
        remap = np.array([_intern(values, s) for s in c.values], np.int64)
        index[sel] = remap[c.index]
    return Strings(tuple(values) or ("",), index)


def _merge_arrays(n: int, path: str, pieces: list[tuple[np.ndarray, Column]]) -> np.ndarray:
    """One numeric column of n messages; rows of different widths are padded with NaN."""
    arrays: list[tuple[np.ndarray, np.ndarray]] = []
    for sel, c in pieces:
        if isinstance(c, Strings):
            raise QlogError(f"field {path}: numbers in one message definition and text in another")
        arrays.append((sel, c))
    shapes = {c.shape[1:] for _, c in arrays}
    if len(shapes) == 1:
        arr = np.zeros((n,) + shapes.pop(), np.result_type(*[c.dtype for _, c in arrays]))
        for sel, c in arrays:
            arr[sel] = c
    else:
        arr = np.full((n, max(c.reshape(c.shape[0], -1).shape[1] for _, c in arrays)), np.nan)
        for sel, c in arrays:
            c2 = c.reshape(c.shape[0], -1)
            arr[sel, :c2.shape[1]] = c2
    return arr


def _intern(values: list[str], s: str) -> int:
    if s not in values:
        values.append(s)
    return values.index(s)


def decode_vectorised(batch: RawBatch, typestore: Any, msgtype: str, paths: Sequence[str],
                      cdr: bool = True) -> Decoded | None:
    """Only the vectorised path of :func:`decode` (None when its plan cannot take the batch).

    Rows it could not decode are not ``valid`` and their columns hold no meaning. A path through a
    sequence of structs needs the same element count in every message; its string fields come as
    one :class:`Strings` whose ``index`` is (N, n).
    """
    ops = compile_plan(typestore, msgtype, paths) if len(batch) else None
    if ops is None:
        return None
    if cdr:
        head = _gather(batch.data, np.clip(batch.start, 0, max(batch.data.size - 2, 0)), 2)
        le = (head[:, 0] == 0) & (head[:, 1] == 1) & (batch.size >= 4)
    else:
        le = np.ones(len(batch), bool)
    idx = np.flatnonzero(le)
    try:
        cols, ok = _fast(batch, idx, ops, cdr)
    except _Unsupported:
        return None
    valid = np.zeros(len(batch), bool)
    valid[idx[ok]] = True
    full: dict[str, Column] = {}
    for p, c in cols.items():
        if isinstance(c, Strings):
            index = np.zeros((len(batch),) + c.index.shape[1:], np.int64)
            index[idx] = c.index
            full[p] = Strings(c.values, index)
        else:
            a = np.zeros((len(batch),) + c.shape[1:], c.dtype)
            a[idx] = c
            full[p] = a
    return Decoded(full, valid, int(np.count_nonzero(valid)))


def decode(batch: RawBatch, typestore: Any, msgtype: str, paths: Sequence[str], cdr: bool = True,
           fast: bool = True) -> Decoded:
    """Decode the ``paths`` (dotted field names) of every message in ``batch``.

    Parameters
    ----------
    batch : the serialized messages
    typestore : rosbags Typestore holding ``msgtype`` and its nested types
    msgtype : e.g. ``"sensor_msgs/msg/Imu"``
    paths : e.g. ``("header.stamp.sec", "angular_velocity.x")``; a path through an array or sequence
        of structs (``"esc.esc_rpm"``) gives one column per element, (N, n)
    cdr : CDR (ROS 2) when True, ROS 1 serialization when False
    fast : use the vectorised path where it applies (False = rosbags' deserializer for every message)

    Returns
    -------
    Decoded : numeric columns as float64 / int64 / bool arrays (N,) or (N, n); string columns as
        :class:`Strings`; ``valid`` marks the messages that decoded.
    """
    n = len(batch)
    paths = tuple(paths)
    everything = np.arange(n)
    parts: list[tuple[np.ndarray, dict[str, Column]]] = []
    rest = everything
    n_fast = 0
    ops = compile_plan(typestore, msgtype, paths) if fast and n else None
    if ops is not None:
        if cdr:
            head = _gather(batch.data, np.clip(batch.start, 0, max(batch.data.size - 2, 0)), 2)
            le = (head[:, 0] == 0) & (head[:, 1] == 1) & (batch.size >= 4)
        else:
            le = np.ones(n, bool)
        idx = np.flatnonzero(le)
        try:
            cols, ok = _fast(batch, idx, ops, cdr)
        except _Unsupported:
            pass
        else:
            good = idx[ok]
            if not ok.all():
                keep = np.flatnonzero(ok)
                cols = {p: (c.take(keep) if isinstance(c, Strings) else c[keep]) for p, c in cols.items()}
            parts.append((good, cols))
            rest = np.setdiff1d(everything, good, assume_unique=True) if good.size < n else good[:0]
            n_fast = int(good.size)
    valid = np.zeros(n, bool)
    if parts:
        valid[parts[0][0]] = True
    if rest.size:
        vals, ok = _generic(batch, rest, typestore, msgtype, paths, cdr)
        sel = rest[ok]
        parts.append((sel, {p: _stack(v) for p, v in vals.items()}))
        valid[sel] = True
    return Decoded(_merge(n, parts, paths), valid, n_fast)
