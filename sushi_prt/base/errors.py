"""Error types of sushi-prt. Every user-facing failure is one of these.

:class:`SushiPrtError` is the base. :class:`InputError` locates bad input by file, line, column
and field; :class:`HeaderError` and :class:`SceneError` are its kinds for shader headers and
scene files. :class:`NotSupportedYetError` is raised when a parsed option is not implemented.
"""

from __future__ import annotations

__all__ = [
    "HeaderError",
    "InputError",
    "NotSupportedYetError",
    "SceneError",
    "SetupError",
    "SushiPrtError",
]


class SushiPrtError(Exception):
    """Base class of all sushi-prt errors."""


class SetupError(SushiPrtError):
    """The machine lacks something sushi-prt needs (e.g. a usable libLLVM)."""


class InputError(SushiPrtError, ValueError):
    """Bad input, located by file, line, column and field where they are known."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        column: int | None = None,
        field: str | None = None,
        expected: str | None = None,
        suggestion: str | None = None,
    ):
        self.message = message
        self.file = file
        self.line = line
        self.column = column
        self.field = field
        self.expected = expected
        self.suggestion = suggestion
        super().__init__(self._format())

    def _format(self) -> str:
        where = self.file or "<input>"
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        text = f"{where}: "
        if self.field:
            text += f"{self.field}: "
        text += self.message
        if self.expected:
            text += f" (expected {self.expected})"
        if self.suggestion:
            text += f"; did you mean {self.suggestion!r}?"
        return text


class HeaderError(InputError):
    """A PRT shader header is malformed or out of range."""


class SceneError(InputError):
    """A scene file or scene description is malformed."""


class NotSupportedYetError(SushiPrtError):
    """A header or scene option was parsed but its feature is not implemented yet."""
