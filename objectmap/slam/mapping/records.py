"""What the SLAM stage keeps as it goes: stage timings, counters, the local map's keyframes, every scan's pose."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class StageTimes:
    """Seconds spent per SLAM stage (the counters `--profile` and the bench use)."""

    matching: float = 0.0
    graph: float = 0.0
    loop_closure: float = 0.0
    grid: float = 0.0
    labelling: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class SlamCounts:
    scans: int = 0
    keyframes: int = 0
    matches_failed: int = 0
    matches_degenerate: int = 0
    wide_searches: int = 0  # scans whose guesses all failed and were searched wide
    loop_matches: int = 0
    loop_candidates_uninformative: int = 0  # skipped: the graph already knew the pair (informative_sigma_*)
    loop_matches_deferred: int = 0  # candidate matches carried over to a later keyframe's budget
    loop_searches_blind: int = 0  # keyframes not searched for closures: the map was blind (grid.local)
    grid_updates_skipped: int = 0  # scans not inserted into the grid: their match failed
    loop_closures: int = 0
    grid_recompositions: int = 0
    readings_static: int = 0
    readings_dynamic: int = 0
    readings_unlabelled: int = 0
    scans_labelled_by_map: int = 0
    scans_labelled_by_local_grid: int = 0  # grid.local: the map was blind (or local mode was forced)


@dataclass
class _Keyframe:
    key: int
    stamp: float
    points: np.ndarray  # thinned, sensor frame
    submap: int


@dataclass
class _Trajectory:
    """Every scan as (stamp, keyframe key, pose relative to it)."""

    stamps: list[float] = field(default_factory=list)
    keys: list[int] = field(default_factory=list)
    relative: list[tuple[float, float, float]] = field(default_factory=list)
