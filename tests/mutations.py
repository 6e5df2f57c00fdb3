"""A seeded mutation corpus for importer robustness tests (issue 12).

Every mutant is a pure function of ``(data, seed)``: the corpus is generated on the fly, the same on
every run and machine. Kinds: byte flips, truncations, insertions, deletions, zeroed ranges,
duplicated ranges and header-only prefixes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

KINDS = ("flip", "truncate", "insert", "delete", "zero", "duplicate", "header_only")


@dataclass(frozen=True)
class Mutant:
    """One damaged copy of a file.

    Attributes
    ----------
    name : str
        ``kind-seed``, used as the pytest id.
    kind : str
        One of :data:`KINDS`.
    data : bytes
        The damaged bytes.
    damaged : tuple[int, int]
        Byte range ``[start, stop)`` of the original file the damage touches (for truncations and
        header-only, everything from the cut to the end; for insertions an empty range at the point).
    """

    name: str
    kind: str
    data: bytes
    damaged: tuple[int, int]


def mutate(data: bytes, kind: str, seed: int, header_bytes: int = 256) -> Mutant:
    """Damage ``data`` deterministically.

    Parameters
    ----------
    data : bytes
        The intact file.
    kind : str
        One of :data:`KINDS`.
    seed : int
        Seeds the positions, lengths and values.
    header_bytes : int
        Where a format's header ends, roughly; ``header_only`` keeps a prefix no longer than this.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    n = len(data)
    b = bytearray(data)
    at = int(rng.integers(0, max(n, 1)))
    span = int(rng.integers(1, max(2, min(4096, n // 8 + 2))))
    if kind == "flip":
        count = int(rng.integers(1, 9))
        pos = np.sort(rng.integers(0, n, count))
        for p in pos:
            b[int(p)] ^= int(rng.integers(1, 256))
        return Mutant(f"{kind}-{seed}", kind, bytes(b), (int(pos[0]), int(pos[-1]) + 1))
    if kind == "truncate":
        return Mutant(f"{kind}-{seed}", kind, bytes(b[:at]), (at, n))
    if kind == "insert":
        junk = rng.integers(0, 256, span, dtype=np.uint8).tobytes()
        b[at:at] = junk
        return Mutant(f"{kind}-{seed}", kind, bytes(b), (at, at))
    if kind == "delete":
        del b[at : at + span]
        return Mutant(f"{kind}-{seed}", kind, bytes(b), (at, min(n, at + span)))
    if kind == "zero":
        stop = min(n, at + span)
        b[at:stop] = bytes(stop - at)
        return Mutant(f"{kind}-{seed}", kind, bytes(b), (at, stop))
    if kind == "duplicate":
        stop = min(n, at + span)
        b[stop:stop] = b[at:stop]
        return Mutant(f"{kind}-{seed}", kind, bytes(b), (at, stop))
    cut = int(rng.integers(0, max(1, min(n, header_bytes))))
    return Mutant(f"{kind}-{seed}", kind, bytes(b[:cut]), (cut, n))


def corpus(data: bytes, per_kind: int = 8, header_bytes: int = 256) -> Iterator[Mutant]:
    """``per_kind`` mutants of every kind (7 kinds x 8 = 56 by default), seeds 0..per_kind-1."""
    for kind in KINDS:
        for seed in range(per_kind):
            yield mutate(data, kind, seed, header_bytes)
