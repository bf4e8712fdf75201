"""The world description (Modayil & Kuipers, Figure 5(d)).

The end product of the method is a symbolic description of the robot's
surroundings, made of the kinds of entity the earlier stages discovered:

* the **static environment** – the permanent cells of the occupancy grid,
  shown for reference;
* the **robot** – its pose;
* **amorphous moving objects** – movers: trackers that have been seen to
  move and have no stable shape model (no class, no complete model), with
  their trajectories (the pedestrian of Figure 5); a mover stays one while it
  stands, for as long as it is tracked;
* **classified objects** – drawn as the convex hull of their shape model
  with their category (the ATRV-Jr); a classified object keeps its place in
  the description after its tracker ends (object permanence of a known
  object that is merely out of sight);
* **other objects** – still, not (yet) classified: their current snapshot.

Everything here is plain data in, JSON-serialisable dicts out; writing files
is the caller's business. :class:`TrackHistory` accumulates what the scene
and ``objects_json`` need from the per-frame tracker output (one append per
tracker per frame).

Grid convention: ``cell_labels[row, col]`` covers
x ∈ [ox + col·res, ox + (col+1)·res), y ∈ [oy + row·res, oy + (row+1)·res)
for ``origin = (ox, oy)``. Permanent cells are exported as run-length rows
``[row, first_col, length]``, a few hundred triples for a building floor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from objectmap.geometry import readonly
from objectmap.objects.categorization import CategoryLibrary
from objectmap.objects.shape import ModelStatus
from objectmap.types import CellLabel, Pose, TrackerState, TrackingStep

DECIMALS = 4  # 0.1 mm: far below laser noise, keeps the JSON small


def track_kind(mover: bool, young: bool, category: int | None, complete: bool) -> str:
    """A track's place in the paper's ontology (Figure 5(d)), one of
    :data:`objectmap.types.TRACK_KINDS`: ``"object"`` once classified into a
    shape category, or with a stable (complete) shape model; ``"mover"`` once
    it has been seen to move (``mover``) and has no stable shape; else
    ``"unknown"`` while too young to say (``young``), ``"object"`` after."""
    if category is not None or complete:
        return "object"
    if mover:
        return "mover"
    return "unknown" if young else "object"


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def _pts(a: np.ndarray | None) -> list | None:
    return None if a is None else np.round(np.asarray(a, dtype=np.float64), DECIMALS).tolist()


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Hull vertices in counter-clockwise order (scipy/Qhull).

    Fewer than three distinct points, or collinear ones, have no 2D hull:
    the two extreme points (or the one point) stand in for it.
    """
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 2), axis=0)
    if len(p) == 0:
        return np.empty((0, 2))
    if len(p) >= 3:
        try:
            return p[ConvexHull(p).vertices]
        except QhullError:
            pass
    if len(p) == 1:
        return p
    axis = p[-1] - p[0]
    s = p @ axis
    return p[[int(np.argmin(s)), int(np.argmax(s))]]


#: Rows of the cell labels turned into runs at once (StaticEnvironment.from_labels).
_RUN_BAND_ROWS = 256


# -------------------------------------------------------------- track data
@dataclass(frozen=True, eq=False)
class TrackRecord:
    """Everything the description needs about one tracker.

    ``trajectory`` rows are (stamp, x, y); ``state`` is a TrackerState value
    (the last live one; ``ended`` says whether the tracker has ended);
    ``kind`` is the last :func:`track_kind`;
    ``shape_points`` are the shape model's points (map frame) and
    ``snapshot_points`` the most recent snapshot's. ``shape_sizes`` splits
    ``shape_points`` back into the model's snapshots, in the order they
    joined it (``np.split(shape_points, np.cumsum(shape_sizes)[:-1])``): the
    growth of a model snapshot by snapshot (Figure 3) for the price of a few
    integers, where a copy of every point would double ``objects.json``.
    """

    track_id: int
    trajectory: np.ndarray
    state: str
    moving: bool = False
    ended: bool = False
    category: int | None = None
    shape_points: np.ndarray | None = None
    snapshot_points: np.ndarray | None = None
    shape_sizes: tuple[int, ...] | None = None
    kind: str = "unknown"

    def __post_init__(self) -> None:
        t = np.asarray(self.trajectory, dtype=np.float64)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
            raise ValueError(f"TrackRecord {self.track_id}: trajectory must be a non-empty (n, 3) array of "
                             f"(stamp, x, y), got shape {t.shape}")
        object.__setattr__(self, "trajectory", readonly(t))
        for name in ("shape_points", "snapshot_points"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, readonly(np.asarray(v, dtype=np.float64).reshape(-1, 2)))
        if self.shape_sizes is not None:
            sizes = tuple(int(n) for n in self.shape_sizes)
            total = 0 if self.shape_points is None else len(self.shape_points)
            if sum(sizes) != total or any(n < 1 for n in sizes):
                raise ValueError(f"TrackRecord {self.track_id}: shape_sizes {sizes} must be positive and add up "
                                 f"to the {total} shape points")
            object.__setattr__(self, "shape_sizes", sizes)

    @property
    def first_stamp(self) -> float:
        return float(self.trajectory[0, 0])

    @property
    def last_stamp(self) -> float:
        return float(self.trajectory[-1, 0])

    @property
    def position(self) -> np.ndarray:
        return self.trajectory[-1, 1:]


