"""The shape model of one tracked object (Modayil & Kuipers, §Image Description).

The **shape model** of a tracked object is a subset of its snapshots, each
with the bearing from which it was seen, measured from the model's minimax
centre; it is **complete** when each of ``pose_buckets`` equal sectors holds
one (paper footnote 3: six 60° buckets). This module holds the data and its
caches (KD-trees, the enclosing circle, the standard shape image), and
:class:`ModelStatus`, a model as a frame left it; what happens to it frame
by frame is :mod:`objectmap.objects.shape`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from objectmap.geometry import as_points, pca_normals
from objectmap.objects.dissimilarity import PointGroups, d_D_to_each, saturated
from objectmap.objects.image import minimum_enclosing_circle, standard_shape_image
from objectmap.types import Pose, Snapshot, wrap_angle

@dataclass(eq=False)
class ModelSnapshot:
    """One snapshot in a shape model, with what alignment needs.

    ``pose`` is the sensor pose the snapshot was projected with (from SLAM,
    or, without it, a frame at the viewpoint) and ``local`` its points in
    that frame, so ``points = aligned_pose ∘ local``.
    """

    uid: int
    snapshot: Snapshot
    pose: Pose
    local: np.ndarray
    slam_points: np.ndarray
    prior_cov: np.ndarray
    points: np.ndarray
    position_var_m2: float = 0.0  # SLAM's positional variance at the snapshot (0: unknown)
    aligned: Pose | None = None  # the refined sensor pose (None: not aligned)
    refined: bool = False  # `aligned` came from the graph (not carried over from a neighbour)
    bearing: float = float("nan")  # viewpoint − model centre when added, radians
    _tree: cKDTree | None = field(default=None, repr=False)
    _normals: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _hull: np.ndarray | None = field(default=None, repr=False)
    _points_tree: cKDTree | None = field(default=None, repr=False)

    @property
    def viewpoint(self) -> np.ndarray:
        return self.snapshot.viewpoint

    def hull(self) -> np.ndarray:
        """Convex-hull vertices of `points` (all points when degenerate).

        `points` only ever move rigidly (re-projection, alignment), which
        keeps the hull's vertex set, so the indices are computed once.
        """
        if self._hull is None:
            try:
                self._hull = ConvexHull(self.local).vertices if len(self.local) > 3 else np.arange(len(self.local))
            except QhullError:
                self._hull = np.arange(len(self.local))
        return self.points[self._hull]

    def tree(self) -> cKDTree:
        """KD-tree of `points`, kept until they move."""
        if self._points_tree is None:
            self._points_tree = cKDTree(self.points)
        return self._points_tree

    def place(self, aligned: Pose | None, refined: bool = True) -> None:
        """Put the points at the refined sensor pose (None: at the SLAM pose)."""
        self.aligned = aligned
        self.refined = refined and aligned is not None
        self.points = self.slam_points if aligned is None else aligned.transform(self.local)
        self._points_tree = None

    def slam_tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.slam_points)
        return self._tree

    def slam_normals(self) -> tuple[np.ndarray, np.ndarray]:
        if self._normals is None:
            self._normals = pca_normals(self.slam_points, self.slam_tree())
        return self._normals

    def reproject(self, pose: Pose, prior_cov: np.ndarray, position_var_m2: float) -> None:
        """Follow SLAM to a new sensor pose, keeping any alignment correction.

        The refinement found by the graph is kept in the sensor frame
        (aligned = pose ∘ (old pose⁻¹ ∘ old aligned)), which is exact when the
        model's snapshots move together; the caller re-aligns when they moved
        relative to each other.
        """
        correction = None if self.aligned is None else self.pose.between(self.aligned)
        self.pose = pose
        self.prior_cov = prior_cov
        self.position_var_m2 = position_var_m2
        self.slam_points = pose.transform(self.local)
        self._tree = None
        self._normals = None
        self.place(None if correction is None else pose.compose(correction), self.refined)


class ShapeModel:
    """A subset of one tracker's snapshots (map frame) and their bearings."""

    def __init__(self, pose_buckets: int = 6) -> None:
        if pose_buckets < 1:
            raise ValueError(f"pose_buckets must be ≥ 1, got {pose_buckets}")
        self.pose_buckets = pose_buckets
        self.entries: list[ModelSnapshot] = []
        self.version = 0  # bumped whenever the entries or their points change
        self._groups: PointGroups | None = None
        self._circle: tuple[np.ndarray, float] | None = None
        self._hull: np.ndarray | None = None
        self._pending: list[ModelSnapshot] = []
        self._counts: np.ndarray | None = None
        self._image: tuple[int, float, object] | None = None
        self._arrays: tuple | None = None
        self._var: tuple[int, np.ndarray] | None = None
        self._keys: tuple[int, tuple[int, ...]] | None = None
        self.key_poses: dict[int, tuple[float, float, float]] = {}  # keyframe poses at the last re-projection check
        self._mean: tuple[int, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.entries)

    def changed(self) -> None:
        """Forget cached trees/centre/counts after the entries or their points changed."""
        self._groups = None
        self._circle = None
        self._hull = None  # model hull vertices (+ `_pending` entries' points), for the centre
        self._pending: list[ModelSnapshot] = []
        self._counts = None
        self.version += 1

    def add(self, entry: ModelSnapshot) -> None:
        """Add a snapshot and record the bearing it was seen from.

        The bearing is measured once, from the minimax centre of the model
        including the new snapshot, and kept: re-measuring it as the centre
        drifts would move snapshots near a sector edge between buckets and
        make completeness flicker.
        """
        circle, hull = self._circle, self._hull
        self.entries.append(entry)
        self.changed()
        if hull is not None:
            self._pending.append(entry)
            self._hull = hull
        if circle is not None:
            # The enclosing circle of a superset is the same circle when the
            # new points all lie inside it: only a snapshot poking out of it
            # costs a new one.
            centre, radius = circle
            pts = entry.points
            if np.all(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) <= radius * (1.0 + 1e-9) + 1e-12):
                self._circle = circle
        v = np.asarray(entry.viewpoint, dtype=np.float64) - self.centre()
        entry.bearing = math.atan2(v[1], v[0])

    def remove(self, drop: np.ndarray) -> None:
        self.entries = [e for e, d in zip(self.entries, drop, strict=True) if not d]
        self.changed()

    def clear(self) -> None:
        self.entries = []
        self.changed()

    @property
    def groups(self) -> PointGroups:
        if self._groups is None:
            self._groups = PointGroups([e.points for e in self.entries], checked=True)
        return self._groups

    @property
    def snapshots(self) -> tuple[Snapshot, ...]:
        return tuple(e.snapshot for e in self.entries)

    def snapshot_points(self) -> tuple[np.ndarray, ...]:
        """Each model snapshot's points, map frame (aligned when enabled)."""
        return tuple(e.points for e in self.entries)

    def points(self) -> np.ndarray:
        return np.concatenate(self.snapshot_points()) if self.entries else np.empty((0, 2))

    def centre(self) -> np.ndarray:
        """The minimax centre of the model points (robust to uneven sampling).

        Only points on the hull of the model can touch the enclosing circle,
        and those lie on the hulls of the single snapshots, so the circle is
        found from the (cached) per-snapshot hull vertices.
        """
        if not self.entries:
            raise ValueError("ShapeModel.centre: the model is empty")
        if self._circle is None:
            if self._hull is None:
                self._hull = np.concatenate([e.hull() for e in self.entries])
            elif self._pending:
                self._hull = np.concatenate([self._hull] + [e.points for e in self._pending])
            self._pending = []
            hull = self._hull
            if len(hull) > 3:
                try:
                    hull = hull[ConvexHull(hull).vertices]
                except QhullError:
                    hull = None  # degenerate: let the circle handle it
            if hull is None:
                self._circle = minimum_enclosing_circle(self._hull)
            else:
                self._hull = hull
                self._circle = minimum_enclosing_circle(hull, on_hull=True)
        return self._circle[0]

    def standard_image(self, entropy_bins_m: float):
        """The model's standard shape image, kept until the model changes."""
        if self._image is None or self._image[:2] != (self.version, entropy_bins_m):
            self._image = (self.version, entropy_bins_m, standard_shape_image(self.snapshot_points(), entropy_bins_m))
        return self._image[2]

    def bearings(self) -> np.ndarray:
        """Recorded angle of (viewpoint − model centre) per snapshot, in [−π, π)."""
        return wrap_angle(np.array([e.bearing for e in self.entries], dtype=np.float64))

    def buckets(self) -> np.ndarray:
        """Sector index of each snapshot's bearing; sector k spans [k, k+1)·360°/B from +x."""
        width = 2.0 * math.pi / self.pose_buckets
        return (np.floor((self.bearings() % (2.0 * math.pi)) / width).astype(np.int64)) % self.pose_buckets

    def bucket_of(self, viewpoint: np.ndarray) -> int:
        """The bearing bucket a snapshot seen from `viewpoint` would fall in."""
        v = np.asarray(viewpoint, dtype=np.float64) - self.centre()
        width = 2.0 * math.pi / self.pose_buckets
        return int((math.atan2(v[1], v[0]) % (2.0 * math.pi)) // width) % self.pose_buckets

    def min_d_D(self, new: np.ndarray, epsilon_m: float) -> float:
        """min over model snapshots m of d_D(new, m) (1 for an empty model)."""
        if not self.entries:
            return 1.0
        return float(d_D_to_each(new, self.groups, epsilon_m).min())

    def is_distinctive(self, new: np.ndarray, epsilon_m: float, delta_N: float, new_tree: cKDTree | None = None) -> bool:
        """d_D(new, m) ≥ δ_N for every model snapshot m?

        Two cheap queries decide most cases: the newest snapshot is usually
        the nearest view, so if it explains `new` (d_D < δ_N) the answer is
        no; and since the union of the model explains at least as much as
        any one snapshot, d_D(new, ∪model) ≥ δ_N means yes. Only in between
        are all snapshots scored (:func:`d_D_to_each`).
        """
        if not self.entries:
            return True
        new = as_points(new, "new")
        if float(saturated(self.entries[-1].tree(), new, epsilon_m).mean()) < delta_N:
            return False
        groups = self.groups
        if float(saturated(groups.tree, new, epsilon_m).mean()) >= delta_N:
            return True
        return bool(d_D_to_each(new, groups, epsilon_m, new_tree).min() >= delta_N)

    def pose_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(keyframe keys, keyframe-relative poses, current sensor poses) of
        the entries as arrays, for the per-frame re-projection check."""
        if self._arrays is None or self._arrays[0] != self.version:
            keys = np.array([e.snapshot.key for e in self.entries], dtype=np.int64)
            rel = np.array([e.snapshot.relative.as_array() for e in self.entries]).reshape(-1, 3)
            pose = np.array([e.pose.as_array() for e in self.entries]).reshape(-1, 3)
            self._arrays = (self.version, keys, rel, pose)
        return self._arrays[1:]

    def position_variances(self) -> np.ndarray:
        """SLAM's positional variance at each snapshot (0: unknown)."""
        if self._var is None or self._var[0] != self.version:
            self._var = (self.version, np.array([e.position_var_m2 for e in self.entries], dtype=np.float64))
        return self._var[1]

    def unique_keys(self) -> tuple[int, ...]:
        """The SLAM keyframes the snapshots hang off (negative: none)."""
        if self._keys is None or self._keys[0] != self.version:
            self._keys = (self.version, tuple(sorted({e.snapshot.key for e in self.entries if e.snapshot.key >= 0})))
        return self._keys[1]

    def mean_point(self) -> np.ndarray:
        if self._mean is None or self._mean[0] != self.version:
            self._mean = (self.version, self.groups.points.mean(axis=0))
        return self._mean[1]

    def bucket_counts(self) -> np.ndarray:
        """Snapshots per bearing bucket (cached until the model changes)."""
        if self._counts is None:
            self._counts = np.bincount(self.buckets(), minlength=self.pose_buckets)
            self._counts.flags.writeable = False
        return self._counts

    @property
    def buckets_filled(self) -> int:
        return int(np.count_nonzero(self.bucket_counts()))

    @property
    def complete(self) -> bool:
        return self.buckets_filled == self.pose_buckets


@dataclass(frozen=True, eq=False)
class ModelStatus:
    """One tracker's shape model after a frame.

    ``event`` says what this frame did: "added", "not_distinctive", "moved"
    (model discarded), "moving" (model discarded, no growth), "missed" (no
    snapshot), "frozen" (classified; model retained as is). ``dropped``
    counts model snapshots found incompatible with this scan; ``changed`` is
    true when the model's snapshots or their points changed; ``grew`` when
    the model filled a bearing bucket it did not fill before the frame
    (completing it is filling the last one), the moment categorization
    looks at it again.
    """

    track_id: int
    state: str
    event: str
    snapshots: tuple[np.ndarray, ...]
    bucket_counts: tuple[int, ...]
    complete: bool
    changed: bool
    dropped: int = 0
    category: int | None = None
    grew: bool = False

    @property
    def n_snapshots(self) -> int:
        return len(self.snapshots)

    @property
    def buckets_filled(self) -> int:
        return sum(1 for c in self.bucket_counts if c > 0)

    def points(self) -> np.ndarray:
        return np.concatenate(self.snapshots) if self.snapshots else np.empty((0, 2))
