"""Progress reporting for long work: a bar on a terminal, nothing otherwise.

Library functions take an optional ``progress(done, total)`` callback; the CLI
passes :func:`terminal_progress`, which draws on stderr only when it is a TTY.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

ProgressFn = Callable[[int, int], None]


def null_progress(done: int, total: int) -> None:
    """Ignore progress."""


def terminal_progress(label: str) -> ProgressFn:
    """A callback drawing ``label [#####     ] 42%`` on stderr when it is a terminal."""
    if not sys.stderr.isatty():
        return null_progress

    def draw(done: int, total: int) -> None:
        frac = 1.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        n = int(30 * frac)
        end = "\n" if frac >= 1.0 else ""
        sys.stderr.write(f"\r{label} [{'#' * n}{' ' * (30 - n)}] {100 * frac:3.0f}%{end}")
        sys.stderr.flush()

    return draw
