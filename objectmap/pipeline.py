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

import numpy as np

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

    @property
    def labels(self) -> np.ndarray:
        """Each reading's :class:`~objectmap.types.ReadingLabel` as the object
        stages left it (readings in an object's snapshot are dynamic, a claimed
        one or a first sight whose tracker has shown motion), or the grid's
        labels without them."""
        return self.localized.labels if self.objects is None else self.objects.labels


class Pipeline:
    """SLAM and (when enabled) the object stages, one scan at a time.

    The same object serves a recorded log (``run``) and a live sensor
    (``step`` per scan as it arrives); ``finish`` runs the final optimisation.
    """

    def __init__(self, config: Config | None = None, *, categories=None, slam=None, known=None) -> None:
        self.config = config or Config()
        # ``slam``: a SLAM stage that starts from an earlier session (objectmap.lifelong); ``known``: that
        # session's object library (objectmap.objects.changes), whose categories are ``categories``
        self.slam = slam if slam is not None else Slam(self.config.slam, self.config.grid)
        self.objects = None
        if self.config.objects.enabled:
            from objectmap.objects import ObjectDiscovery

            self.objects = ObjectDiscovery(
                self.config.objects,
                poses=self.slam,
                categories=categories,
                no_return_free_m=self.config.grid.max_range_clear_m,
                known=known,
            )
        self.stage_seconds: dict[str, float] = {"slam": 0.0, "objects": 0.0}
        self.scans = 0

    def step(self, scan: Scan) -> StepResult:
        """SLAM localizes and labels the scan, the object stages individuate
        and track, then SLAM maps the scan without the movers' readings."""
        t0 = time.perf_counter()
        localized = self.slam.localize(scan)
        t1 = time.perf_counter()
        self.scans += 1
        found = self.objects.step(localized) if self.objects is not None else None
        t2 = time.perf_counter()
        self.slam.integrate(localized, None if found is None else found.keep_out)
        self.stage_seconds["slam"] += (t1 - t0) + (time.perf_counter() - t2)
        if found is None:
            return StepResult(localized)
        self.stage_seconds["objects"] += t2 - t1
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
