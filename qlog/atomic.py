"""Atomic file writes: a temporary file beside the destination, fsync, then ``os.replace``.

An interrupted write leaves the old file (or none), never a half-written one. A write that the OS
refuses (a file where a folder is needed, a folder where a file is needed, no permission, a name too
long, a full disk) raises :class:`~qlog.errors.OutputError` naming the destination, and the old file
stays as it was.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from qlog.errors import OutputError


def output_error(path: str | os.PathLike, err: OSError) -> OutputError:
    """The one-line :class:`OutputError` for an OS error met while writing ``path``."""
    p = Path(path)
    if isinstance(err, (FileExistsError, NotADirectoryError)):
        blocker = next((a for a in (p, *p.parents) if os.path.exists(a) and not os.path.isdir(a)), None)
        if blocker is not None and blocker != p:
            return OutputError(f"cannot write {p}: {blocker} is a file, not a folder")
        if blocker == p and isinstance(err, FileExistsError):
            return OutputError(f"cannot write {p}: it is a file; a folder is needed here")
    if isinstance(err, IsADirectoryError) and os.path.isdir(p):
        return OutputError(f"cannot write {p}: it is a folder; a file is needed here")
    if err.strerror:
        return OutputError.from_os(p, err)
    return OutputError(f"cannot write {p}: {err or type(err).__name__}")


@contextmanager
def output_errors(path: str | os.PathLike) -> Iterator[None]:
    """Turn an ``OSError`` raised inside the block into the :class:`OutputError` for ``path``.

    Wrap only writing: a reading error inside the block would be reported as an output problem.
    """
    try:
        yield
    except OSError as e:
        raise output_error(path, e) from e


def check_output(path: str | os.PathLike, folder: bool = False) -> Path:
    """Fail fast, before any work, if ``path`` cannot be written as a file (or as a ``folder``).

    Nothing is created: the first existing ancestor must be a folder in which a temporary file can be
    made (and is removed again), no name may exceed the file system's limit, and an existing ``path``
    must be of the kind asked for. The writers still map their own errors (a disk can fill up later).

    Raises
    ------
    OutputError
        Naming ``path`` and why it cannot be written.
    """
    p = Path(path)
    # os.path.* rather than Path.*: they answer False instead of raising for a name that is too long
    ancestor = next((a for a in p.parents if os.path.exists(a)), Path("."))
    try:
        limit = os.pathconf(ancestor if os.path.isdir(ancestor) else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    long = next((part for part in p.parts if len(os.fsencode(part)) > limit), None)
    if long is not None:
        raise OutputError(f"cannot write {p}: a name in it is {len(os.fsencode(long))} bytes long; "
                          f"the file system allows {limit}")
    if os.path.exists(p):
        if folder and not os.path.isdir(p):
            raise OutputError(f"cannot write {p}: it is a file; a folder is needed here")
        if not folder and os.path.isdir(p):
            raise OutputError(f"cannot write {p}: it is a folder; a file is needed here")
        if folder:
            ancestor = p
    if not os.path.isdir(ancestor):
        raise OutputError(f"cannot write {p}: {ancestor} is a file, not a folder")
    with output_errors(p):
        fd, probe = tempfile.mkstemp(prefix=".qlog-probe-", dir=ancestor)
        os.close(fd)
        os.unlink(probe)
    return p


def write_bytes_atomic(path: str | os.PathLike, data: bytes | memoryview) -> Path:
    """Write ``data`` to ``path`` atomically (parents created); permissions as the umask gives.

    Raises
    ------
    OutputError
        The OS refused the write; ``path`` is unchanged and no temporary file is left.
    """
    dest = Path(path)
    with output_errors(dest):
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name[:200]}.", suffix=".tmp", dir=dest.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            # mkstemp creates 0600; give the file the permissions an ordinary new file gets
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, dest)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return dest


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` (newlines as given) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any, indent: int | None = 1, default=None) -> Path:
    """Write ``obj`` as strict JSON (no NaN) to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=indent, allow_nan=False, default=default) + "\n")


def write_files_atomic(folder: str | os.PathLike, files: dict[str, str | bytes]) -> list[Path]:
    """Write several files into ``folder`` so that a failure leaves every existing one as it was.

    All contents are first written and fsynced to temporary files beside their destinations; only then
    are they renamed in, one ``os.replace`` each. Other files in ``folder`` are left alone.

    Raises
    ------
    OutputError
        The OS refused a write; no destination changed and no temporary file is left.
    """
    out = Path(folder)
    staged: list[tuple[str, Path]] = []
    with output_errors(out):
        out.mkdir(parents=True, exist_ok=True)
        umask = os.umask(0)
        os.umask(umask)
        try:
            for name, content in files.items():
                data = content.encode("utf-8") if isinstance(content, str) else content
                fd, tmp = tempfile.mkstemp(prefix=f".{name[:200]}.", suffix=".tmp", dir=out)
                staged.append((tmp, out / name))
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.chmod(tmp, 0o666 & ~umask)
            for tmp, dest in staged:
                with output_errors(dest):
                    os.replace(tmp, dest)
        except BaseException:
            for tmp, _ in staged:
                Path(tmp).unlink(missing_ok=True)
            raise
    return [dest for _, dest in staged]


def save_figure(fig: Any, path: str | os.PathLike, dpi: float | None = None) -> Path:
    """Render a matplotlib ``Figure`` to PNG and write it to ``path`` atomically (mode as the umask gives).

    Takes the figure duck-typed (anything with ``savefig``), so this core module imports no matplotlib.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **({} if dpi is None else {"dpi": dpi}))
    return write_bytes_atomic(path, buf.getbuffer())
