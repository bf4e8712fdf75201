"""Whitespace-separated numeric text files (TUM trajectories, relations)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

from objectmap.io.errors import FormatError, LineError


def number_rows(path: str | os.PathLike, names: tuple[str, ...], what: str) -> Iterator[tuple[int, list[float]]]:
    """Yield ``(line number, values)`` for each data line of a file whose
    lines hold ``len(names)`` finite numbers; blank lines and ``#`` comments
    are skipped. A malformed line raises :class:`LineError` naming
    ``file:line`` and the field; an unreadable or empty file a :class:`FormatError`."""
    path = str(path)
    try:
        fh = open(path, encoding="utf-8", errors="replace")
    except OSError as exc:
        raise FormatError(path, f"cannot read {what}: {exc.strerror or exc}") from None
    layout = " ".join(names)
    rows = 0
    with fh:
        for lineno, line in enumerate(fh, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.split()
            if len(fields) != len(names):
                raise LineError(path, f"expected {len(names)} fields '{layout}', got {len(fields)}", where=str(lineno))
            values = []
            for name, field in zip(names, fields):
                try:
                    v = float(field)
                except ValueError:
                    raise LineError(path, f"{name} {field!r} is not a number", where=str(lineno)) from None
                if not math.isfinite(v):
                    raise LineError(path, f"{name} is {field!r}, not a finite number", where=str(lineno))
                values.append(v)
            rows += 1
            yield lineno, values
    if rows == 0:
        raise FormatError(path, f"{what} holds no data lines")