@dataclass(eq=False)
class _Acc:
    rows: list = field(default_factory=list)
    state: str = TrackerState.TRACKING.value
    moving: bool = False
    ended: bool = False
    category: int | None = None
    shape: np.ndarray | None = None
    sizes: tuple[int, ...] | None = None
    snapshot: np.ndarray | None = None
    kind: str = "unknown"


class TrackHistory:
    """Accumulates tracker output frame by frame into :class:`TrackRecord` s."""

    def __init__(self) -> None:
        self._acc: dict[int, _Acc] = {}

    def update(self, tracking: TrackingStep, models: Mapping[int, ModelStatus] | None = None) -> None:
        """Record one frame: positions, moving flags, latest snapshots, and
        (optionally) the image-description stage's statuses."""
        models = models or {}
        for obs in tracking.observations:
            acc = self._acc.setdefault(obs.track_id, _Acc())
            acc.rows.append((tracking.stamp, float(obs.position[0]), float(obs.position[1])))
            acc.moving = bool(obs.moving)
            if obs.snapshot is not None:
                acc.snapshot = obs.snapshot.points
            status = models.get(obs.track_id)
            if status is not None:
                acc.state = status.state
                acc.category = status.category
                if status.snapshots:
                    acc.shape = status.points()
                    acc.sizes = tuple(len(s) for s in status.snapshots)
                elif status.category is None:
                    acc.shape = acc.sizes = None
            else:
                acc.state = (TrackerState.MOVING if obs.moving else TrackerState.TRACKING).value
            acc.kind = track_kind(obs.mover, obs.young, acc.category, status is not None and status.complete)
        for tid in tracking.ended:
            if tid in self._acc:
                self._acc[tid].ended = True

    def kind_of(self, track_id: int) -> str:
        """The tracker's kind after the latest :meth:`update` it was in."""
        acc = self._acc.get(track_id)
        return acc.kind if acc is not None else "unknown"

    def records(self) -> tuple[TrackRecord, ...]:
        return tuple(
            TrackRecord(tid, np.array(a.rows), a.state, a.moving, a.ended, a.category, a.shape, a.snapshot, a.sizes,
                        a.kind)
            for tid, a in sorted(self._acc.items())
            if a.rows
        )


# ----------------------------------------------------------------- the scene
@dataclass(frozen=True, eq=False)
class StaticEnvironment:
    """Permanent grid cells as run-length rows (see module doc)."""

    origin: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]
    runs: np.ndarray  # (k, 3) int: row, first col, length

    @classmethod
    def from_labels(cls, cell_labels: np.ndarray, origin: Sequence[float], resolution_m: float) -> StaticEnvironment:
        labels = np.asarray(cell_labels)
        if labels.ndim != 2:
            raise ValueError(f"cell_labels: expected a 2D grid, got shape {labels.shape}")
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        if len(origin) != 2:
            raise ValueError(f"origin: expected (x, y), got {origin!r}")
        h, w = labels.shape
        parts = []
        # A band of rows at a time: a campus-sized map is tens of millions of cells, and each temporary here
        # would be another array of that size.
        for top in range(0, h, _RUN_BAND_ROWS):
            occ = labels[top : top + _RUN_BAND_ROWS] == int(CellLabel.PERMANENT)
            padded = np.zeros((occ.shape[0], w + 2), dtype=np.int8)
            padded[:, 1:-1] = occ
            edges = np.diff(padded, axis=1)
            r0, c0 = np.nonzero(edges == 1)  # row-major, so starts and ends pair up
            _, c1 = np.nonzero(edges == -1)
            parts.append(np.column_stack((r0 + top, c0, c1 - c0)).astype(np.int64))
        runs = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)
        runs.flags.writeable = False
        return cls((float(origin[0]), float(origin[1])), float(resolution_m), (int(h), int(w)), runs)

    @property
    def n_cells(self) -> int:
        return int(self.runs[:, 2].sum()) if len(self.runs) else 0

    def cell_centres(self) -> np.ndarray:
        """(n, 2) map-frame centres of every permanent cell (decodes the runs)."""
        if not len(self.runs):
            return np.empty((0, 2))
        rows = np.repeat(self.runs[:, 0], self.runs[:, 2])
        offs = np.arange(self.n_cells) - np.repeat(np.cumsum(self.runs[:, 2]) - self.runs[:, 2], self.runs[:, 2])
        cols = np.repeat(self.runs[:, 1], self.runs[:, 2]) + offs
        return np.column_stack((self.origin[0] + (cols + 0.5) * self.resolution_m,
                                self.origin[1] + (rows + 0.5) * self.resolution_m))

    def to_json(self) -> dict:
        return {
            "origin": [round(self.origin[0], DECIMALS), round(self.origin[1], DECIMALS)],
            "resolution_m": self.resolution_m,
            "rows": self.shape[0],
            "cols": self.shape[1],
            "cells": self.n_cells,
            "permanent_runs": self.runs.tolist(),
        }


