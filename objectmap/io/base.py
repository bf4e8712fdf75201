"""The one interface every log reader implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

from objectmap.types import Scan


@dataclass
class LogSummary:
    """What `objectmap info` prints about a log."""

    path: str
    format: str
    scans: int = 0
    first_stamp: float | None = None
    last_stamp: float | None = None
    beams: set[int] = field(default_factory=set)
    field_of_view_deg: float | None = None
    max_range_m: float | None = None
    has_odometry: bool = False
    messages: dict[str, int] = field(default_factory=dict)  # message type or topic -> count

    @property
    def duration_s(self) -> float:
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return self.last_stamp - self.first_stamp

    @property
    def rate_hz(self) -> float:
        return (self.scans - 1) / self.duration_s if self.scans > 1 and self.duration_s > 0 else 0.0


class LogReader(Protocol):
    """Streams scans in time order with bounded memory.

    ``skipped`` counts bad lines/messages passed over when the reader was
    opened with ``skip_bad_lines=True`` (else the first one raises a
    :class:`~objectmap.io.errors.LineError`), and ``warnings`` keeps the first
    few of their messages.
    """

    path: str
    skipped: int
    warnings: list[str]

    def __iter__(self) -> Iterator[Scan]: ...

    def summary(self) -> LogSummary: ...

    def scan_count(self) -> int:
        """About how many scans a pass yields, known without decoding them (a
        bag's index, a log's message names): the progress bar's total."""
        ...

    def close(self) -> None: ...
