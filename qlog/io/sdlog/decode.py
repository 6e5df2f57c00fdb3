"""Decoding of the records a scan accepted, chunk by chunk, into output columns per record field.

Mapped fields are scaled to float64 as they are decoded, into one array per
field sized from the records per byte seen so far, so the output is written
once and no raw copy of the file's values is kept.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import DTypeLike

from qlog.io.sdlog.chain import Frames
from qlog.io.sdlog.layout import Layout, RecordSpec, field_dtype
from qlog.io.sdlog.scan import ChunkResult


class Column:
    """Append-only rows (of ``shape``) of one field, converted to ``dtype`` (times ``scale``) on append.

    A block is sized from the caller's expected total, so one block usually
    holds every row and :meth:`concat` returns it without a copy. With
    ``limits`` (the raw integer type's min and max), ``hits`` counts per
    component the raw values at either limit (saturated samples).
    """

    def __init__(self, dtype: DTypeLike, shape: tuple[int, ...], scale: float | None = None,
                 limits: tuple[int, int] | None = None) -> None:
        self.dtype, self.shape, self.scale, self.limits = np.dtype(dtype), shape, scale, limits
        self.hits = np.zeros(shape, dtype=np.int64) if limits else None
        self.blocks: list[np.ndarray] = []
        self.fill = 0
        self.size = 0

    def append(self, values: np.ndarray, expected: int) -> None:
        done, k = 0, len(values)
        while done < k:
            if not self.blocks or self.fill == self.blocks[-1].shape[0]:
                rows = max(expected - self.size - done, k - done, 1024)
                self.blocks.append(np.empty((rows,) + self.shape, dtype=self.dtype))
                self.fill = 0
            take = min(k - done, self.blocks[-1].shape[0] - self.fill)
            dst = self.blocks[-1][self.fill:self.fill + take]
            np.copyto(dst, values[done:done + take], casting="unsafe")
            if self.limits and take and (dst.min() <= self.limits[0] or dst.max() >= self.limits[1]):
                self.hits += np.count_nonzero((dst == self.limits[0]) | (dst == self.limits[1]), axis=0)
            if self.scale is not None:  # in place: faster than multiplying from a strided source
                np.multiply(dst, self.scale, out=dst)
            self.fill += take
            done += take
        self.size += k

    def concat(self) -> np.ndarray:
        """All rows as one array (a view of the single block, if there is one)."""
        if len(self.blocks) == 1:
            return self.blocks.pop()[:self.fill]
        out = np.empty((self.size,) + self.shape, dtype=self.dtype)
        a = 0
        while self.blocks:
            b = self.blocks.pop(0)
            b = b[:self.fill] if not self.blocks else b
            out[a:a + len(b)] = b
            a += len(b)
        return out


class Decoded:
    """Output columns of the accepted records of a file, and what decoding them found.

    Parameters
    ----------
    layout : the file's compiled layout
    file_bytes : the file size (to size the columns)
    scales : scale by key (``gyro_scale``, ...) of the mapped fields that have one
    """

    def __init__(self, layout: Layout, file_bytes: int, scales: dict[str, float]) -> None:
        self.layout = layout
        self.file_bytes = file_bytes
        self.specs = layout.schema.records
        parents = {r.time_from for r in self.specs if r.time_from and r.stream}
        self.kept = {r.name for r in self.specs if r.stream or r.name in parents}
        self.cols: dict[str, dict[str, Column]] = {}
        self.saturation: dict[str, dict[str, np.ndarray]] = {}
        for r in self.specs:
            if r.name not in self.kept:
                continue
            dt = layout.dtypes[r.type_id]
            cols: dict[str, Column] = {}
            for fm in r.mapping:
                fdt = field_dtype(dt, fm.record_field)[0]
                lim = np.iinfo(fdt.base) if fm.saturation and fdt.base.kind in "iu" else None
                cols[fm.record_field] = Column(np.float64, fdt.shape, scales[fm.scale] if fm.scale else None,
                                               (int(lim.min), int(lim.max)) if lim else None)
            if r.time_field:
                cols[r.time_field] = Column(np.int64, ())
            if r.time_from:
                cols["#t"] = Column(np.int64, ())
            self.cols[r.name] = cols
            self.saturation[r.name] = {}
        self.counts = {r.name: 0 for r in self.specs}
        self.orphans = {r.name: 0 for r in self.specs}
        self.carried: dict[str, int | None] = {p: None for p in parents}
        self.records_read = 0
        self.done_bytes = 0
        self.lost: list[tuple[int, int, str]] = []
        self.tail = 0
        self.notes: list[str] = []
        self.sha256 = ""
        self.t_first: int | None = None

    def add_chunk(self, buf: np.ndarray, res: ChunkResult, done_bytes: int) -> None:
        """Decode the records ``res`` accepted in ``buf``, piece by piece.

        ``done_bytes``: how far into the file this chunk's scan got (sizes the columns).
        """
        self.lost += [x for x in res.lost if x[1] > x[0]]
        self.tail = res.tail
        self.done_bytes = max(done_bytes, 1)
        for piece, starts_run in zip(res.pieces, res.starts_run):
            if starts_run:
                self.carried = dict.fromkeys(self.carried)
            if isinstance(piece, Frames):
                self._add(*self._frames(buf, piece))
            else:
                self._add(*self._offsets(buf, piece))
            self.records_read += len(piece)

    def _offsets(self, buf: np.ndarray, pos: np.ndarray) -> tuple[dict, dict]:
        """Records at arbitrary offsets: gathered as raw rows, then viewed through their dtype."""
        types = buf[pos]
        sources, stamps, parent_of = {}, {}, {}
        sel = {r.name: np.flatnonzero(types == r.type_id) for r in self.specs}
        for r in self.specs:
            self.counts[r.name] += sel[r.name].size
            if r.name not in self.kept:
                continue
            dt = self.layout.dtypes[r.type_id]
            rows = np.ndarray((buf.size - dt.itemsize + 1,), dtype=f"V{dt.itemsize}", buffer=buf, strides=(1,))
            recs = rows[pos[sel[r.name]]].view(dt)
            sources[r.name] = {f: recs[f] for f in self._fields(r) if f != r.time_field}
            if r.time_field:
                stamps[r.name] = sources[r.name][r.time_field] = recs[r.time_field].astype(np.int64)
        for r, parent in self._children():
            order = np.searchsorted(sel[parent], sel[r.name]) - 1
            parent_of[r.name] = order
        return sources, {"stamps": stamps, "parent_of": parent_of}

    def _frames(self, buf: np.ndarray, fr: Frames) -> tuple[dict, dict]:
        """Records of a periodic run: every field of every pattern column is one strided view.

        A type filling m columns of the pattern has its records in chain order
        at positions (frame - F0) * m + (q - q0) for column q (F0, q0: its
        first record), so the columns are interleaved with strided writes.
        """
        per = fr.offs.size
        sources: dict[str, dict[str, np.ndarray]] = {}
        stamps: dict[str, np.ndarray] = {}
        parent_of: dict[str, np.ndarray] = {}
        place: dict[str, _Placement] = {}
        for r in self.specs:
            place[r.name] = _Placement([j for j in range(per) if fr.types[j] == r.type_id], fr.i0, fr.i1, per)
            self.counts[r.name] += place[r.name].total
            if r.name not in self.kept:
                continue
            pl, dt = place[r.name], self.layout.dtypes[r.type_id]
            sources[r.name] = {}
            for f in self._fields(r):
                fdt, off = field_dtype(dt, f)
                views = [np.ndarray((f1 - f0,) + fdt.shape, dtype=fdt.base, buffer=buf,
                                    offset=fr.start + f0 * fr.frame + int(fr.offs[j]) + off,
                                    strides=(fr.frame,) + _inner_strides(fdt)) for j, (f0, f1) in pl.ranges.items()]
                if f == r.time_field:
                    views = [v.astype(np.int64) for v in views]
                sources[r.name][f] = pl.merge(views, fdt)
                if f == r.time_field:
                    stamps[r.name] = sources[r.name][f]
        for r, parent in self._children():
            pp, pcols = place[parent], list(place[parent].ranges)
            orders = []
            for j, (f0, f1) in place[r.name].ranges.items():
                # its parent: the last parent column before j, in this frame or in the one before
                earlier = [c for c in pcols if c < j]
                jp, shift = (earlier[-1], 0) if earlier else ((pcols[-1], -1) if pcols else (None, 0))
                pf = np.arange(f0, f1) + shift
                orders.append(np.full(f1 - f0, -1, dtype=np.int64) if jp is None else
                              np.where(pf * per + jp >= fr.i0, pp.position(pf, jp), -1))
            parent_of[r.name] = place[r.name].merge(orders, np.dtype(np.int64))
        return sources, {"stamps": stamps, "parent_of": parent_of}

    def _add(self, sources: dict, links: dict) -> None:
        """Append one piece's fields; give children their parents' stamps (or the carried one)."""
        stamps, parent_of = links["stamps"], links["parent_of"]
        for r, parent in self._children():
            order, src = parent_of[r.name], sources[r.name]
            par = stamps[parent]
            t = par[np.maximum(order, 0)] if par.size else np.zeros(order.size, dtype=np.int64)
            missing = np.flatnonzero(order < 0)
            if missing.size:
                carried = self.carried[parent]
                if carried is not None:
                    t = t.copy()
                    t[missing] = carried
                else:
                    ok = order >= 0
                    self.orphans[r.name] += missing.size
                    t = t[ok]
                    src = {f: v[ok] for f, v in src.items()}
            src["#t"] = t
            sources[r.name] = src
        for r in self.specs:
            if r.name not in sources:
                continue
            src = sources[r.name]
            expected = int(self.counts[r.name] * self.file_bytes / self.done_bytes * 1.02) + 1024
            for f, v in src.items():
                if f in self.cols[r.name]:
                    self.cols[r.name][f].append(v, expected)
        for p in self.carried:
            if stamps[p].size:
                self.carried[p] = int(stamps[p][-1])

    def _fields(self, r: RecordSpec) -> set[str]:
        return {fm.record_field for fm in r.mapping} | ({r.time_field} if r.time_field is not None else set())

    def _children(self) -> list[tuple[RecordSpec, str]]:
        """The mapped records that take their time from a parent record: (record, parent name)."""
        return [(r, r.time_from) for r in self.specs if r.time_from and r.stream]

    def take(self, name: str, field: str) -> np.ndarray:
        """One column as an array, released from the decoder: stamps (int64) or scaled values (float64).

        Its saturation counts, if it has them, stay in ``saturation[name][field]``.
        """
        col = self.cols[name].pop(field)
        if col.hits is not None:
            self.saturation[name][field] = col.hits
        return col.concat()


class _Placement:
    """Where the records of one type, spread over pattern columns ``cols``, go in chain order.

    Records ``i0..i1-1`` of the periodic run; record k is column ``k % per`` of frame ``k // per``.
    """

    def __init__(self, cols: list[int], i0: int, i1: int, per: int) -> None:
        self.ranges = {j: (-((j - i0) // per), max(-((j - i1) // per), -((j - i0) // per))) for j in cols}
        self.m = len(cols)
        self.total = sum(f1 - f0 for f0, f1 in self.ranges.values())
        self.q = {j: q for q, j in enumerate(cols)}
        first = min(((f0 * per + j, f0, j) for j, (f0, f1) in self.ranges.items() if f1 > f0), default=None)
        self.f_first, self.q_first = (first[1], self.q[first[2]]) if first else (0, 0)

    def position(self, frame: np.ndarray, j: int) -> np.ndarray:
        """Chain-order position, among this type's records, of column j of ``frame``."""
        return (frame - self.f_first) * self.m + (self.q[j] - self.q_first)

    def merge(self, parts: list[np.ndarray], dtype: np.dtype) -> np.ndarray:
        """Per-column arrays (in ``cols`` order) interleaved into chain order."""
        if self.m == 1:
            return parts[0]
        shape = parts[0].shape[1:] if parts else dtype.shape
        out = np.empty((self.total,) + shape, dtype=parts[0].dtype if parts else dtype.base)
        for (j, (f0, _)), part in zip(self.ranges.items(), parts):
            if len(part):
                start = int(self.position(np.array(f0), j))
                out[start:start + self.m * (len(part) - 1) + 1:self.m] = part
        return out


def _inner_strides(fdt: np.dtype) -> tuple[int, ...]:
    """Byte strides of a subarray field (e.g. i16[3] -> (2,)) inside one record."""
    if not fdt.shape:
        return ()
    return tuple(int(x) for x in np.empty(fdt.shape, dtype=fdt.base).strides)
