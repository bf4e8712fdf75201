"""Readings that are not returns though the log says they are.

Two kinds, both turned into no-return beams before anything downstream sees
the scan (:func:`objectmap.io.open_log` applies :class:`NoReturnFilter`):

* **Sentinels.** Some drivers and converters mark "no return" with a fixed
  value below the stated max range: 32.767 m (int16 max in mm, some SICK
  drivers), 50 m or 51.15 m (the corrected ACES, Acapulco and Edmonton
  logs, whose header says 81.91 m). Read as returns they are a ring of
  phantom wall that travels with the robot: the matcher is pulled towards
  "did not move", and the grid gets walls in open space. A real surface does
  not do that: seen from a moving robot it gives a spread of ranges, seen
  from a still one the same exact range, but only at the few bearings it
  covers. A sentinel is one exact value (to the millimetre) at many bearings
  in many scans, far from the sensor. :class:`SentinelDetector` counts far
  values over the scans seen so far and calls ``v`` a sentinel once it is
  far (``v ≥ FAR_FRACTION · max_range`` and ≥ :data:`MIN_RANGE_M`), seen at
  ≥ :data:`MIN_BEARINGS` distinct beam indices, ≥ :data:`MIN_SHARE` of all
  far readings, in ≥ :data:`MIN_SCAN_SHARE` of the scans, and a spike among
  the values near it (:data:`SPIKE_RATIO`): a log that quantises its ranges
  (edmonton, 5 cm) repeats every value at many bearings. A sentinel can
  be rare per scan (ACES: 1.5 beams a scan, in open space only), so the
  evidence is pooled over scans, not voted per scan. The filter holds back
  the first :data:`WARMUP_SCANS` scans as they stream by (the log is read
  once), decides, and keeps counting: a sentinel that shows up later is
  found then (earlier scans are not revisited).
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
from collections.abc import Iterator

import numpy as np

from objectmap.io.errors import FormatError
from objectmap.types import Scan

FAR_FRACTION = 0.3
MIN_RANGE_M = 8.0
MIN_BEARINGS = 8
MIN_SHARE = 0.02
MIN_SCAN_SHARE = 0.1
MIN_SCANS = 10
WARMUP_SCANS = 60  # scans held back before the first decision; also how often it is revisited
VALUE_DECIMALS = 3  # loggers print ranges to the millimetre or the centimetre
SPIKE_RATIO = 4.0  # a sentinel has this many times the readings of any value near it …
SPIKE_WINDOW_M = 0.5  # … within this range of it …
SPIKE_TWIN_M = 0.06  # … other than its twins this close (51.06 and 51.11 m in one log)
_MAX_TRACKED = 256  # distinct far values counted at once (the rest are noise)


@dataclasses.dataclass
class _Tally:
    readings: int = 0
    scans: int = 0
    bearings: set = dataclasses.field(default_factory=set)


class SentinelDetector:
    """Counts exact far ranges over scans and names the sentinels among them (module doc)."""

    def __init__(self) -> None:
        self.scans = 0
        self.far_readings = 0
        self._tally: dict[float, _Tally] = {}
        self._found: tuple[float, ...] = ()

    def add(self, scan: Scan) -> None:
        self.scans += 1
        far = scan.valid & (scan.ranges >= max(MIN_RANGE_M, FAR_FRACTION * scan.max_range))
        if not far.any():
            return
        idx = np.flatnonzero(far)
        values = np.round(scan.ranges[idx], VALUE_DECIMALS)
        self.far_readings += len(values)
        uniq, counts = np.unique(values, return_counts=True)
        for v, c in zip(uniq.tolist(), counts.tolist()):
            t = self._tally.get(v)
            if t is None:
                if len(self._tally) >= _MAX_TRACKED:
                    continue
                t = self._tally[v] = _Tally()
            t.readings += c
            t.scans += 1
            if len(t.bearings) < MIN_BEARINGS:
                t.bearings.update(idx[values == v].tolist()[:MIN_BEARINGS])
        if len(self._tally) >= _MAX_TRACKED:
            # Keep the values that recur; one-off far readings make room.
            keep = sorted(self._tally.items(), key=lambda kv: -kv[1].readings)[: _MAX_TRACKED // 2]
            self._tally = dict(keep)

    def sentinels(self) -> tuple[float, ...]:
        """The sentinels found so far (once found, a value stays one)."""
        if self.scans >= MIN_SCANS:
            found = set(self._found)
            for v, t in self._tally.items():
                if (
                    len(t.bearings) >= MIN_BEARINGS
                    and t.readings >= MIN_SHARE * self.far_readings
                    and t.scans >= MIN_SCAN_SHARE * self.scans
                    and t.readings >= SPIKE_RATIO * self._neighbours(v)
                ):
                    found.add(v)
            self._found = tuple(sorted(found))
        return self._found

    def _neighbours(self, v: float) -> int:
        """The most readings of any other value within SPIKE_WINDOW_M of ``v``
        (values within SPIKE_TWIN_M are its twins: 51.14 beside 51.15). A log
        that quantises ranges (edmonton: 5 cm steps) repeats every value at
        many bearings; a sentinel stands out from the values around it."""
        return max(
            (t.readings for u, t in self._tally.items() if SPIKE_TWIN_M < abs(u - v) <= SPIKE_WINDOW_M), default=0
        )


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
        """The sentinels of the whole log (one pass; for ``info``)."""
        detector = SentinelDetector()
        it = iter(self._reader)
        try:
            for scan in it:
                detector.add(scan)
        finally:
            with contextlib.suppress(Exception):
                it.close()  # a generator: release the file now
        return detector.sentinels()

    def __iter__(self) -> Iterator[Scan]:
        self.sentinel_beams = self.beyond_physical_max = 0
        self.sentinels = ()
        it = map(self._checked, iter(self._reader))
        if not self.detect_sentinels:
            yield from map(self._convert, it)
            return
        detector = SentinelDetector()
        held: list[Scan] = []
        for scan in it:
            detector.add(scan)
            if held is not None:
                held.append(scan)
                if len(held) < WARMUP_SCANS:
                    continue
                self.sentinels = detector.sentinels()
                yield from map(self._convert, held)
                held = None
                continue
            if detector.scans % WARMUP_SCANS == 0:
                self.sentinels = detector.sentinels()
            yield self._convert(scan)
        if held:  # a log shorter than the warm-up
            self.sentinels = detector.sentinels()
            yield from map(self._convert, held)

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
        sentinel = (
            np.isin(np.round(r, VALUE_DECIMALS), self.sentinels) & scan.valid if self.sentinels else np.zeros(len(r), dtype=bool)
        )
        self.beyond_physical_max += int(np.count_nonzero(beyond))
        self.sentinel_beams += int(np.count_nonzero(sentinel))
        too_far_max = cap is not None and scan.max_range > cap
        if not (beyond.any() or sentinel.any() or too_far_max):
            return scan
        gone = beyond | sentinel
        return dataclasses.replace(
            scan, valid=scan.valid & ~gone, no_return=scan.no_return | gone,
            max_range=min(scan.max_range, cap) if cap is not None else scan.max_range)
