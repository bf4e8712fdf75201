"""The CARMEN format's errors: a bad line, and a file that is not a usable log."""

from __future__ import annotations

from objectmap.io.errors import FormatError, LineError


class CarmenLineError(LineError):
    """One malformed line of a CARMEN log (skippable with ``skip_bad_lines``)."""


class CarmenFormatError(FormatError):
    """A CARMEN log that cannot be used as a whole."""
