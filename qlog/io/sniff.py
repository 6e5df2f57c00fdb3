"""The first bytes of a file, for the importers' content detection (one place for the regular-file rule)."""

from __future__ import annotations

import os
from pathlib import Path


def head_bytes(path: str | os.PathLike, n: int) -> bytes:
    """Up to ``n`` bytes from the start of ``path``; ``b""`` for anything that is not a regular file.

    Detection never opens a folder, device or FIFO (a FIFO would block, ``/dev/zero`` never ends).
    """
    p = Path(path)
    if not p.is_file():
        return b""
    with open(p, "rb") as fh:
        return fh.read(n)
