"""The one loop used offline and live: scan → SLAM → objects.

>>> from objectmap import Pipeline, open_log
>>> pipe = Pipeline()                                     # doctest: +SKIP
>>> with open_log("tests/data/mit-csail-head.clf.gz") as log:
...     for result in pipe.run(log):
...         print(result.localized.pose, len(result.tracks))
>>> pipe.finish()
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from objectmap.config import Config
from objectmap.slam.mapping import Slam
from objectmap.types import LocalizedScan, Scan, TrackStatus


@dataclass(frozen=True, eq=False)
class StepResult:
    """Everything the pipeline learnt from one scan."""

    localized: LocalizedScan
    tracks: tuple[TrackStatus, ...] = ()
    objects: object | None = None  # the objects stage's own per-scan result, when it runs

    @property
    def stamp(self) -> float:
        return self.localized.scan.stamp


class Pipeline:
    """SLAM and (when enabled) the object stages, one scan at a time.

    The same object serves a recorded log (``run``) and a live sensor
    (``step`` per scan as it arrives); ``finish`` runs the final optimisation.
    """

    def __init__(self, config: Config | None = None, *, categories=None) -> None:
        self.config = config or Config()
        self.slam = Slam(self.config.slam, self.config.grid)
        self.objects = None
        if self.config.objects.enabled:
            from objectmap.objects import ObjectDiscovery

            self.objects = ObjectDiscovery(
                self.config.objects,
                poses=self.slam,
                categories=categories,
                no_return_free_m=self.config.grid.max_range_clear_m,
            )
        self.stage_seconds: dict[str, float] = {"slam": 0.0, "objects": 0.0}
        self.scans = 0

    def step(self, scan: Scan) -> StepResult:
        t0 = time.perf_counter()
        localized = self.slam.step(scan)
        t1 = time.perf_counter()
        self.stage_seconds["slam"] += t1 - t0
        self.scans += 1
        if self.objects is None:
            return StepResult(localized)
        found = self.objects.step(localized)
        self.stage_seconds["objects"] += time.perf_counter() - t1
        return StepResult(localized, found.tracks, found)

    def run(self, scans: Iterable[Scan]) -> Iterator[StepResult]:
        for scan in scans:
            yield self.step(scan)

    def finish(self) -> None:
        t0 = time.perf_counter()
        self.slam.finish()
        self.stage_seconds["slam"] += time.perf_counter() - t0
        if self.objects is not None:
            t0 = time.perf_counter()
            self.objects.finish()
            self.stage_seconds["objects"] += time.perf_counter() - t0

    def timings(self) -> dict[str, float]:
        """Seconds per stage, SLAM broken down into its parts."""
        out = {f"slam.{k}": v for k, v in self.slam.times.as_dict().items()}
        if self.objects is not None:
            out.update({f"objects.{k}": v for k, v in self.objects.times.items()})
        out.update({k: v for k, v in self.stage_seconds.items()})
        return out
