"""The project's own error type.

Every problem caused by the user's input (a malformed file, an impossible option, data that cannot
support an estimate) raises :class:`TlsnoiseError`.  The message names the file, the line or field and
what was expected, so the CLI can print it on one line and exit with code 2.
"""

from __future__ import annotations

from pathlib import Path

MAX_MESSAGE = 400  # characters: an error line quoting binary garbage stays readable


def one_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` on one line (whitespace runs collapsed), cut to ``limit`` characters with an ellipsis."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


class TlsnoiseError(ValueError):
    """An input or usage problem that the user can fix.

    Parameters
    ----------
    message
        What is wrong and what was expected.
    path
        The file concerned, if any.
    line
        1-based line number in a text file, if known.
    field
        Name of the field, column or option concerned, if any.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        # one line: the CLI prints errors on a single line
        self.message = one_line(message)
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        super().__init__(self._format())

    def __reduce__(self):  # across processes with its fields (BaseException pickles args only)
        return _rebuild, (type(self), self.message, self.path, self.line, self.field)

    def _format(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.field is not None:
            where.append(f"field '{self.field}'")
        prefix = ", ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


def _rebuild(cls: type, message: str, path: str | None, line: int | None, field: str | None):
    return cls(message, path=path, line=line, field=field)


class SourceFitError(TlsnoiseError):
    """The source fit (the noise of the observations) could not run and no partial result was asked
    for (``--allow-partial``, ``allow_partial=True``): the message says why and what to do."""


class TlsnoiseWarning(UserWarning):
    """Something the user should know about, which does not stop the computation."""
