"""One topic's decoded batches, gathered while a container is read; and a background worker.

:class:`TopicSeries` copies each batch into preallocated arrays when the message count is known
(so a topic never exists twice in memory), else keeps the batches and concatenates them once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qlog.io.ros.convert import Extracted


class Background:
    """Run ``fn(*args)`` in a thread (hashlib releases the GIL, so hashing overlaps the import)."""

    def __init__(self, fn: Any, *args: Any) -> None:
        import threading

        self._out: list[Any] = []
        self._err: list[BaseException] = []
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True)
        self._thread.start()

    def _run(self, fn: Any, args: tuple) -> None:
        try:
            self._out.append(fn(*args))
        except BaseException as e:  # noqa: BLE001 - re-raised in result()
            self._err.append(e)

    def result(self) -> Any:
        self._thread.join()
        if self._err:
            raise self._err[0]
        return self._out[0]


class TopicSeries:
    """One topic's extracted batches, gathered into preallocated arrays when the message count is known.

    With a known count the batches are copied into place as they arrive, so the topic never exists
    twice in memory; otherwise (or when a batch does not fit) they are kept and concatenated once.
    """

    def __init__(self, expected: int | None) -> None:
        self.expected = expected
        self.store: dict[str, np.ndarray] | None = None
        self.parts: list[dict[str, np.ndarray]] = []
        self.first: Extracted | None = None
        self.notes: list[str] = []
        self.conversions: dict[str, None] = {}
        self.n = 0
        self.filled = 0
        self.lo, self.hi = np.iinfo(np.int64).max, np.iinfo(np.int64).min

    @staticmethod
    def _arrays(log_ns: np.ndarray, e: Extracted) -> dict[str, np.ndarray]:
        out = {"log": log_ns, **{"f:" + k: v for k, v in e.fields.items()},
               **{"a:" + k: v for k, v in e.aux.items()}}
        if e.stamp_ns is not None:
            out["stamp"] = e.stamp_ns
        return out

    def append(self, log_ns: np.ndarray, e: Extracted) -> None:
        if self.first is None:
            self.first = e
        elif e.attrs != self.first.attrs:
            note = (f"message attributes change within the topic ({e.attrs} after {self.first.attrs}); "
                    f"first kept")
            if note not in self.notes:
                self.notes.append(note)
        self.conversions.update(dict.fromkeys(e.conversions))
        arrays = self._arrays(log_ns, e)
        nb = log_ns.size
        self.n += nb
        self.lo, self.hi = min(self.lo, int(log_ns.min())), max(self.hi, int(log_ns.max()))
        if self.store is None and self.expected and not self.parts and nb <= self.expected:
            try:
                self.store = {k: np.empty((self.expected,) + v.shape[1:], v.dtype) for k, v in arrays.items()}
            except MemoryError:
                self.expected = None
        st, expected = self.store, self.expected
        fits = st is not None and expected is not None and self.filled + nb <= expected
        if st is not None and fits and st.keys() == arrays.keys() and all(
                st[k].shape[1:] == v.shape[1:] and st[k].dtype == v.dtype for k, v in arrays.items()):
            for k, v in arrays.items():
                st[k][self.filled:self.filled + nb] = v
            self.filled += nb
            return
        if st is not None:
            self.parts.append({k: v[:self.filled] for k, v in st.items()})
            self.store = None
        self.parts.append(arrays)

    def result(self) -> tuple[np.ndarray, Extracted, list[str]]:
        """(log_ns, the whole topic as one Extracted, notes)."""
        parts = list(self.parts)
        if self.store is not None:
            part = {k: v[:self.filled] for k, v in self.store.items()}
            if self.filled < 0.9 * (self.expected or 0):
                part = {k: v.copy() for k, v in part.items()}
            parts.append(part)
        self.store, self.parts = None, []
        keys = [k for k in parts[0] if all(k in p for p in parts)]
        notes = list(self.notes)
        dropped = sorted({k for p in parts for k in p} - set(keys))
        if dropped:
            notes.append(f"{', '.join(k[2:] for k in dropped)} missing from some messages; left out")
        merged = {k: concat_rows([p.pop(k) for p in parts]) for k in keys}
        e = self.first
        assert e is not None
        out = Extracted(e.kind, {k[2:]: v for k, v in merged.items() if k.startswith("f:")},
                        merged.get("stamp"), e.stamp_source, dict(e.attrs), list(self.conversions), e.derive,
                        {k[2:]: v for k, v in merged.items() if k.startswith("a:")}, list(e.issues))
        return merged["log"], out, notes


def concat_rows(arrays: list[np.ndarray]) -> np.ndarray:
    """Concatenate along time; rows of a narrower width are padded with NaN."""
    if len(arrays) == 1:
        return arrays[0]
    if len({a.shape[1:] for a in arrays}) > 1:
        flat = [a.reshape(a.shape[0], -1).astype(float) for a in arrays]
        w = max(a.shape[1] for a in flat)
        arrays = [np.pad(a, ((0, 0), (0, w - a.shape[1])), constant_values=np.nan) for a in flat]
    return np.concatenate(arrays)
