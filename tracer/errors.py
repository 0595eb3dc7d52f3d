"""The one exception family of raycheck.

Every error that raycheck raises on purpose derives from :class:`RaycheckError`.
The command line maps each class to an exit status and prints ``str(error)``,
which is always a single line.
"""

from __future__ import annotations

__all__ = [
    "RaycheckError",
    "SceneError",
    "UsageError",
    "RenderError",
    "ReferenceMissing",
    "ReferenceFailed",
    "GateFailed",
    "TracerFailed",
]


class RaycheckError(Exception):
    """Base class of every error raycheck raises on purpose."""

    exit_status = 1

    def __str__(self) -> str:  # one line, always
        return " ".join(super().__str__().split())


class SceneError(RaycheckError):
    """A scene file (or a file it names) is not a valid scene.

    Parameters
    ----------
    file : str
        The file the problem is in.
    field : str
        The field path, e.g. ``objects[3].transform[1].scale``; empty for the
        file as a whole.
    expected : str
        What was expected, phrased so that it tells the user what to write.
    line : int, optional
        1-based line number, where the parser knows it.
    """

    exit_status = 2

    def __init__(self, file: str, field: str, expected: str, *, line: int | None = None):
        self.file = str(file)
        self.field = field
        self.expected = expected
        self.line = line
        where = self.file + (f":{line}" if line else "")
        message = f"{where}: {field}: {expected}" if field else f"{where}: {expected}"
        super().__init__(message)


class UsageError(RaycheckError):
    """The command line or an API call was used wrongly."""

    exit_status = 2


class RenderError(RaycheckError):
    """Rendering failed for a reason other than bad input."""

    exit_status = 1


class ReferenceMissing(RaycheckError):
    """A reference renderer that a check needs is not installed or not usable."""

    exit_status = 3


class ReferenceFailed(RaycheckError):
    """A reference renderer ran but failed (non-zero exit, timeout, bad output)."""

    exit_status = 1


class GateFailed(RaycheckError):
    """A conformance gate failed."""

    exit_status = 1


class TracerFailed(RaycheckError):
    """An external tracer (``--tracer CMD``) crashed, ran past its timeout or wrote no readable image.

    The message names the command, the exit status and the tail of its stderr;
    ``stderr`` keeps all of it for the report.
    """

    exit_status = 1

    def __init__(self, message: str, *, stderr: str = "", argv: list[str] | None = None, returncode: int | None = None):
        super().__init__(message)
        self.stderr = stderr
        self.argv = list(argv or [])
        self.returncode = returncode
