"""The bulk record chain of one buffer (``D``): a periodic prefix plus walker chains from anchors.

Every part of D is an exact chain from its start (the type bytes decide every
step), so the true chain can join D at any of its records and then follows it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qlog.io.sdlog.buffer import RecordBuffer

SEGMENT_BYTES = 4096
ANCHOR_BYTES = 128
ANCHOR_RECORDS = 4
PROBE_RECORDS = 64
HIT, OVER, DEAD, END = 0, 1, 2, 3
"""Walker ends: on the next anchor, past it, at an invalid record, at the buffer end."""


@dataclass(frozen=True)
class Frames:
    """Records ``i0..i1-1`` of a periodic run: record k is at ``start + (k // per) * frame + offs[k % per]``."""

    start: int
    frame: int
    offs: np.ndarray
    types: np.ndarray
    i0: int
    i1: int

    def __len__(self) -> int:
        return self.i1 - self.i0

    def positions(self) -> np.ndarray:
        k = np.arange(self.i0, self.i1)
        return self.start + (k // self.offs.size) * self.frame + self.offs[k % self.offs.size]

    def last(self) -> int:
        """Offset of the last record."""
        k = self.i1 - 1
        return int(self.start + (k // self.offs.size) * self.frame + self.offs[k % self.offs.size])


class ChainIndex:
    """Offsets of D's records: ``n_prefix`` periodic ones (by arithmetic), then ``rest`` (an array)."""

    def __init__(self, start: int, frame: int, offs: np.ndarray, types: np.ndarray, n_prefix: int,
                 rest: np.ndarray) -> None:
        self.start, self.frame, self.offs, self.types = start, frame, offs, types
        self.P, self.rest = n_prefix, rest
        self.size = n_prefix + rest.size

    def pos(self, k: np.ndarray | int) -> np.ndarray:
        k = np.asarray(k, dtype=np.int64)
        if not self.P:
            return self.rest[k]
        per = self.offs.size
        pre = self.start + (k // per) * self.frame + self.offs[k % per]
        return np.where(k < self.P, pre, self.rest[np.clip(k - self.P, 0, max(self.rest.size - 1, 0))]
                        if self.rest.size else pre)

    def find(self, x: np.ndarray | int) -> np.ndarray:
        """Like ``np.searchsorted(D, x)``."""
        x = np.asarray(x, dtype=np.int64)
        c = np.zeros(x.shape, dtype=np.int64)
        if self.P:
            rel = x - self.start
            f = np.maximum(rel // self.frame, 0)
            within = np.searchsorted(self.offs, rel - f * self.frame)
            c = np.minimum(np.where(rel < 0, 0, f * self.offs.size + within), self.P)
        return np.where(c < self.P, c, self.P + np.searchsorted(self.rest, x))

    def contains(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which offsets ``x`` are D records, and their D indices."""
        k = self.find(x)
        inside = k < self.size
        hit = inside & (self.pos(np.minimum(k, self.size - 1)) == x) if self.size else inside
        return hit, k

    def pieces(self, i: int, j: int) -> list[Frames | np.ndarray]:
        """D records i..j-1: Frames for the periodic part, an offset array for the rest."""
        out: list[Frames | np.ndarray] = []
        if i < min(j, self.P):
            out.append(Frames(self.start, self.frame, self.offs, self.types, i, min(j, self.P)))
        if j > max(i, self.P):
            out.append(self.rest[max(i, self.P) - self.P:j - self.P])
        return out

    def slice(self, i: int, j: int) -> np.ndarray:
        return self.pos(np.arange(i, j)) if j > i else np.zeros(0, dtype=np.int64)


class Chain:
    """D for one buffer from a known record boundary ``cursor``.

    Attributes
    ----------
    idx : ChainIndex of D's records
    Ti, Tt : D indices and stamps of D's timed records
    status, fin : per walker, how and where its chain ended
    RE, REw, RS : per run of linked walkers, its end and start (D indices) and last walker
    F : D indices of timed records that are rejected when reached along D
    """

    def __init__(self, rb: RecordBuffer, cursor: int) -> None:
        self.rb = rb
        ppos_n, start, frame, offs, types, pti, ptt, x = self._periodic(cursor)
        starts = np.concatenate([[x], self._anchors(x)]).astype(np.int64)
        dpos, timed, t, lens, status, fin = self._walk(starts, np.append(starts[1:], rb.n))
        wti = np.flatnonzero(timed)
        self.Ti = np.concatenate([pti, wti + ppos_n])
        self.Tt = np.concatenate([ptt, t[wti]])
        if ppos_n:
            lens, status, fin = np.append(ppos_n, lens), np.append(HIT, status), np.append(x, fin)
        self.idx = ChainIndex(start, frame, offs, types, ppos_n, dpos)
        self.len0 = int(lens[0])
        self.status, self.fin = status, fin
        ends = np.flatnonzero(status != HIT)
        self.RE, self.REw = np.cumsum(lens)[ends], ends
        self.RS = np.concatenate([[0], self.RE[:-1]])
        self.F = self._failures()

    def _periodic(self, cursor: int) -> tuple:
        """The chain from ``cursor`` while it repeats the type pattern of its first records.

        Checked in bulk on strided views (types, plausible stamps): no
        per-record work for a regular log. Returns the record count, the
        pattern, the D indices and stamps of its timed records, and the offset
        where the pattern stops (a chain boundary the walkers continue from).
        """
        rb, empty = self.rb, np.zeros(0, dtype=np.int64)
        types, sizes, p = [], [], cursor
        for _ in range(PROBE_RECORDS):  # bounded: only learns the pattern
            sz = int(rb.size_lut[rb.b[p]]) if p < rb.n else 0
            if sz == 0 or p + sz > rb.n:
                break
            types.append(int(rb.b[p]))
            sizes.append(sz)
            p += sz
        T = np.array(types, dtype=np.int64)
        per = next((k for k in range(1, T.size // 4 + 1) if np.array_equal(T[k:], T[:-k])), 0)
        if not per:
            return 0, cursor, 1, empty, empty, empty, empty, cursor
        ty, sz_per = T[:per], np.array(sizes[:per], dtype=np.int64)
        offs, frame = np.cumsum(sz_per) - sz_per, int(sz_per.sum())
        nf = (rb.n - cursor) // frame
        first_bad = np.full(per, nf, dtype=np.int64)
        stamps = []
        for j in range(per):
            ok = rb.b[cursor + offs[j]:cursor + offs[j] + nf * frame:frame] == ty[j]
            if rb.timed_lut[ty[j]]:
                off, dt = rb.lay.time_fields[int(ty[j])]
                tv = np.ndarray((nf,), dtype=dt, buffer=rb.b, offset=int(cursor + offs[j] + off),
                                strides=(frame,)).astype(np.int64)
                ok &= (tv >= 0) & (tv <= rb.tmax)
                stamps.append((j, tv))
            if not ok.all():
                first_bad[j] = int(np.argmin(ok))
        f = int(first_bad.min())
        m = f * per + (int(np.argmax(first_bad == f)) if f < nf else 0)
        rows = min(f + 1, nf)
        js = np.array([j for j, _ in stamps], dtype=np.int64)
        ti = (np.arange(rows, dtype=np.int64)[:, None] * per + js).ravel()
        tt = np.stack([tv[:rows] for _, tv in stamps], axis=1).ravel() if stamps else empty
        keep = ti < m
        end = cursor + (m // per) * frame + int(offs[m % per])
        return m, cursor, frame, offs, ty, ti[keep], tt[keep], end

    def _anchors(self, lo: int) -> np.ndarray:
        """One anchor per segment after ``lo``: its first timed record starting a consistent run."""
        rb = self.rb
        hi = rb.n - (rb.run + rb.look + ANCHOR_RECORDS + 2) * rb.lay.max_size - ANCHOR_BYTES
        seg = np.arange(lo + SEGMENT_BYTES, hi, SEGMENT_BYTES, dtype=np.int64)
        if not seg.size:
            return seg
        w, j = np.nonzero(rb.timed_lut[rb.b[seg[:, None] + np.arange(ANCHOR_BYTES)]])
        cand = seg[w] + j
        sz, _, t, ok, _ = rb.rec(cand)
        cand, w, t, sz = cand[ok], w[ok], t[ok], sz[ok]
        good = rb.run_ok(cand, t, sz, ANCHOR_RECORDS, ANCHOR_RECORDS - 1, strict=True)
        cand, w = cand[good], w[good]
        return cand[np.unique(w, return_index=True)[1]]

    def _walk(self, starts: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, ...]:
        """Follow every anchor's chain, all in lockstep, until it reaches or passes its target.

        Returns positions, timed flags, stamps (walker after walker), and per
        walker its record count, status (HIT, OVER, DEAD, END) and final offset.
        """
        rb = self.rb
        pos = starts.astype(np.int64)
        rows = [pos]
        k = 0
        while True:
            sz = np.take(rb.size_lut, rb.b[pos])
            pos = pos + sz
            rows.append(pos)
            k += 1
            if k % 16 == 0 and not np.any((pos < targets) & (sz > 0)):
                break
        P = np.stack(rows, axis=1)
        del rows
        cur, nxt = P[:, :-1], P[:, 1:]
        valid = (nxt > cur) & (cur < targets[:, None]) & (nxt <= rb.n)
        lens = np.count_nonzero(valid, axis=1)
        fin = P[np.arange(P.shape[0]), lens]
        dpos = cur[valid]
        del P, cur, nxt, valid
        status = np.where(fin >= targets, np.where(fin == targets, HIT, OVER), DEAD)
        status[-1] = END if fin[-1] >= rb.n else status[-1]
        und = np.flatnonzero(status == DEAD)
        if und.size:
            status[und[rb.rec(fin[und])[4]]] = END
        offs = np.concatenate([[0], np.cumsum(lens)])
        _, timed, t, ok, _ = rb.rec(dpos)
        bad = np.flatnonzero(~ok)
        if bad.size:  # implausible stamps were not checked while walking
            wid = np.repeat(np.arange(lens.size), lens)
            first = bad[np.unique(wid[bad], return_index=True)[1]]
            wf = wid[first]
            lens[wf] = first - offs[wf]
            fin[wf] = dpos[first]
            status[wf] = DEAD
            keep = np.arange(dpos.size) - offs[wid] < lens[wid]
            dpos, timed, t = dpos[keep], timed[keep], t[keep]
        return dpos, timed, t, lens, status, fin

    def run_end(self, k: np.ndarray | int) -> np.ndarray:
        """Index into RE/RS/REw of the run containing D index k."""
        return np.searchsorted(self.RE, k, side="right")

    def ok_at(self, ks: np.ndarray, prev_t: np.ndarray, has_prev: np.ndarray) -> np.ndarray:
        """Exact acceptance of the timed D records ``ks`` given the stamps accepted before them."""
        rb = self.rb
        si = np.searchsorted(self.Ti, ks)
        t = self.Tt[si]
        ok = ~has_prev | rb.consistent(prev_t, t)
        if rb.t_first is not None:
            ok &= t >= rb.t_first
        last = np.minimum(ks + rb.look, self.RE[self.run_end(ks)] - 1)
        la = si[:, None] + np.arange(1, rb.look + 1)
        lac = np.minimum(la, self.Ti.size - 1)
        tm = (la < self.Ti.size) & (self.Ti[lac] <= last[:, None])
        agree, disagree, agree_ref = rb.lookahead_counts(t, self.Tt[lac], tm, prev_t)
        return ok & rb.believed(t, agree, disagree, agree_ref, prev_t, has_prev)

    def _failures(self) -> np.ndarray:
        """D indices of the timed records rejected when reached along D (sorted).

        Only records near an exception (a stamp that is not a small forward
        step, a run start) can be rejected, so only they are checked exactly.
        """
        Ti, Tt, rb = self.Ti, self.Tt, self.rb
        if not Ti.size:
            return Ti
        dt = np.diff(Tt)
        exc = [np.zeros(1, dtype=np.int64), np.flatnonzero((dt < 0) | (dt > rb.small)) + 1,
               np.searchsorted(Ti, self.RS)]
        if rb.t_first is not None:
            exc.append(np.flatnonzero(Tt < rb.t_first))
        ex = np.unique(np.concatenate(exc))
        ex = ex[ex < Ti.size]
        lo = np.searchsorted(Ti, Ti[ex] - rb.look)
        cand = lo[:, None] + np.arange(rb.look + 1)
        si = np.unique(cand[cand <= ex[:, None]])
        ks = Ti[si]
        prev = np.maximum(si - 1, 0)
        has_prev = (si > 0) & (Ti[prev] >= self.RS[self.run_end(ks)])
        return ks[~self.ok_at(ks, Tt[prev], has_prev)]
