"""What a tracker is and what it leaves behind: live trackers, finished tracks, why they ended."""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from objectmap.objects.shape import d_D as shape_d_D
from objectmap.objects.smoothing import ConstantVelocityFilter
from objectmap.objects.tracking.movers import _FEATURE_HISTORY
from objectmap.types import Claim, Snapshot, TrackingStep, TrackObservation


# ------------------------------------------------------------------- results
class EndReason(str, enum.Enum):
    MISSED = "missed"  # more than missing_frames_tolerated frames without a successor
    MERGE = "merge"  # its successor was claimed by another tracker too
    SPLIT = "split"  # two successors not clearly separated
    CLOSED = "closed"  # still live when tracking was closed (end of the log)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FinishedTrack:
    """The whole history of one ended tracker, frame by frame.

    Frame ``i`` is ``stamps[i]``/``scan_indices[i]``; ``snapshots[i]`` is
    T_k(t_i) or None for a tolerated missing frame. The history runs from the
    starting snapshot to the last snapshot (trailing misses are dropped: the
    tracker's domain ended there). ``filtered`` holds the online Kalman
    states [x, y, vx, vy] (None without a filter) and ``smoothed`` the
    offline RTS-smoothed ones (with ``smoothing.enabled`` and
    ``rts_offline``).
    """

    track_id: int
    stamps: np.ndarray
    scan_indices: np.ndarray
    snapshots: tuple[Snapshot | None, ...]
    moving: np.ndarray
    filtered: np.ndarray | None
    smoothed: np.ndarray | None
    end_reason: EndReason
    end_stamp: float

    @property
    def centres(self) -> np.ndarray:
        """(n, 2) raw snapshot centres, NaN rows for missed frames."""
        out = np.full((len(self.snapshots), 2), np.nan)
        for i, s in enumerate(self.snapshots):
            if s is not None:
                out[i] = s.centre
        return out

    @property
    def num_snapshots(self) -> int:
        return sum(s is not None for s in self.snapshots)

    @property
    def start_stamp(self) -> float:
        return float(self.stamps[0])


class Tracking(Protocol):
    """What the pipeline needs of a tracker, whichever variant."""

    name: str

    def step(self, snapshots: tuple[Snapshot, ...], stamp: float, scan_index: int, hold: bool = False,
             sees_through=None) -> TrackingStep: ...

    def active(self) -> tuple[TrackObservation, ...]: ...

    def claims(self, stamp: float, margin_m: float) -> tuple[Claim, ...]: ...

    def others(self) -> np.ndarray: ...

    def finished(self) -> list[FinishedTrack]: ...

    def close(self) -> tuple[int, ...]: ...


# ------------------------------------------------------------------ trackers
class _Tracker:
    """Mutable state of one live tracker T_k (internal to this module)."""

    __slots__ = (
        "age",
        "features",
        "filter",
        "filter_stamp",
        "h_indices",
        "h_moving",
        "h_snapshots",
        "h_stamps",
        "h_states",
        "id",
        "last",
        "missed",
        "mover",
        "proven",
        "moving",
        "moving_run",
        "speed",
        "start_pos",
        "start_stamp",
        "extent",
        "travel",
        "velocity",
        "window",
    )

    def __init__(self, track_id: int, snapshot: Snapshot, stamp: float, flt: ConstantVelocityFilter | None):
        self.id = track_id
        self.last = snapshot  # T_k at its latest frame with a snapshot
        self.missed = 0  # consecutive missed frames
        self.age = 0  # frames since the tracker started
        self.filter = flt
        self.filter_stamp = stamp
        self.window: deque[tuple[float, np.ndarray, np.ndarray]] = deque()  # (stamp, position, snapshot points)
        self.moving = False
        self.moving_run = 0  # consecutive frames moving, up to now
        self.mover = False  # confirmed mover: stays one until the track ends
        # Born at first sight, a tracker has no evidence of free space around it yet: it may not be
        # confirmed a mover until it has shown some (MOTION_EVIDENCE).
        self.proven = not snapshot.first_sight
        self.extent = 0.0  # a mover's radius when confirmed (median of recent snapshots): what its claims may span
        self.start_stamp = stamp
        self.start_pos: np.ndarray | None = None
        self.travel = 0.0  # farthest distance from start_pos so far
        self.speed = 0.0  # displacement over the moving window / its duration
        self.velocity = np.zeros(2)  # the same as a vector (m/s), what a claim predicts with
        self.features: deque[tuple[float, float]] = deque(maxlen=_FEATURE_HISTORY)
        self.h_stamps: list[float] = []
        self.h_indices: list[int] = []
        self.h_snapshots: list[Snapshot | None] = []
        self.h_moving: list[bool] = []
        self.h_states: list[np.ndarray] = []

    def update_moving(
        self, stamp: float, position: np.ndarray, window_s: float, threshold_m: float,
        displaced: tuple[float, float, bool] | None = None, min_straightness: float = 0.0,
    ) -> None:
        """Moving ⇔ displacement since the newest sample at or before ``stamp − window_s`` exceeds the threshold
        (and, with ``displaced = (ε, δ_M, both_ways)``, d_D(last snapshot, that sample's snapshot) > δ_M, and
        with ``both_ways`` also d_D(that sample's snapshot, last snapshot) > δ_M; and at least
        ``min_straightness`` times the path from that sample to now).

        The deque keeps one sample at or before the window start and the ones
        after it, so it holds about window × frame rate entries; each sample
        keeps the snapshot points current then (the last snapshot's, through
        missed frames), shared with the snapshot, not copied.
        """
        w = self.window
        w.append((stamp, position, self.last.points))
        cutoff = stamp - window_s
        while len(w) >= 2 and w[1][0] <= cutoff:
            w.popleft()
        ref_stamp, ref, ref_points = w[0]
        shift = math.hypot(position[0] - ref[0], position[1] - ref[1])
        self.velocity = (np.asarray(position) - ref) / (stamp - ref_stamp) if stamp > ref_stamp else np.zeros(2)
        self.speed = shift / (stamp - ref_stamp) if stamp > ref_stamp else 0.0
        self.moving = shift > threshold_m
        if self.moving and min_straightness > 0.0:
            xy = np.array([s[1] for s in w])
            path = float(np.hypot(*np.diff(xy, axis=0).T).sum())
            self.moving = shift >= min_straightness * path
        if self.moving and displaced is not None:
            epsilon_m, delta_M, both_ways = displaced
            self.moving = shape_d_D(self.last.points, ref_points, epsilon_m) > delta_M
            if self.moving and both_ways:
                self.moving = shape_d_D(ref_points, self.last.points, epsilon_m) > delta_M

    def record(self, stamp: float, scan_index: int, snapshot: Snapshot | None) -> None:
        self.h_stamps.append(stamp)
        self.h_indices.append(scan_index)
        self.h_snapshots.append(snapshot)
        self.h_moving.append(self.moving)
        if self.filter is not None:
            self.h_states.append(self.filter.state)
