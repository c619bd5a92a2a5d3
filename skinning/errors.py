"""The project's exception types. The CLI turns any of them into a one-line message and exit 1."""

from __future__ import annotations


class MocapskinError(Exception):
    """Base class of every error the library raises on bad input or a failed operation."""


class ParseError(MocapskinError):
    """A file could not be parsed: carries the file, the 1-based line and what was expected.

    ``str(error)`` is ``"FILE:LINE: MESSAGE"`` (``"FILE: MESSAGE"`` when no line applies).
    """

    def __init__(self, source: str, line: int | None, message: str):
        self.source = source
        self.line = line
        self.message = message
        where = f"{source}:{line}" if line is not None else f"{source}"
        super().__init__(f"{where}: {message}")
