"""Decoding of the records a scan accepted, chunk by chunk, into output columns per record field.

Mapped fields are scaled to float64 as they are decoded, into one array per
field sized from the records per byte seen so far, so the output is written
once and no raw copy of the file's values is kept.
"""

from __future__ import annotations

import numpy as np

from .sdlog_chain import Frames
from .sdlog_layout import Layout, RecordSpec
from .sdlog_scan import ChunkResult


class Column:
    """Append-only rows (of ``shape``) of one field, converted to ``dtype`` (times ``scale``) on append.

    A block is sized from the caller's expected total, so one block usually
    holds every row and :meth:`concat` returns it without a copy. With
    ``limits`` (the raw integer type's min and max), ``hits`` counts per
    component the raw values at either limit (saturated samples).
    """

    def __init__(self, dtype: np.dtype, shape: tuple[int, ...], scale: float | None = None,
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
            cols = {}
            for fm in r.mapping:
                fdt = dt.fields[fm.record_field][0]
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
        for r in self._children():
            order = np.searchsorted(sel[r.time_from], sel[r.name]) - 1
            parent_of[r.name] = order
        return sources, {"stamps": stamps, "parent_of": parent_of}

    def _frames(self, buf: np.ndarray, fr: Frames) -> tuple[dict, dict]:
        """Records of a periodic run: every field of every pattern column is one strided view."""
        per = fr.offs.size
        rng = {j: (-((j - fr.i0) // per), max(-((j - fr.i1) // per), -((j - fr.i0) // per))) for j in range(per)}
        sources, stamps, parent_of = {}, {}, {}
        cols_of = {r.name: [j for j in range(per) if fr.types[j] == r.type_id] for r in self.specs}
        index_of, order_of = {}, {}  # record indices in the piece per type, and the order merging its columns
        for name, cols in cols_of.items():
            if len(cols) == 1:
                index_of[name], order_of[name] = rng[cols[0]][0] * per + cols[0], None
            else:
                index_of[name] = np.concatenate([np.arange(*rng[j]) * per + j for j in cols] or
                                                [np.zeros(0, dtype=np.int64)])
                order_of[name] = np.argsort(index_of[name], kind="stable") if cols else None
        for r in self.specs:
            self.counts[r.name] += sum(rng[j][1] - rng[j][0] for j in cols_of[r.name])
            if r.name not in self.kept:
                continue
            dt = self.layout.dtypes[r.type_id]
            sources[r.name] = {}
            for f in self._fields(r):
                fdt, off = dt.fields[f][:2]
                views = [np.ndarray((rng[j][1] - rng[j][0],) + fdt.shape, dtype=fdt.base, buffer=buf,
                                    offset=fr.start + rng[j][0] * fr.frame + int(fr.offs[j]) + off,
                                    strides=(fr.frame,) + _inner_strides(fdt)) for j in cols_of[r.name]]
                if f == r.time_field:
                    views = [v.astype(np.int64) for v in views]
                merged = _ordered(views, order_of[r.name]) if views else np.zeros((0,) + fdt.shape, fdt.base)
                sources[r.name][f] = merged
                if f == r.time_field:
                    stamps[r.name] = merged
        for r in self._children():
            # the parent of pattern column j is the last parent column before j (in this frame or the last)
            pcols = cols_of[r.time_from]
            orders = []
            for j in cols_of[r.name]:
                earlier = [c for c in pcols if c < j]
                jp, shift = (earlier[-1], 0) if earlier else ((pcols[-1], -1) if pcols else (None, 0))
                f = np.arange(*rng[j]) + shift
                if jp is None:
                    orders.append(np.full(f.size, -1, dtype=np.int64))
                    continue
                ordinal = _ordinal(index_of[r.time_from], f * per + jp, order_of[r.time_from], per)
                orders.append(np.where(f * per + jp >= fr.i0, ordinal, -1))
            parent_of[r.name] = _ordered(orders, order_of[r.name]) if orders else np.zeros(0, dtype=np.int64)
        return sources, {"stamps": stamps, "parent_of": parent_of}

    def _add(self, sources: dict, links: dict) -> None:
        """Append one piece's fields; give children their parents' stamps (or the carried one)."""
        stamps, parent_of = links["stamps"], links["parent_of"]
        for r in self._children():
            order, src = parent_of[r.name], sources[r.name]
            par = stamps[r.time_from]
            t = par[np.maximum(order, 0)] if par.size else np.zeros(order.size, dtype=np.int64)
            missing = np.flatnonzero(order < 0)
            if missing.size:
                carried = self.carried[r.time_from]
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
        return {fm.record_field for fm in r.mapping} | ({r.time_field} - {None})

    def _children(self) -> list[RecordSpec]:
        return [r for r in self.specs if r.time_from and r.stream]

    def take(self, name: str, field: str) -> np.ndarray:
        """One column as an array, released from the decoder: stamps (int64) or scaled values (float64).

        Its saturation counts, if it has them, stay in ``saturation[name][field]``.
        """
        col = self.cols[name].pop(field)
        if col.hits is not None:
            self.saturation[name][field] = col.hits
        return col.concat()


def _ordinal(index: np.ndarray | int, want: np.ndarray, order: np.ndarray | None, per: int) -> np.ndarray:
    """Position in chain order, among the piece's records of one type, of the records ``want``.

    ``index`` is the first record's index if the type has one pattern column
    (``order`` None), else every record's index.
    """
    if order is None:
        return (want - index) // per
    return np.searchsorted(index[order], want)


def _ordered(parts: list[np.ndarray], order: np.ndarray | None) -> np.ndarray:
    return parts[0] if order is None else np.concatenate(parts)[order]


def _inner_strides(fdt: np.dtype) -> tuple[int, ...]:
    """Byte strides of a subarray field (e.g. i16[3] -> (2,)) inside one record."""
    if not fdt.shape:
        return ()
    return tuple(int(x) for x in np.empty(fdt.shape, dtype=fdt.base).strides)
