"""Where numba keeps qlog's compiled kernels, and keeping numba's warnings off the terminal.

numba caches an ``@njit(cache=True)`` function in ``NUMBA_CACHE_DIR`` when that is set, else in the
``__pycache__`` folder next to its source, else in numba's own user cache folder; when none of them is
writable (a system install run by a user whose home cache is read-only) it raises ``RuntimeError:
cannot cache function ...: no locator available`` while decorating, i.e. on import. numba reads
``NUMBA_CACHE_DIR`` into ``numba.config.CACHE_DIR`` when it is imported and re-reads the environment
before every compilation; each function picks its cache folder when it is decorated
(``numba.core.caching.CacheImpl``), so the folder must be chosen before the kernel modules are imported.

:func:`configure` runs when :mod:`qlog` is imported. If the package folders are not writable and
``NUMBA_CACHE_DIR`` is unset it points numba at qlog's user cache folder; if no folder is writable at
all, :func:`njit` compiles without caching (slower first calls, no crash).
"""

from __future__ import annotations

import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

KERNEL_DIRS = ("signal", "io")
"""Subpackages whose modules hold cached kernels; numba caches each in ``<subpackage>/__pycache__``."""

_caching: bool | None = None


def writable(folder: Path) -> bool:
    """Whether numba could cache in ``folder``: numba's own test (``_CacheLocator.ensure_cache_path``)
    creates the folder and a temporary file in it, so this does the same (``os.access`` would say yes
    to root on a read-only mount and no to nothing else useful)."""
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def user_cache_dir() -> Path | None:
    """qlog's numba cache in the platform's user cache folder, or None without a home folder.

    ``$XDG_CACHE_HOME/qlog/numba`` (``~/.cache/qlog/numba``) on Linux, ``~/Library/Caches/qlog/numba``
    on macOS, ``%LOCALAPPDATA%\\qlog\\Cache\\numba`` on Windows.
    """
    try:
        home = Path.home()
    except (RuntimeError, KeyError):
        home = None
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or (str(home / "AppData" / "Local") if home else "")
        return Path(base, "qlog", "Cache", "numba") if base else None
    if sys.platform == "darwin":
        return home / "Library" / "Caches" / "qlog" / "numba" if home else None
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):  # the XDG spec says to ignore a relative value
        return Path(xdg, "qlog", "numba")
    return home / ".cache" / "qlog" / "numba" if home else None


def configure() -> bool:
    """Choose numba's cache folder (once per process); True when compiled kernels can be cached."""
    global _caching
    if _caching is not None:
        return _caching
    package = Path(__file__).parent
    in_tree = all(writable(package / d / "__pycache__") for d in KERNEL_DIRS)
    chosen = os.environ.get("NUMBA_CACHE_DIR", "")
    if chosen:  # the user's choice wins; numba falls back to the package folders if it is unwritable
        _caching = writable(Path(chosen)) or in_tree
    elif in_tree:
        _caching = True
    else:
        folder = user_cache_dir()
        _caching = folder is not None and writable(folder)
        if _caching:
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            config = sys.modules.get("numba.core.config")
            if config is not None:  # numba was imported first: its config already read the environment
                # CACHE_DIR is set by numba's environment reader, so its module has no declared attribute
                setattr(config, "CACHE_DIR", str(folder))
    return _caching


def silence_numba_warnings() -> None:
    """Keep numba's warnings (deprecations, performance hints) off the terminal.

    They are about how numba compiles qlog's kernels, nothing a qlog user can act on. Re-adding the
    filter is cheap and idempotent, and survives ``warnings.catch_warnings`` blocks that reset filters.
    """
    from numba.core.errors import NumbaWarning

    warnings.filterwarnings("ignore", category=NumbaWarning)


def njit(func: Callable[..., Any] | None = None, /, *, cache: bool = False, **options: Any) -> Callable[..., Any]:
    """``numba.njit`` that caches only when :func:`configure` found a writable folder.

    Used like numba's: ``@njit``, ``@njit(cache=True)`` or ``njit(cache=True, nogil=True)(f)``;
    ``options`` are numba's (``nogil``, ``inline``, ...).
    """
    import numba

    silence_numba_warnings()
    cache = cache and configure()
    if func is None:
        return numba.njit(cache=cache, **options)
    return numba.njit(func, cache=cache, **options)
