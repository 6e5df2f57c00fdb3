"""Error hierarchy and the Issue record.

Three channels (design guide): bad user data raises a :class:`QlogError`
subclass; bad programmer arguments raise ``ValueError``/``TypeError``; normal
field oddities become :class:`Issue` records in ``flight.meta.issues``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


class QlogError(Exception):
    """Bad user data. The CLI prints ``str(err)`` as one line and exits with :attr:`exit_code` (1)."""

    exit_code = 1


class FormatError(QlogError):
    """A file does not follow its format.

    Parameters
    ----------
    path : str
        The file (or folder) concerned.
    problem : str
        What was expected and what was found.
    offset : int, optional
        Byte offset where the problem was found.
    """

    def __init__(self, path: Any, problem: str, offset: int | None = None) -> None:
        self.path = str(path)
        self.problem = problem
        self.offset = offset
        where = f"{self.path} at byte {offset}" if offset is not None else self.path
        super().__init__(f"{where}: {problem}")


class UnknownFormatError(QlogError):
    """No importer recognises the file's content."""


class SchemaError(QlogError):
    """Data does not match a schema in ``schemas/`` (a saved flight, a model file)."""


class VehicleError(QlogError):
    """A vehicle file is missing a key, has the wrong shape or a non-physical value."""


class MissingDataError(QlogError):
    """A pipeline needs a stream or setting the flight does not have."""


class AlignmentError(QlogError):
    """Two flights cannot be put on one clock: no common signal, no overlap, or no clear correlation peak."""


class OutputError(QlogError):
    """An output path cannot be written: a file where a folder is needed, a folder where a file is
    needed, no permission, a name too long. Bad usage: the CLI exits 2 and nothing is lost."""

    exit_code = 2

    @classmethod
    def from_os(cls, path: Any, err: OSError) -> OutputError:
        """One line from the OS error: ``cannot write PATH: REASON``."""
        reason = err.strerror or type(err).__name__
        return cls(f"cannot write {path}: {reason}")


class UsageError(QlogError):
    """An input option points at something of the wrong kind (a folder without what it should hold).
    Bad usage: the CLI exits 2 with one line saying what was expected there."""

    exit_code = 2


class MissingDependencyError(QlogError):
    """An optional runtime package is not importable."""


@dataclass(frozen=True)
class Issue:
    """A normal field oddity, recorded rather than raised.

    Attributes
    ----------
    kind : str
        Short machine-readable category, e.g. ``"truncated"``, ``"gap"``,
        ``"duplicate_stamps"``, ``"saturation"``, ``"stale_motor"``.
    message : str
        One human-readable sentence.
    where : str
        Stream, byte range or time range the issue concerns.
    """

    kind: str
    message: str
    where: str = ""

    def to_dict(self) -> dict[str, str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Issue:
        return cls(kind=str(d["kind"]), message=str(d["message"]), where=str(d.get("where", "")))
