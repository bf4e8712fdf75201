"""The streaming reader: one pass per iteration, the counts and notes it leaves, the log summary."""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from typing import IO, Self

from objectmap.io.base import LogSummary
from objectmap.io.carmen.errors import CarmenFormatError
from objectmap.io.carmen.lines import _first_words
from objectmap.io.carmen.messages import _LASER_MESSAGES, _LASER_WORD
from objectmap.io.carmen.parsing import _Pass
from objectmap.types import Scan


class CarmenReader:
    """Stream the scans of a CARMEN log (plain or gzipped), in time order.

    >>> for scan in CarmenReader("tests/data/fr079-excerpt.clf"):  # doctest: +SKIP
    ...     scan.odometry, scan.sensor_offset, scan.ranges

    Each iteration re-reads the file with bounded memory (one line, ≤ 256
    ODOM messages and ≤ 256 waiting RAWLASER scans at a time). ``laser``
    picks the laser (1 front, 2 rear, 3/4 the RAWLASER3/4 lasers);
    ``max_range`` overrides the log's maximum range (readings at or beyond
    it are no-return beams); readings at or below ``min_range`` are invalid.
    See the module documentation for the conventions."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        skip_bad_lines: bool = False,
        min_range: float = 0.05,
        max_range: float | None = None,
        laser: int = 1,
    ) -> None:
        self.path = str(path)
        if not math.isfinite(min_range) or min_range < 0.0:
            raise ValueError(f"min_range must be a finite number >= 0 m, got {min_range}")
        if max_range is not None and not (math.isfinite(max_range) and max_range > min_range):
            raise ValueError(f"max_range must be a finite number > min_range ({min_range} m), got {max_range}")
        if laser not in _LASER_WORD:
            raise ValueError(f"laser must be 1 (front), 2 (rear), 3 or 4, got {laser!r}")
        if not os.path.exists(self.path):
            raise CarmenFormatError(self.path, "no such file")
        if os.path.isdir(self.path):
            raise CarmenFormatError(self.path, "a folder, not a CARMEN log file")
        self.skip_bad_lines = bool(skip_bad_lines)
        self.min_range = float(min_range)
        self.max_range = None if max_range is None else float(max_range)
        self.laser = laser
        self._handles: set[IO[bytes]] = set()
        self._pass: _Pass | None = None  # the latest pass; the attributes below read it live

    @property
    def skipped(self) -> int:
        """Bad lines passed over so far in the latest pass (``skip_bad_lines``)."""
        return self._pass.skipped if self._pass else 0

    @property
    def warnings(self) -> list[str]:
        """The first few skipped lines' error messages."""
        return list(self._pass.warnings) if self._pass else []

    @property
    def input_sha256(self) -> str | None:
        """sha256 of the file's bytes, once the latest pass has read all of them (else None)."""
        return self._pass.hasher.sha256() if self._pass and self._pass.hasher else None

    @property
    def unknown_messages(self) -> dict[str, tuple[int, int]]:
        """Lines ignored for an unknown message name: name -> (lines, first line number)."""
        return {k: (v[0], v[1]) for k, v in self._pass.unknown.items()} if self._pass else {}

    @property
    def notes(self) -> list[str]:
        """Informational notes (e.g. a laser offset that could not be derived)."""
        return list(self._pass.notes) if self._pass else []

    @property
    def stamps_clamped(self) -> int:
        """Scans stamped earlier than the scan before them, re-stamped with its stamp."""
        return self._pass.stamps_clamped if self._pass else 0

    @property
    def odom_out_of_order(self) -> int:
        """ODOM messages dropped from the interpolation for being out of time order."""
        return self._pass.odom_out_of_order if self._pass else 0

    @property
    def message_kind(self) -> str | None:
        """The laser message kind streamed (e.g. ``"FLASER"``), once seen."""
        return self._pass.stream_kind if self._pass else None

    def _run(self) -> tuple[_Pass, Iterator[Scan]]:
        state = _Pass(self)
        self._pass = state
        return state, state.scans()

    def __iter__(self) -> Iterator[Scan]:
        return self._run()[1]

    def scan_count(self) -> int:
        """The laser lines of the kind a pass streams, counted from the message
        names alone (a line skipped as bad is counted all the same)."""
        mine = {k.encode(): style for k, (laser, style) in _LASER_MESSAGES.items() if laser == self.laser}
        counts: dict[bytes, int] = {}  # in the order of first appearance
        with contextlib.closing(_first_words(self.path)) as words:
            for word in words:
                if word in mine:
                    counts[word] = counts.get(word, 0) + 1
        # The kind streamed, as _Pass.choose_kind picks it.
        kind = next(iter(counts), None)
        if kind is not None and mine[kind] == "raw":
            kind = next((k for k in counts if mine[k] != "raw"), kind)
        return counts.get(kind, 0)

    def summary(self) -> LogSummary:
        """What ``objectmap info`` prints, from one streaming pass."""
        state, scans = self._run()
        out = LogSummary(path=self.path, format="carmen")
        fovs: dict[float, int] = {}
        ranges: dict[float, int] = {}
        for scan in scans:
            out.scans += 1
            if out.first_stamp is None:
                out.first_stamp = scan.stamp
            out.last_stamp = scan.stamp
            out.beams.add(scan.num_beams)
            out.has_odometry |= scan.odometry is not None
            for table, value in ((fovs, round(math.degrees(scan.field_of_view), 3)), (ranges, scan.max_range)):
                if value in table or len(table) < 32:
                    table[value] = table.get(value, 0) + 1
        out.field_of_view_deg = max(fovs, key=fovs.get) if fovs else None
        out.max_range_m = max(ranges, key=ranges.get) if ranges else None
        out.messages = dict(state.messages)
        if state.odom_out_of_order:
            out.messages["ODOM (out of order, ignored)"] = state.odom_out_of_order
        if state.stamps_clamped:
            out.messages[f"{state.stream_kind} (stamp before the previous scan's, clamped)"] = state.stamps_clamped
        return out

    def close(self) -> None:
        """Close the files of any iteration still open."""
        for fh in list(self._handles):
            fh.close()
        self._handles.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
