"""Error types of the readers and writers.

Every reader error names where the problem is (file and line, or topic and
message index) and what was expected; the CLI prints it and exits with 2.
Each format has its own subclass so callers can tell them apart.
"""

from __future__ import annotations

from objectmap.errors import InputError


class LogError(InputError):
    """Bad input in a log: names the source, the place in it, and what was expected."""

    def __init__(self, source: str, message: str, where: str | None = None) -> None:
        self.source = str(source)
        self.where = where
        self.message = message
        prefix = f"{self.source}:{where}" if where else self.source
        super().__init__(f"{prefix}: {message}")


class LineError(LogError):
    """A single malformed line (or message) that ``--skip-bad-lines`` may skip."""


class FormatError(LogError):
    """The input as a whole is not usable (unreadable, empty, unknown format)."""
