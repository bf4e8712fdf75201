"""Readings that are not returns though the log says they are.

Two kinds, both turned into no-return beams before anything downstream sees
the scan (:func:`objectmap.io.open_log` applies :class:`NoReturnFilter`):

* **Sentinels.** Some drivers mark "no return" with a fixed value below the
  stated max range, e.g. 32.767 m (int16 max in mm) or 65.535 m. Such a value
  is not a wall: many beams repeat it *exactly*, far from the sensor, in
  directions that have nothing in common, scan after scan, and almost no
  reading is farther. A wall is seen at one exact range by a few beams near
  its normal at most. The filter looks at the first :data:`PROBE_SCANS`
  scans as they stream by (held back until it has decided, so the log is
  read once) and calls a value a sentinel when, in at least half of them, it
  is the exact range of :data:`MIN_BEAMS` beams or more (and of at least
  :data:`MIN_BEAM_FRACTION` of the scan), it is at least :data:`MIN_RANGE_M`
  away, and at most :data:`MAX_FARTHER_FRACTION` of the valid readings are
  farther.
* **Physically impossible ranges**: readings beyond
  ``sensor.physical_max_range_m`` (no 2D laser returns from there; a corrupt
  ``PARAM ... max 1e300`` with a reading of 1e8 m would otherwise ask for a
  map of gigabytes).

What was found and how many beams it changed is in :attr:`NoReturnFilter.quality`
(``run.json`` → ``input_quality``) and ``objectmap info``.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections import Counter
from collections.abc import Iterator

import numpy as np

from objectmap.io.errors import FormatError
from objectmap.types import Scan

PROBE_SCANS = 20
MIN_BEAMS = 5
MIN_BEAM_FRACTION = 0.02
MIN_RANGE_M = 8.0
MAX_FARTHER_FRACTION = 0.01
MIN_SCAN_FRACTION = 0.5


class SentinelDetector:
    """Streaming vote over the first scans of a log (see module doc)."""

    def __init__(self) -> None:
        self.scans = 0
        self._votes: Counter = Counter()
        self._valid = 0
        self._values: list[np.ndarray] = []

    def add(self, scan: Scan) -> None:
        self.scans += 1
        r = scan.ranges[scan.valid]
        self._valid += len(r)
        self._values.append(r)
        far = r[r >= MIN_RANGE_M]
        if not len(far):
            return
        values, counts = np.unique(far, return_counts=True)
        need = max(MIN_BEAMS, MIN_BEAM_FRACTION * scan.num_beams)
        self._votes.update(float(v) for v in values[counts >= need])

    def sentinels(self) -> tuple[float, ...]:
        if not self.scans or not self._votes:
            return ()
        ranges = np.concatenate(self._values)
        out = []
        for value, votes in self._votes.items():
            if votes < max(2, MIN_SCAN_FRACTION * self.scans):
                continue
            if np.count_nonzero(ranges > value) <= MAX_FARTHER_FRACTION * len(ranges):
                out.append(value)
        return tuple(sorted(out))


class NoReturnFilter:
    """A reader whose scans have sentinel and impossible readings as no-returns.

    Everything else (``summary``, ``skipped``, ``warnings``, ``close`` ...)
    passes through to the wrapped reader."""

    def __init__(self, reader, *, physical_max_range: float | None = None, detect_sentinels: bool = True,
                 max_beams: int | None = None) -> None:
        self._reader = reader
        self.max_beams = max_beams
        self.physical_max_range = physical_max_range
        self.detect_sentinels = detect_sentinels
        self.sentinels: tuple[float, ...] = ()
        self.sentinel_beams = 0
        self.beyond_physical_max = 0

    def __getattr__(self, name):
        return getattr(self._reader, name)

    @property
    def quality(self) -> dict:
        """What was turned into no-returns, for run.json."""
        return {
            "no_return_sentinels_m": list(self.sentinels),
            "sentinel_readings": self.sentinel_beams,
            "physical_max_range_m": self.physical_max_range,
            "readings_beyond_physical_max": self.beyond_physical_max,
        }

    def detect(self) -> tuple[float, ...]:
        """The sentinels of the log's first scans (one short pass; for ``info``)."""
        detector = SentinelDetector()
        it = iter(self._reader)
        try:
            for scan in it:
                detector.add(scan)
                if detector.scans >= PROBE_SCANS:
                    break
        finally:
            with contextlib.suppress(Exception):
                it.close()  # a generator: release the file now
        return detector.sentinels()

    def __iter__(self) -> Iterator[Scan]:
        self.sentinel_beams = self.beyond_physical_max = 0
        it = map(self._checked, iter(self._reader))
        held: list[Scan] = []
        if self.detect_sentinels:
            detector = SentinelDetector()
            for scan in it:
                held.append(scan)
                detector.add(scan)
                if len(held) >= PROBE_SCANS:
                    break
            self.sentinels = detector.sentinels()
        for scan in held:
            yield self._convert(scan)
        held.clear()
        for scan in it:
            yield self._convert(scan)

    def _checked(self, scan: Scan) -> Scan:
        if self.max_beams is not None and scan.num_beams > self.max_beams:
            raise FormatError(str(getattr(self._reader, "path", "the log")),
                              f"{scan.num_beams:,} beams, more than sensor.max_beams = {self.max_beams:,}",
                              f"scan {scan.index}")
        return scan

    def _convert(self, scan: Scan) -> Scan:
        r = scan.ranges
        cap = self.physical_max_range
        with np.errstate(invalid="ignore"):
            beyond = (r > cap) & ~scan.no_return if cap is not None else np.zeros(len(r), dtype=bool)
        sentinel = np.isin(r, self.sentinels) & scan.valid if self.sentinels else np.zeros(len(r), dtype=bool)
        self.beyond_physical_max += int(np.count_nonzero(beyond))
        self.sentinel_beams += int(np.count_nonzero(sentinel))
        too_far_max = cap is not None and scan.max_range > cap
        if not (beyond.any() or sentinel.any() or too_far_max):
            return scan
        gone = beyond | sentinel
        return dataclasses.replace(
            scan, valid=scan.valid & ~gone, no_return=scan.no_return | gone,
            max_range=min(scan.max_range, cap) if cap is not None else scan.max_range)