@dataclass(frozen=True, eq=False)
class Scene:
    """Figure 5(d) as data."""

    stamp: float | None
    robot: Pose
    static: StaticEnvironment
    moving: tuple[TrackRecord, ...]
    classified: tuple[TrackRecord, ...]
    other: tuple[TrackRecord, ...]

    def to_json(self) -> dict:
        def pos(r: TrackRecord) -> list:
            return [round(float(v), DECIMALS) for v in r.position]

        return {
            "stamp": self.stamp,
            "robot": {"x": round(self.robot.x, DECIMALS), "y": round(self.robot.y, DECIMALS),
                      "theta": round(self.robot.theta, 6)},
            "static": self.static.to_json(),
            "moving_objects": [
                {"id": r.track_id, "position": pos(r), "trajectory": _pts(r.trajectory)} for r in self.moving
            ],
            "classified_objects": [
                {"id": r.track_id, "category": r.category, "position": pos(r), "ended": r.ended,
                 "hull": _pts(convex_hull(r.shape_points if r.shape_points is not None else r.position[None]))}
                for r in self.classified
            ],
            "other_objects": [
                {"id": r.track_id, "state": r.state, "position": pos(r),
                 "snapshot": _pts(r.snapshot_points if r.snapshot_points is not None else r.position[None])}
                for r in self.other
            ],
        }


def build_scene(cell_labels: np.ndarray, origin: Sequence[float], resolution_m: float, robot_pose: Pose,
                tracks: Sequence[TrackRecord], stamp: float | None = None) -> Scene:
    """Sort trackers into the description's kinds of entity (see module doc).

    Classified: has a category (ended or not). Moving: live movers (or
    moving now), no category. Other: live, the rest, no category. Ended
    unclassified trackers are history only (see :func:`objects_json`).
    """
    static = StaticEnvironment.from_labels(cell_labels, origin, resolution_m)
    classified = tuple(r for r in tracks if r.category is not None)
    live = [r for r in tracks if r.category is None and not r.ended]
    moving = tuple(r for r in live if r.moving or r.kind == "mover")
    return Scene(stamp, robot_pose, static, moving, classified, tuple(r for r in live if r not in moving))


def objects_json(tracks: Sequence[TrackRecord]) -> dict:
    """Every tracker ever: lifetime, trajectory, final state, class, shape model
    (``shape_snapshot_sizes``: how many of its points each model snapshot holds,
    see :class:`TrackRecord`)."""
    return {
        "objects": [
            {
                "id": r.track_id,
                "first_stamp": r.first_stamp,
                "last_stamp": r.last_stamp,
                "state": TrackerState.ENDED.value if r.ended else r.state,
                "last_state": r.state,
                "moving": r.moving,
                "kind": r.kind,
                "category": r.category,
                "trajectory": _pts(r.trajectory),
                "shape_model": _pts(r.shape_points),
                "shape_snapshot_sizes": None if r.shape_sizes is None else list(r.shape_sizes),
            }
            for r in tracks
        ]
    }


def categories_json(library: CategoryLibrary) -> dict:
    """Each category's standard shape image (canonical frame), hull and members."""
    out = []
    for c in library.categories:
        entry = {"id": c.id, "members": list(c.members), **c.image.to_json(DECIMALS)}
        entry["hull"] = _pts(convex_hull(c.image.points()))
        out.append(entry)
    return {"epsilon_m": library.epsilon_m, "delta_C": library.cfg.delta_C, "categories": out}
