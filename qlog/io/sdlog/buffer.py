"""Record primitives on one buffer of SD-log bytes: validity, time consistency, resync, chain following.

All functions take arrays of byte offsets and work on every offset at once.
"""

from __future__ import annotations

import numpy as np

from qlog.io.sdlog.layout import Layout

FOLLOW_BYTES = 8192


def padding(layout: Layout) -> int:
    """Bytes a buffer needs after its data for unchecked reads."""
    return layout.max_size + 16


class RecordBuffer:
    """``buf[:n]`` read as records of ``layout``; ``final`` if the buffer ends at end of file.

    ``buf`` needs :func:`padding` spare bytes after ``n`` (overwritten with a
    byte that is no record type). ``t_first`` is the first accepted stamp of
    the file, once known; no later record may be stamped before it.
    """

    def __init__(self, buf: np.ndarray, n: int, layout: Layout, final: bool, t_first: int | None) -> None:
        if buf.dtype != np.uint8 or buf.size < n + padding(layout):
            raise ValueError("buffer must be uint8 with padding(layout) spare bytes")
        buf[n:n + padding(layout)] = layout.pad_byte
        self.b, self.n, self.lay, self.final, self.t_first = buf, n, layout, final, t_first
        c = layout.checks
        self.size_lut, self.timed_lut = layout.size_lut, layout.timed_lut
        self.tmax, self.jump, self.back = c.time_max, c.max_jump, c.max_backstep
        self.small = min(c.max_jump // c.lookahead_records, c.max_unconfirmed_step)
        """A forward step this small never needs confirming: records after such steps pass in bulk."""
        self.unconfirmed = c.max_unconfirmed_step
        self.run, self.look = c.run_records, c.lookahead_records
        self.tviews = [(tid, np.ndarray((buf.size - off - dt.itemsize + 1,), dtype=dt, buffer=buf,
                                        offset=off, strides=(1,)))
                       for tid, (off, dt) in layout.time_fields.items()]

    def rec(self, pos: np.ndarray) -> tuple[np.ndarray, ...]:
        """Size, timed flag, stamp (-1 if none), structural validity and overrun of records at ``pos``.

        Valid: known type, fits before ``n``, stamp (if any) in [0, plausible_max].
        Overrun: known type that does not fit (a truncated record at a buffer end).
        """
        p = np.minimum(pos, self.n)
        ty = self.b[p]
        sz = np.take(self.size_lut, ty)
        timed = np.take(self.timed_lut, ty)
        t = np.full(p.shape, -1, dtype=np.int64)
        for tid, view in self.tviews:
            m = timed if len(self.tviews) == 1 else ty == tid
            if m.any():
                t[m] = view[p[m]].astype(np.int64)  # u64 beyond int64 wraps negative: implausible
        fits = p + sz <= self.n
        ok = (sz > 0) & fits & (~timed | ((t >= 0) & (t <= self.tmax)))
        return sz, timed, t, ok, (sz > 0) & ~fits

    def stamp(self, p: int) -> int:
        return int(self.rec(np.array([p]))[2][0])

    def consistent(self, ref: np.ndarray | int, t: np.ndarray) -> np.ndarray:
        """Whether stamp ``t`` may follow stamp ``ref`` (-max_backstep <= t - ref <= max_jump)."""
        d = t - ref
        return (d >= -self.back) & (d <= self.jump)

    def time_ok(self, t: np.ndarray, ref: int | None, after_loss: bool = False) -> np.ndarray:
        """Stamps possible after ``ref``: consistent with it (after a loss, only not earlier than
        max_backstep before it: the lost bytes may have held any time) and not before ``t_first``."""
        if ref is None:
            ok = np.ones(t.shape, dtype=bool)
        else:
            ok = t - ref >= -self.back if after_loss else self.consistent(ref, t)
        if self.t_first is not None:
            ok &= t >= self.t_first
        return ok

    def run_ok(self, cand: np.ndarray, t0: np.ndarray, sz0: np.ndarray, n_run: int, n_look: int,
               strict: bool, ref: int | None = None) -> np.ndarray:
        """Whether each valid timed record at ``cand`` starts ``n_run`` valid records and is believed
        (:meth:`believed`, after ``ref``; ``strict``: no later stamp contradicts it).

        A run that ends cleanly at end of file also counts.
        """
        p = cand + sz0
        alive = np.ones(cand.shape, dtype=bool)
        eof = np.zeros(cand.shape, dtype=bool)
        count = np.ones(cand.shape, dtype=np.int64)
        agree, disagree, agree_ref = (np.zeros(cand.shape, dtype=np.int64) for _ in range(3))
        for j in range(1, max(n_run - 1, n_look) + 1):
            sz, timed, t, ok, over = self.rec(p)
            if self.final:
                eof |= alive & ((p >= self.n) | over)
            alive &= ok
            count += alive
            if j <= n_look:
                tm = alive & timed
                c = tm & self.consistent(t0, t)
                agree += c
                disagree += tm & ~c
                if ref is not None:
                    agree_ref += tm & self.consistent(ref, t)
            p = np.where(alive, p + sz, p)
        structural = (count >= n_run) | eof
        if strict:
            return structural & (disagree == 0)
        return structural & self.believed(t0, agree, disagree, agree_ref, ref)

    def believed(self, t: np.ndarray, agree: np.ndarray, disagree: np.ndarray, agree_ref: np.ndarray,
                 ref: np.ndarray | int | None, has_ref: np.ndarray | bool = True) -> np.ndarray:
        """Whether the later records back stamp ``t`` (counts over the timed records of its lookahead).

        Not contradicted (fewer than two, or no more than agree, disagree); and,
        after a reference: at least as many agree with ``t`` as with the
        reference, and if none agrees, ``t`` is a small step after it.
        """
        ok = (disagree <= 1) | (disagree <= agree)
        if ref is None:
            return ok
        no_ref = ~np.asarray(has_ref)
        return ok & (no_ref | (agree >= agree_ref)) & ((agree > 0) | no_ref | (t - ref <= self.unconfirmed))

    def lookahead_counts(self, t: np.ndarray, la_t: np.ndarray, la_timed: np.ndarray,
                         ref: np.ndarray) -> tuple[np.ndarray, ...]:
        """agree, disagree (with ``t``) and agree_ref (with ``ref``) over lookahead rows (k, look)."""
        c = la_timed & self.consistent(t[:, None], la_t)
        return (np.count_nonzero(c, axis=1), np.count_nonzero(la_timed & ~c, axis=1),
                np.count_nonzero(la_timed & self.consistent(ref[:, None], la_t), axis=1))

    def resync(self, s: int, stop: int, ref: int | None) -> int | None:
        """The smallest offset in [s, stop) where the chain may restart, or None.

        That is a valid timed record, possible after ``ref`` and ``t_first``
        (:meth:`time_ok` after a loss), starting ``run_records`` valid records,
        and believed.
        """
        w0, width = s, 512
        while w0 < stop:
            w1 = min(w0 + width, stop)
            cand = w0 + np.flatnonzero(self.timed_lut[self.b[w0:w1]])
            if cand.size:
                sz, _, t, ok, _ = self.rec(cand)
                ok &= self.time_ok(t, ref, after_loss=True)
                if ok.any():
                    cand, t, sz = cand[ok], t[ok], sz[ok]
                    good = self.run_ok(cand, t, sz, self.run, self.look, strict=False, ref=ref)
                    if good.any():
                        return int(cand[np.argmax(good)])
            w0, width = w1, min(width * 4, 1 << 20)
        return None

    def follow(self, q: int, find) -> tuple[np.ndarray, tuple[str, int]]:
        """Records of the chain from boundary ``q`` until it joins a known chain.

        ``find(offsets) -> (joined, index)`` says which offsets are records of
        the known chain. Returns the records before the join and how the chain
        goes on: ``("D", index)``, ``("dead", offset)`` at an invalid record, or
        ``("end", offset)`` at a record running past the buffer end.
        Within a window, the chain is the orbit of q under the successor table,
        found by pointer doubling.
        """
        out: list[np.ndarray] = []
        start = q
        while True:
            W = min(start + FOLLOW_BYTES, self.n) - start
            if W <= 0:
                return _cat(out), ("end", start)
            rel = np.arange(W)
            sz, _, _, ok, over = self.rec(start + rel)
            succ = np.append(np.where(ok, np.minimum(rel + sz, W), rel), W)
            orbit = np.zeros(1, dtype=np.int64)
            for _ in range(int(np.log2(W / self.lay.min_size + 2)) + 2):
                orbit = np.union1d(orbit, succ[orbit])
                succ = succ[succ]
            orbit = orbit[orbit < W]
            valid = ok[orbit]
            recs = start + orbit[valid]
            joined, index = find(recs)
            if joined.any():
                j = int(np.argmax(joined))
                out.append(recs[:j])
                return _cat(out), ("D", int(index[j]))
            out.append(recs)
            if not valid.all():
                d = int(orbit[~valid][0])
                return _cat(out), ("end" if over[d] else "dead", start + d)
            start = int(recs[-1] + sz[orbit[-1]])

    def first_rejected(self, E: np.ndarray, ext: np.ndarray, ref: int | None,
                       skip_first: bool = False) -> int | None:
        """Index in E of the first rejected record, E being followed in the chain by ``ext``.

        ``skip_first``: E[0] is already accepted (a resync point).
        """
        allp = np.concatenate([E, ext])
        _, timed, t, _, _ = self.rec(allp)
        ks = np.flatnonzero(timed[:E.size])
        if not ks.size:
            return None
        tk = t[ks]
        ok = self.time_ok(tk, None)
        ok[1:] &= self.consistent(tk[:-1], tk[1:])
        if ref is not None:
            ok[0] &= bool(self.consistent(ref, tk[:1])[0])
        la = ks[:, None] + np.arange(1, self.look + 1)
        inb = la < allp.size
        la = np.minimum(la, allp.size - 1)
        prev = np.concatenate([[0 if ref is None else ref], tk[:-1]])
        has_prev = np.ones(tk.size, dtype=bool)
        has_prev[0] = ref is not None
        agree, disagree, agree_ref = self.lookahead_counts(tk, t[la], inb & timed[la], prev)
        ok &= self.believed(tk, agree, disagree, agree_ref, prev, has_prev)
        if skip_first and ks[0] == 0:
            ok[0] = True
        bad = np.flatnonzero(~ok)
        return int(ks[bad[0]]) if bad.size else None

    def reason(self, x: int) -> str:
        """Why the record at ``x`` is lost."""
        ty = int(self.b[x])
        if self.size_lut[ty] == 0:
            return f"record type {ty} is unknown"
        return f"{self.lay.schema.by_type()[ty].name} record has an impossible time"


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)
