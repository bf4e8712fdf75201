"""No-return sentinels: a fixed range that means "nothing came back".

Some drivers and converters write a no-return beam not as the laser's
maximum range but as a fixed value below it: 32.767 m (the int16 maximum in
millimetres, some SICK drivers), 50 m or 51.15 m (corrected CARMEN logs of
ACES, Acapulco, Edmonton) while the header says 81.91 m. Read as returns,
they are a ring of phantom wall at one exact range that travels with the
robot: the scan matcher is pulled towards "did not move", and the grid gets
walls in open space.

A real surface does not do that. Seen from a moving robot, one surface gives
a spread of ranges; seen from a still one, the same exact range comes back,
but only at the few bearings that surface covers. A sentinel is the same
exact value at many bearings in many scans. So a value ``v`` is a sentinel
once, over the scans seen so far, it is

* far: ``v ≥ FAR_FRACTION · max_range``;
* repeated at many bearings: at least :data:`MIN_BEARINGS` distinct beam
  indices, and at least :data:`MIN_SHARE` of all far readings;
* common across scans: in at least :data:`MIN_SCAN_SHARE` of the scans
  seen (at least :data:`MIN_SCANS`).

Detection streams: :class:`SentinelFilter` holds back the first
:data:`WARMUP_SCANS` scans, decides, and from then on keeps counting, so a
sentinel that shows up later in the log is still found (its earlier scans
are not revisited). Beams reading a sentinel (to the log's printed
precision, :data:`VALUE_DECIMALS`) become no-return beams, exactly like a
max-range reading.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from objectmap.types import Scan

FAR_FRACTION = 0.3
MIN_BEARINGS = 8
MIN_SHARE = 0.02
MIN_SCAN_SHARE = 0.1
MIN_SCANS = 10
WARMUP_SCANS = 60
VALUE_DECIMALS = 3  # loggers print ranges to the millimetre or the centimetre
_MAX_TRACKED = 256  # distinct far values counted at once (the rest are noise)


@dataclass
class _Tally:
    readings: int = 0
    scans: int = 0
    bearings: set[int] = field(default_factory=set)


class SentinelDetector:
    """Counts exact far ranges over scans and names the sentinels among them."""

    def __init__(self) -> None:
        self.scans = 0
        self.far_readings = 0
        self._tally: dict[float, _Tally] = {}
        self.sentinels: tuple[float, ...] = ()
        self.beams_converted = 0

    def observe(self, scan: Scan) -> None:
        self.scans += 1
        r = scan.ranges
        far = scan.valid & (r >= FAR_FRACTION * scan.max_range)
        if not far.any():
            return
        idx = np.flatnonzero(far)
        values = np.round(r[idx], VALUE_DECIMALS)
        self.far_readings += len(values)
        uniq, first, counts = np.unique(values, return_index=True, return_counts=True)
        for v, k, c in zip(uniq.tolist(), first.tolist(), counts.tolist()):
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

    def decide(self) -> tuple[float, ...]:
        if self.scans < MIN_SCANS:
            return self.sentinels
        found = set(self.sentinels)
        for v, t in self._tally.items():
            if (
                len(t.bearings) >= MIN_BEARINGS
                and t.readings >= MIN_SHARE * self.far_readings
                and t.scans >= MIN_SCAN_SHARE * self.scans
            ):
                found.add(v)
        self.sentinels = tuple(sorted(found))
        return self.sentinels

    def apply(self, scan: Scan) -> Scan:
        """``scan`` with its sentinel readings turned into no-return beams."""
        if not self.sentinels:
            return scan
        hit = scan.valid & np.isin(np.round(scan.ranges, VALUE_DECIMALS), self.sentinels)
        n = int(hit.sum())
        if not n:
            return scan
        self.beams_converted += n
        return dataclasses.replace(scan, valid=scan.valid & ~hit, no_return=scan.no_return | hit)

    def report(self) -> dict:
        """For run.json and ``objectmap info``."""
        return {"values_m": list(self.sentinels), "beams": self.beams_converted}


class SentinelFilter:
    """Wraps a reader: its scans with no-return sentinels detected and
    turned into no-return beams (module docstring)."""

    def __init__(self, reader) -> None:
        self._reader = reader
        self.detector = SentinelDetector()

    def __iter__(self) -> Iterator[Scan]:
        det = self.detector
        held: list[Scan] = []
        for scan in self._reader:
            det.observe(scan)
            if det.scans <= WARMUP_SCANS:
                held.append(scan)
                if det.scans == WARMUP_SCANS:
                    det.decide()
                    yield from (det.apply(s) for s in held)
                    held.clear()
                continue
            if det.scans % WARMUP_SCANS == 0:
                det.decide()
            yield det.apply(scan)
        if held:  # a log shorter than the warm-up
            det.decide()
            yield from (det.apply(s) for s in held)
