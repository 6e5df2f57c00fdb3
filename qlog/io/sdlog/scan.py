"""Record boundaries, losses and resynchronisation of an SD log, one buffer (chunk) at a time.

Records are variable length with no sync word, so boundaries come from
following type bytes. The rule the scan implements:

* From a record boundary the chain is followed, the type byte giving the
  size. A record is valid if its type is known, it fits in the file and its
  stamp, if it has one, is plausible (0 <= t <= plausible_max).
* A timed record is accepted if its stamp is consistent with the last
  accepted one, ref (-max_backstep <= t - ref <= max_jump), not before the
  first accepted stamp, and backed by the timed records among the next
  ``lookahead_records`` of its chain: fewer than two, or no more than agree,
  disagree with it; at least as many agree with it as with ref; and if none
  agrees, it is a small step (t - ref <= max_unconfirmed_step). So a
  corrupted stamp is dropped instead of dragging the reference along, and
  the record before a damaged one is kept. Untimed records are accepted
  when the chain reaches them.
* At an invalid or rejected record at offset x, bytes are lost up to the
  resync point: an offset holding a timed record that would be accepted
  (except that, after lost bytes, any forward jump is possible) and that
  starts ``run_records`` valid records (or runs cleanly to the end of the
  file). It is looked for first inside the last accepted timed record B,
  then inside the untimed records accepted after B (a deletion can pull the
  next intact record there; the records it overlaps are taken back and the
  loss starts at the first of them), then after x (the loss starts at x).
  The file starts at the resync point >= 0.

Vectorisation (:mod:`qlog.io.sdlog.chain`): the chain is built in bulk as D,
a periodic prefix checked on strided views plus lockstep walkers from
per-segment anchors; time checks run in bulk on D (a cheap monotonicity test,
exact tests only near its exceptions). Python-level loops run per event
(loss, resync, broken link), never per record.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qlog.io.sdlog.buffer import RecordBuffer
from qlog.io.sdlog.chain import ANCHOR_RECORDS, END, OVER, Chain, Frames
from qlog.io.sdlog.layout import Layout


@dataclass
class ScanState:
    """What one chunk hands to the next (stamps in time-field units, offsets absolute)."""

    ref: int | None = None
    t_first: int | None = None
    searching: bool = True
    lost_start: int = 0
    lost_reason: str = "no run of consistent records"
    run_pending: bool = True
    carried_accepted: bool = False
    ref_before_carried: int | None = None


@dataclass
class ChunkResult:
    """What a chunk accepted (in file order) and lost.

    ``pieces`` are :class:`Frames` or arrays of buffer offsets; ``starts_run``
    flags the pieces that begin right after a loss (or the file start);
    ``lost`` holds absolute ``(start, end, reason)``; ``carry`` is the buffer
    offset the next chunk starts from.
    """

    pieces: list = field(default_factory=list)
    starts_run: list[bool] = field(default_factory=list)
    lost: list[tuple[int, int, str]] = field(default_factory=list)
    tail: int = 0
    carry: int = 0

    def positions(self) -> np.ndarray:
        parts = [p.positions() if isinstance(p, Frames) else p for p in self.pieces]
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)


def margin(layout: Layout) -> int:
    """Bytes at the end of a non-final buffer whose records are left to the next chunk."""
    c = layout.checks
    return (c.run_records + c.lookahead_records + ANCHOR_RECORDS + 2) * layout.max_size


def scan_chunk(buf: np.ndarray, n: int, base: int, layout: Layout, final: bool,
               state: ScanState) -> ChunkResult:
    """Scan ``buf[:n]``, the file's bytes from offset ``base``; ``state`` is updated in place.

    ``buf`` needs :func:`qlog.io.sdlog.buffer.padding` spare bytes after ``n``.
    """
    return _Scan(RecordBuffer(buf, n, layout, final, state.t_first), base, state).run()


class _Scan:
    """The driver: follows D, explicit chains and resyncs, one event per loop turn."""

    def __init__(self, rb: RecordBuffer, base: int, state: ScanState) -> None:
        self.rb, self.base, self.st, self.res = rb, base, state, ChunkResult()
        self.commit = rb.n if rb.final else max(rb.n - margin(rb.lay), 0)
        self.last: tuple[int, int | None] | None = None
        """The last accepted timed record of the current run: (offset, the reference before it)."""

    def run(self) -> ChunkResult:
        rb, st, res = self.rb, self.st, self.res
        stop = rb.n if rb.final else self.commit
        cursor, skip = 0, False  # skip: the record at the cursor is already accepted
        if st.searching:
            q = rb.resync(0, stop, st.ref)
            if q is None:
                if rb.final:
                    res.lost.append((st.lost_start, self.base + rb.n, st.lost_reason))
                res.carry = rb.n if rb.final else self.commit
                return res
            res.lost.append((st.lost_start, self.base + q, st.lost_reason))
            st.searching, st.run_pending = False, True
            if st.t_first is None:
                st.t_first = rb.t_first = rb.stamp(q)
            cursor, skip = q, True  # by resync, which allows a jump after a loss
        ch = self.ch = Chain(rb, cursor)
        i = 0
        x: int | None = None
        explicit: tuple[np.ndarray, tuple[str, int]] | None = None  # a chain E and its continuation
        if st.carried_accepted:  # by the previous chunk; it is accepted (and emitted) again here
            st.ref, st.carried_accepted, skip = st.ref_before_carried, False, True
        if ch.len0 == 0:
            if ch.status[0] == END:
                return self._end(int(ch.fin[0]))
            x = int(ch.fin[0])
        while True:
            if explicit is not None:  # along an explicit chain E, then cont (x is None)
                E, cont = explicit
                ext = np.zeros(0, dtype=np.int64)
                if cont[0] == "D":
                    m = cont[1]
                    ext = ch.idx.slice(m, min(m + rb.look, int(ch.RE[ch.run_end(m)])))
                f = rb.first_rejected(E, ext, st.ref, skip)
                skip = False
                end = E.size if f is None else f
                if not rb.final:
                    c = int(np.searchsorted(E, self.commit))
                    if c < end:
                        self._accept_explicit(E[:c])
                        return self._pause(int(E[c]))
                self._accept_explicit(E[:end])
                if f is not None:
                    x = int(E[f])
                elif cont[0] == "D":
                    i = cont[1]
                elif cont[0] == "end":
                    return self._end(cont[1])
                else:
                    x = cont[1]
                explicit = None
                continue
            elif x is None:  # along D from index i
                r_idx = int(ch.run_end(i))
                r, w = int(ch.RE[r_idx]), int(ch.REw[r_idx])
                status, fin = int(ch.status[w]), int(ch.fin[w])
                limit = r if status != OVER else max(i, r - rb.look)
                f = self._first_rejected_d(i, limit, skip)
                skip = False
                end = limit if f is None else f
                if not rb.final:
                    c = max(int(ch.idx.find(self.commit)), i)
                    if c < end:
                        self._accept(ch.idx.pieces(i, c), i, c)
                        return self._pause(int(ch.idx.pos(c)))
                self._accept(ch.idx.pieces(i, end), i, end)
                if f is not None:
                    x = int(ch.idx.pos(f))
                elif status == OVER:
                    E, cont = rb.follow(fin, ch.idx.contains)
                    explicit = (np.concatenate([ch.idx.slice(limit, r), E]), cont)
                    continue
                elif status == END:
                    return self._end(fin)
                else:
                    x = fin
            # the record at x is invalid or rejected: lose bytes up to the resync point
            if not rb.final and x >= self.commit:
                return self._pause(x)
            why = rb.reason(x)
            back = self._backtrack(x, self.last) if self.last is not None else None
            if back is not None:
                x, q, why = back
            else:
                q = rb.resync(x + 1, stop, st.ref)
            self.last = None
            if q is None:
                if rb.final:
                    res.lost.append((self.base + x, self.base + rb.n, why))
                    res.carry = rb.n
                else:
                    st.searching, st.lost_start, st.lost_reason = True, self.base + x, why
                    res.carry = self.commit
                return res
            res.lost.append((self.base + x, self.base + q, why))
            st.run_pending, x, skip = True, None, True  # q passed resync's checks (a jump is allowed)
            hit, k = ch.idx.contains(np.array([q]))
            if hit[0]:
                i, explicit = int(k[0]), None
            else:
                explicit = rb.follow(q, ch.idx.contains)

    def _first_rejected_d(self, i: int, limit: int, skip_first: bool) -> int | None:
        """D index of the first rejected record in [i, limit), entering D at i after ``ref``.

        ``skip_first``: record i is already accepted (carried over, or a resync point).
        """
        ch, ref = self.ch, self.st.ref
        a = int(np.searchsorted(ch.Ti, i))
        if a >= ch.Ti.size or ch.Ti[a] >= limit:
            return None
        k0 = ch.Ti[a]
        if not (skip_first and k0 == i) and \
                not ch.ok_at(np.array([k0]), np.array([ref or 0]), np.array([ref is not None]))[0]:
            return int(k0)
        b = int(np.searchsorted(ch.F, k0, side="right"))
        return int(ch.F[b]) if b < ch.F.size and ch.F[b] < limit else None

    def _backtrack(self, x: int, last: tuple[int, int | None]) -> tuple[int, int, str] | None:
        """A resync point before x, after the last accepted timed record B: (loss start, point, reason).

        A deletion can pull the next intact record inside B or inside the
        untimed records accepted after it (which nothing validates); those
        records are then taken back. ``last`` is :attr:`last`: B's offset and the reference before it.
        """
        rb, st = self.rb, self.st
        b, ref_b = last
        b_end = b + int(rb.size_lut[rb.b[b]])
        q = rb.resync(b + 1, min(b_end, x), ref_b) if b + 1 < min(b_end, x) else None
        if q is not None:
            self._retract_after(q)
            st.ref = ref_b
            return b, q, "damaged record: a consistent run starts inside it"
        q = rb.resync(b_end, x, st.ref) if b_end < x else None
        if q is not None:
            return self._retract_after(q), q, "damaged record: a consistent run starts inside it"
        return None

    def _accept(self, pieces: list, i: int, end: int) -> None:
        if end <= i:
            return
        for p in pieces:
            self._add(p)
        ch = self.ch
        j = int(np.searchsorted(ch.Ti, end)) - 1
        if j >= 0 and ch.Ti[j] >= i:
            before = int(ch.Tt[j - 1]) if j >= 1 and ch.Ti[j - 1] >= i else self.st.ref
            self.last = (int(ch.idx.pos(ch.Ti[j])), before)
            self.st.ref = int(ch.Tt[j])

    def _accept_explicit(self, E: np.ndarray) -> None:
        if not E.size:
            return
        self._add(E)
        _, timed, t, _, _ = self.rb.rec(E)
        k = np.flatnonzero(timed)
        if k.size:
            self.last = (int(E[k[-1]]), int(t[k[-2]]) if k.size > 1 else self.st.ref)
            self.st.ref = int(t[k[-1]])

    def _add(self, piece) -> None:
        self.res.pieces.append(piece)
        self.res.starts_run.append(self.st.run_pending)
        self.st.run_pending = False

    def _retract_after(self, q: int) -> int:
        """Take back the accepted records that end after offset q; returns the first one's offset."""
        pieces, flags, first = self.res.pieces, self.res.starts_run, q
        while pieces:
            p = pieces[-1]
            start = p.last() if isinstance(p, Frames) else int(p[-1])
            if start + int(self.rb.size_lut[self.rb.b[start]]) <= q:
                break
            rest = Frames(p.start, p.frame, p.offs, p.types, p.i0, p.i1 - 1) if isinstance(p, Frames) else p[:-1]
            if len(rest):
                pieces[-1] = rest
            else:
                pieces.pop()
                self.st.run_pending = flags.pop() or self.st.run_pending
            first = start
        return first

    def _pause(self, p: int) -> ChunkResult:
        """End a non-final chunk at chain boundary p.

        The records from the last accepted timed one on are handed to the next
        chunk too (not emitted here), so that it can still take them back.
        """
        if self.last is not None and self.last[0] >= self.commit - margin(self.rb.lay):
            self.res.carry, self.st.ref_before_carried = self.last
            self._retract_after(self.last[0])
            self.st.carried_accepted = True
        else:
            self.res.carry = p
        return self.res

    def _end(self, e: int) -> ChunkResult:
        """The chain reached a record running past the buffer (a truncated tail at end of file)."""
        if self.rb.final:
            self.res.tail = self.rb.n - e
            self.res.carry = self.rb.n
        else:
            self._pause(e)
        return self.res
