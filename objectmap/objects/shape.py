"""Shape models of still objects (Modayil & Kuipers, §Image Description).

The **shape model** of a tracked object is a subset of its snapshots. All
decisions about it go through one asymmetric dissimilarity of point sets,

    d_D(S_new, S_old) = 1/|S_new| Σ_{s ∈ S_new} min(1, min_{t ∈ S_old} ‖s − t‖ / ε),

the mean, over the new points, of how far each is from the old set, in units
of ε and saturated at 1: the fraction of S_new that S_old does not explain,
softened near ε. It is asymmetric on purpose: a small snapshot inside a big
one is fully explained (d_D = 0) while the converse is not.

Each frame, for a tracker that is not moving and has a snapshot:

* **moved** – d_D(this snapshot, the tracker's previous one) > δ_M: the object
  was displaced, the model (map frame) is stale and is discarded;
* **distinctive** – otherwise, d_D(snapshot, m) ≥ δ_N for *every* model
  snapshot m: it shows something new and is added. A snapshot seen from a
  bearing bucket that holds no model snapshot yet is added too: without it a
  side that looks like one already seen (the long face of a box, seen
  square-on after obliquely) would leave its bucket empty forever and the
  model could never become complete;
* **incompatible** – finally every model snapshot is checked against the
  current scan and dropped if the scan sees through more than δ_N of its
  points, i.e. observes free space where they were (:class:`FreeSpace`;
  the tolerance is ε widened by the pose uncertainty, see
  :meth:`ImageDescription._drop_incompatible`).

A moving tracker discards its model too (a map-frame model of a displaced
object is wrong) and never grows one; a classified tracker's model is frozen
(paper: it "retains this classification and the corresponding shape model even
when perception is difficult") and kept after the tracker ends.

The model records the bearing from which each snapshot was seen, measured
from the model's minimax centre, and is **complete** when each of
``pose_buckets`` equal sectors holds one (paper footnote 3: six 60° buckets).

**Alignment with SLAM** (``align_with_slam``): a snapshot is stored in its
sensor frame with the SLAM keyframe it hangs off, so its map points are
re-derived as keyframe_pose(key) ∘ relative ∘ points_sensor whenever SLAM
moves that keyframe (loop closures sharpen models built earlier). The
remaining misalignment between snapshots is then estimated by pairwise ICP
and fused in a small GTSAM graph; see :func:`align_snapshots`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import gtsam
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from objectmap.config import ShapeConfig
from objectmap.objects.image import as_points, minimum_enclosing_circle, standard_shape_image
from objectmap.types import (
    LocalizedScan,
    Pose,
    Snapshot,
    TrackerState,
    TrackingStep,
    wrap_angle,
)

# Prior on a snapshot pose when SLAM gives no marginal covariance.
FALLBACK_SIGMA_XY_M = 0.05
FALLBACK_SIGMA_THETA_DEG = 2.0
# ICP: correspondences within ICP_GATE_EPSILONS·ε count; a pair needs this much overlap.
ICP_ITERATIONS = 12
ICP_GATE_EPSILONS = (2.0, 1.0)
ICP_MIN_INLIERS = 6
ICP_MIN_OVERLAP = 0.3
# Laser residuals of neighbouring beams are correlated, so the textbook
# covariance σ²(JᵀJ)⁻¹ is inflated (on σ) by this factor.
ICP_SIGMA_INFLATION = 3.0
ICP_SIGMA_FLOOR_M = 0.003
# A target point is on a line when its neighbourhood's eigenvalue ratio is below this.
ICP_MAX_EIGEN_RATIO = 0.1
# A pair whose ICP correction is this improbable under the two priors
# (χ² with 3 dof at 99 %) is a false match, e.g. a box face matched to another face.
ICP_GATE_CHI2 = 11.34
# Each snapshot is paired with this many bearing neighbours on either side.
ALIGN_NEIGHBOURS = 2
# A SLAM pose that moved less than this is treated as unchanged.
# iSAM2 nudges every keyframe by fractions of a millimetre on each update;
# re-projecting (and re-aligning) a model for that would redo its ICP pairs
# every frame. Below these a snapshot moves less than the range noise.
POSE_EPS_M = 5e-3
POSE_EPS_RAD = 1e-3


class PoseLookup(Protocol):
    """What the object stages may ask SLAM (the facade provides it)."""

    def keyframe_pose(self, key: int) -> Pose: ...

    def keyframe_covariance(self, key: int) -> np.ndarray | None: ...


# ---------------------------------------------------------------------- d_D
def d_D(new: np.ndarray, old: np.ndarray, epsilon_m: float) -> float:
    """The paper's d_D(S_new, S_old) for (n, 2) point arrays (see module doc).

    An empty `old` explains nothing (d_D = 1); an empty `new` is an error.
    """
    new = as_points(new, "d_D new")
    old = as_points(old, "d_D old")
    if len(new) == 0:
        raise ValueError("d_D: the new snapshot has no points (|S_new| = 0)")
    if not epsilon_m > 0:
        raise ValueError(f"d_D: epsilon_m must be > 0, got {epsilon_m}")
    if len(old) == 0:
        return 1.0
    # Beyond ε the term saturates, so the search can stop there (inf ⇒ 1).
    dist, _ = cKDTree(old).query(new, k=1, distance_upper_bound=epsilon_m)
    return float(np.minimum(1.0, dist / epsilon_m).mean())


class PointGroups:
    """Several snapshots stacked into one array, with each point's group.

    Keeps a KD-tree of the union and one per group, each built on first use
    and reused until the groups change (the owner then makes a new
    PointGroups). Comparing point sets is then a handful of C-level KD-tree
    queries, one per group of the *target* side, over all points of the
    source side at once; the saturation at ε lets each search stop at ε.
    """

    def __init__(self, groups: Sequence[np.ndarray], *, checked: bool = False) -> None:
        # `checked`: the caller guarantees float (n, 2), finite, non-empty arrays.
        arrays = list(groups) if checked else [as_points(g, f"group {k}") for k, g in enumerate(groups)]
        if not checked:
            for k, g in enumerate(arrays):
                if len(g) == 0:
                    raise ValueError(f"PointGroups: group {k} has no points")
        self.groups = arrays
        self.sizes = np.array([len(g) for g in arrays], dtype=np.int64)
        self.starts = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.int64)
        self.points = np.concatenate(arrays) if arrays else np.empty((0, 2))
        self.labels = np.repeat(np.arange(len(arrays)), self.sizes)
        self._tree: cKDTree | None = None
        self._trees: list[cKDTree | None] = [None] * len(arrays)
        self._normals: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n_groups(self) -> int:
        return len(self.sizes)

    @property
    def tree(self) -> cKDTree:
        """KD-tree of all points of all groups."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface normals of the union (see :func:`surface_normals`), cached."""
        if self._normals is None:
            self._normals = surface_normals(self.points, self.tree)
        return self._normals

    def group_tree(self, k: int) -> cKDTree:
        if self._trees[k] is None:
            self._trees[k] = cKDTree(self.groups[k])
        return self._trees[k]

    def group_means(self, per_point: np.ndarray) -> np.ndarray:
        """Mean of a per-point quantity over each group."""
        return np.add.reduceat(per_point, self.starts) / self.sizes


def _saturated(tree: cKDTree, points: np.ndarray, epsilon_m: float) -> np.ndarray:
    """min(1, distance to the tree's nearest point / ε) for each point."""
    dist, _ = tree.query(points, k=1, distance_upper_bound=epsilon_m)
    return np.minimum(1.0, dist / epsilon_m)  # inf (nothing within ε) ⇒ 1


def d_D_table(a: PointGroups, b: PointGroups, epsilon_m: float) -> np.ndarray:
    """(d_D(a_i, b_j))_{ij}: one KD-tree query of all of a's points per group of b."""
    if not epsilon_m > 0:
        raise ValueError(f"epsilon_m must be > 0, got {epsilon_m}")
    out = np.empty((a.n_groups, b.n_groups))
    for j in range(b.n_groups):
        out[:, j] = a.group_means(_saturated(b.group_tree(j), a.points, epsilon_m))
    return out


def d_D_to_union(a: PointGroups, b: np.ndarray | PointGroups, epsilon_m: float) -> np.ndarray:
    """(d_D(a_i, ∪_j b_j))_i, a lower bound of min_j d_D(a_i, b_j).

    The union explains at least as much of a_i as any single b_j does
    (each point's nearest neighbour can only be nearer), so this bounds the
    per-snapshot minimum from below at the cost of one query.
    """
    tree = b.tree if isinstance(b, PointGroups) else cKDTree(as_points(b, "union"))
    return a.group_means(_saturated(tree, a.points, epsilon_m))


def d_D_to_each(new: np.ndarray, model: PointGroups, epsilon_m: float, new_tree: cKDTree | None = None) -> np.ndarray:
    """(d_D(new, m_j))_j for every group of `model`, from one range search.

    Every pair (new point, model point) closer than ε is found at once; the
    nearest partner per (new point, group) is a scatter-min, and points with
    no partner in a group saturate at 1. Good for one snapshot against one
    model (pairs stay few); a whole library is better served group by group.
    """
    new = as_points(new, "new")
    if len(new) == 0:
        raise ValueError("d_D: the new snapshot has no points (|S_new| = 0)")
    tree = new_tree if new_tree is not None else cKDTree(new)
    pairs = tree.sparse_distance_matrix(model.tree, epsilon_m, output_type="ndarray")
    best = np.ones((len(new), model.n_groups))
    np.minimum.at(best, (pairs["i"], model.labels[pairs["j"]]), pairs["v"] / epsilon_m)
    return best.mean(axis=0)


# ------------------------------------------------------------ free space
class FreeSpace:
    """How far each beam of one scan saw empty space, to test old points.

    A model point p is *seen through* when every current beam passing within
    a margin m of it, laterally, travelled more than m beyond it: then the
    space around p is now observed empty and p cannot still be there. Beams
    that hit something in front of p (the object's near side, an occluder)
    leave it unknown, so the far side of an object is never contradicted by
    a view of its near side. Demanding the whole ±m fan (and at least the two
    beams bracketing p's bearing) makes the test tolerant of beams grazing a
    silhouette and, with m ≥ ε, of the misalignments d_D already forgives.

    Valid beams are free up to their range, no-return beams up to
    ``no_return_free_m`` (or the sensor's max range, if smaller), invalid
    ones not at all. The fan minimum is a range-minimum query answered by a
    sparse table (min over power-of-two windows), built once per scan;
    360° scans wrap around.
    """

    def __init__(self, scan: LocalizedScan, no_return_free_m: float = 8.0) -> None:
        s = scan.scan
        if s.num_beams == 0:
            raise ValueError("FreeSpace: the scan has no beams")
        angles = np.asarray(s.angles, dtype=np.float64)
        order = np.argsort(angles, kind="stable")
        angles = angles[order]
        free = np.where(s.valid, s.ranges, np.where(s.no_return, min(s.max_range, no_return_free_m), -np.inf))
        free = np.nan_to_num(free[order], nan=-np.inf)
        self.pose = scan.pose
        self._a0 = float(angles[0])
        rel = angles - self._a0
        step = float(np.median(np.diff(rel))) if len(rel) > 1 else 2.0 * math.pi
        circular = rel[-1] + 1.5 * step >= 2.0 * math.pi
        pad = free if circular else np.full_like(free, -np.inf)
        self._rel = np.concatenate((rel - 2.0 * math.pi, rel, rel + 2.0 * math.pi))
        ext = np.concatenate((pad, free, pad))
        levels = [ext]
        width = 1
        while 2 * width <= len(ext):
            prev = levels[-1]
            nxt = np.full_like(prev, np.inf)
            nxt[: len(prev) - width] = np.minimum(prev[: len(prev) - width], prev[width:])
            levels.append(nxt)
            width *= 2
        self._table = np.stack(levels)

    def _fan_min(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        length = hi - lo + 1
        k = np.floor(np.log2(length)).astype(np.int64)
        return np.minimum(self._table[k, lo], self._table[k, hi - (1 << k) + 1])

    def seen_through(self, points: np.ndarray, margin_m: float | np.ndarray) -> np.ndarray:
        """Boolean per map-frame point: the current scan sees through it.

        `margin_m` (a scalar or one per point) is the tolerance both across
        and along the beams: ε, widened by the pose uncertainty when known.
        """
        pts = as_points(points, "points")
        if len(pts) == 0:
            return np.zeros(0, dtype=bool)
        margin = np.broadcast_to(np.asarray(margin_m, dtype=np.float64), (len(pts),))
        local = self.pose.inverse().transform(pts)
        rho = np.hypot(local[:, 0], local[:, 1])
        rel = (np.arctan2(local[:, 1], local[:, 0]) - self._a0) % (2.0 * math.pi)
        half = np.arcsin(np.clip(margin / np.maximum(rho, 1e-12), 0.0, 1.0))
        r = self._rel
        lo = np.searchsorted(r, rel - half, side="left")
        hi = np.searchsorted(r, rel + half, side="right") - 1
        at = np.searchsorted(r, rel, side="left")  # first beam at or after the bearing
        lo = np.minimum(lo, at - 1 + (r[np.minimum(at, len(r) - 1)] == rel))
        hi = np.maximum(hi, at)
        lo = np.clip(lo, 0, len(r) - 1)
        hi = np.clip(hi, lo, len(r) - 1)
        return (rho > margin) & (self._fan_min(lo, hi) > rho + margin)


# --------------------------------------------------------------- the model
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
            self._normals = surface_normals(self.slam_points, self.slam_tree())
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
        if float(_saturated(self.entries[-1].tree(), new, epsilon_m).mean()) < delta_N:
            return False
        groups = self.groups
        if float(_saturated(groups.tree, new, epsilon_m).mean()) >= delta_N:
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


# ---------------------------------------------------------------- alignment
@dataclass(frozen=True, eq=False)
class IcpResult:
    """A rigid map-frame correction T (p ↦ R p + t) taking source onto target.

    ``covariance`` is that of the small motion (δx, δy, δθ) about the
    inlier ``centroid`` (map-aligned axes), GTSAM's Pose2 tangent order.
    ``overlap`` is the fraction of source points with a target point within ε.
    """

    correction: Pose
    inliers: int
    overlap: float
    rms_m: float
    centroid: np.ndarray
    covariance: np.ndarray

    @property
    def ok(self) -> bool:
        return self.inliers >= ICP_MIN_INLIERS and self.overlap >= ICP_MIN_OVERLAP


def surface_normals(points: np.ndarray, tree: cKDTree | None = None, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a laser outline by PCA of each point's k nearest
    neighbours, and whether the neighbourhood is line-like.

    For the 2×2 scatter matrix C of the neighbours, the major axis lies at
    φ = ½·atan2(2C_xy, C_xx − C_yy) and the normal is perpendicular to it.
    Where the eigenvalues are alike (a corner, a blob of noise) there is no
    surface direction and the point is flagged unusable for point-to-line.
    """
    pts = as_points(points, "points")
    n = len(pts)
    if n < 3:
        return np.zeros((n, 2)), np.zeros(n, dtype=bool)
    tree = tree if tree is not None else cKDTree(pts)
    _, idx = tree.query(pts, k=min(k, n))
    nb = pts[idx]
    x = nb - nb.mean(axis=1, keepdims=True)
    cxx, cyy, cxy = (x[..., 0] ** 2).sum(1), (x[..., 1] ** 2).sum(1), (x[..., 0] * x[..., 1]).sum(1)
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.column_stack((-np.sin(phi), np.cos(phi)))
    half_tr, det_root = 0.5 * (cxx + cyy), np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2)
    lam_max, lam_min = half_tr + det_root, half_tr - det_root
    linear = lam_min <= ICP_MAX_EIGEN_RATIO * np.maximum(lam_max, 1e-18)
    return normals, linear


def icp_point_to_line(source: np.ndarray, target: np.ndarray, epsilon_m: float,
                      target_tree: cKDTree | None = None,
                      target_normals: tuple[np.ndarray, np.ndarray] | None = None,
                      iterations: int = ICP_ITERATIONS) -> IcpResult:
    """Point-to-line ICP in 2D (Gauss–Newton on the distance to the target's
    local tangent line).

    Each iteration pairs every moved source point p with its nearest target
    point q within a gate (2ε for the first half of the iterations, then ε),
    and linearises the residual r = n·(p − q) in a small motion
    (δx, δy, δθ) about the centroid c: ∂r/∂ξ = (n_x, n_y, n·perp(p − c)).
    Solving JᵀJ ξ = −Jᵀr moves the points along the normals only, so a
    surface can slide along itself — and JᵀJ says so: its inverse (scaled by
    the residual variance) is the covariance, large along any direction the
    overlap does not pin down (a single straight face). A very weak prior
    (1 m, 1 rad) keeps it invertible.
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    tree = target_tree if target_tree is not None else cKDTree(tgt)
    normals, linear = target_normals if target_normals is not None else surface_normals(tgt, tree)
    m = len(tgt)
    # A miss comes back as index m: one extra "not line-like" slot makes the
    # gate and the line test a single lookup.
    usable = np.append(linear, False)
    offset = np.append(np.einsum("ij,ij->i", normals, tgt), 0.0)
    nrm_ext = np.vstack((normals, np.zeros((1, 2))))
    R, t = np.eye(2), np.zeros(2)
    half = max(1, iterations // 2)

    def pairs(gate: float):
        moved = src @ R.T + t
        _, idx = tree.query(moved, k=1, distance_upper_bound=gate)
        near = idx < m
        use = usable[idx]
        p, j = moved[use], idx[use]
        nrm = nrm_ext[j]
        c = p.mean(axis=0) if len(p) else moved.mean(axis=0)
        J = np.empty((len(p), 3))
        J[:, :2] = nrm
        J[:, 2] = nrm[:, 1] * (p[:, 0] - c[0]) - nrm[:, 0] * (p[:, 1] - c[1])
        r = np.einsum("ij,ij->i", nrm, p) - offset[j]  # n·(p − q)
        return near, J, r, c

    phase_end = half
    for it in range(iterations):
        gate = ICP_GATE_EPSILONS[0 if it < phase_end else 1] * epsilon_m
        _, J, r, c = pairs(gate)
        if len(r) < 3:
            break
        xi = -np.linalg.solve(J.T @ J + 1e-9 * np.eye(3), J.T @ r)
        ct, st = math.cos(xi[2]), math.sin(xi[2])
        dR = np.array([[ct, -st], [st, ct]])
        dt = c + xi[:2] - dR @ c  # p ↦ dR (p − c) + c + δ
        R, t = dR @ R, dR @ t + dt
        if abs(xi[2]) < 1e-6 and math.hypot(xi[0], xi[1]) < 1e-6:
            if it >= phase_end:
                break
            phase_end = it + 1  # converged within the wide gate: go on with the narrow one
    near, J, r, c = pairs(ICP_GATE_EPSILONS[1] * epsilon_m)
    n = len(r)
    var = max(float(r @ r) / max(n - 3, 1), ICP_SIGMA_FLOOR_M**2) if n else 1.0
    info = J.T @ J / var + np.eye(3)  # + the weak (1 m, 1 rad) prior
    cov = ICP_SIGMA_INFLATION**2 * np.linalg.inv(info)
    rms = float(np.sqrt(np.mean(r**2))) if n else float("inf")
    corr = Pose(float(t[0]), float(t[1]), math.atan2(R[1, 0], R[0, 0]))
    return IcpResult(corr, n, float(near.mean()) if len(near) else 0.0, rms, c, cov)


def _g(p: Pose) -> gtsam.Pose2:
    return gtsam.Pose2(p.x, p.y, p.theta)


def _between_covariance(res: IcpResult, target_pose: Pose) -> np.ndarray:
    """Covariance of the relative pose Z = (T∘P_a)⁻¹∘P_b implied by ICP noise.

    ICP's error is a small motion D = exp(ξ) about the centroid frame C
    (covariance Σ_D from the point-to-line information). With A = C⁻¹∘T∘P_a
    and B = C⁻¹∘P_b, Z = A⁻¹ exp(−ξ) B = (A⁻¹B)·exp(−Ad_{B⁻¹} ξ), so in
    GTSAM's right-perturbation convention Σ_Z = Ad_{B⁻¹} Σ_D Ad_{B⁻¹}ᵀ: the
    lever arm from object to sensor turns rotational uncertainty into
    translational.
    """
    c = gtsam.Pose2(float(res.centroid[0]), float(res.centroid[1]), 0.0)
    ad = c.between(_g(target_pose)).inverse().AdjointMap()
    return ad @ res.covariance @ ad.T


def point_covariance(pose: Pose, cov: np.ndarray, point: np.ndarray) -> np.ndarray:
    """3×3 covariance of (map position, heading) of a point fixed in the frame
    of `pose`, when the pose has body-frame covariance `cov`.

    A body-frame error ξ moves the map point c = P∘q by R·(ξ_xy + ξ_θ·perp(q))
    (perp(q) = (−q_y, q_x)) and turns it by ξ_θ, so the Jacobian is
    J = [[R, R·perp(q)], [0, 1]] and the covariance J Σ Jᵀ.
    """
    q = pose.inverse().transform(np.asarray(point, dtype=np.float64).reshape(1, 2))[0]
    ct, st = math.cos(pose.theta), math.sin(pose.theta)
    R = np.array([[ct, -st], [st, ct]])
    J = np.zeros((3, 3))
    J[:2, :2] = R
    J[:2, 2] = R @ np.array([-q[1], q[0]])
    J[2, 2] = 1.0
    return J @ cov @ J.T


def _plausible(res: IcpResult, a: ModelSnapshot, b: ModelSnapshot) -> bool:
    """Is the ICP correction within what the two pose priors allow?

    The correction moves the overlap's centroid c by Δc and turns it by Δθ.
    Both snapshots' pose errors contribute to that (:func:`point_covariance`),
    so Σ = Σ_a(c) + Σ_b(c) and the test is the χ² gate on
    (Δc, Δθ)ᵀ Σ⁻¹ (Δc, Δθ).
    """
    c = res.centroid  # where the overlap's centroid ended up
    before = res.correction.inverse().transform(c[None])[0]
    v = np.array([c[0] - before[0], c[1] - before[1], res.correction.theta])
    cov = point_covariance(a.pose, a.prior_cov, c) + point_covariance(b.pose, b.prior_cov, c)
    return float(v @ np.linalg.solve(cov, v)) <= ICP_GATE_CHI2


def _neighbour_pairs(bearings: np.ndarray) -> list[tuple[int, int]]:
    """Each snapshot with its ALIGN_NEIGHBOURS successors in bearing order."""
    n = len(bearings)
    order = np.argsort(bearings, kind="stable")
    pairs = set()
    for k in range(n):
        for step in range(1, min(ALIGN_NEIGHBOURS, n - 1) + 1):
            a, b = int(order[k]), int(order[(k + step) % n])
            if a != b:
                pairs.add((min(a, b), max(a, b)))
    return sorted(pairs)


@dataclass(frozen=True, eq=False)
class PairLink:
    """What one pairwise ICP contributes to the graph: the measured relative
    pose of the two sensors and its covariance, or nothing (``z is None``)
    when the overlap was too small or the correction implausible."""

    icp: IcpResult
    z: Pose | None
    covariance: np.ndarray | None
    relative: Pose | None = None  # P_a⁻¹∘P_b when measured: the ICP depends on nothing else

    def still_valid(self, a: ModelSnapshot, b: ModelSnapshot) -> bool:
        """Do a and b still sit as they did when this link was measured?"""
        if self.relative is None:
            return False
        d = self.relative.between(a.pose.between(b.pose))
        return d.translation_norm() <= POSE_EPS_M and abs(d.theta) <= POSE_EPS_RAD


def pair_link(a: ModelSnapshot, b: ModelSnapshot, epsilon_m: float) -> PairLink:
    """ICP of snapshot a onto b, turned into a BetweenFactor measurement.

    If ICP moves a's points by T, a's sensor really sat at T∘P_a, so the
    relative pose of b seen from a is Z = (T∘P_a)⁻¹∘P_b.
    """
    res = icp_point_to_line(a.slam_points, b.slam_points, epsilon_m, b.slam_tree(), b.slam_normals())
    relative = a.pose.between(b.pose)
    if not res.ok or not _plausible(res, a, b):
        return PairLink(res, None, None, relative)
    z = res.correction.compose(a.pose).between(b.pose)
    return PairLink(res, z, _between_covariance(res, b.pose), relative)


def align_snapshots(entries: Sequence[ModelSnapshot], bearings: np.ndarray, epsilon_m: float,
                    cache: dict[tuple[int, int], PairLink] | None = None) -> list[Pose]:
    """Refine the snapshots' sensor poses so the snapshots agree.

    One Pose2 per snapshot, initialised at and pulled towards its SLAM pose
    by a PriorFactorPose2 with the SLAM marginal covariance; one
    BetweenFactorPose2 (Huber-robust) per pair of bearing neighbours whose ICP
    overlapped plausibly (:func:`pair_link`). Levenberg–Marquardt balances
    the two: well-measured overlaps pull snapshots together, the priors fix
    the gauge and every direction ICP cannot see. `cache` keeps pair links
    between calls (key: the two snapshots' uids); the caller evicts pairs
    whose poses moved, so a new snapshot costs only its own few ICPs.
    """
    n = len(entries)
    if n < 2:
        return [e.pose for e in entries]
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k, e in enumerate(entries):
        values.insert(k, _g(e.pose))
        graph.add(gtsam.PriorFactorPose2(k, _g(e.pose), gtsam.noiseModel.Gaussian.Covariance(e.prior_cov)))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    links = 0
    for a, b in _neighbour_pairs(bearings):
        ea, eb = entries[a], entries[b]
        key = (ea.uid, eb.uid)
        link = cache.get(key) if cache is not None else None
        if link is None:
            link = pair_link(ea, eb, epsilon_m)
            if cache is not None:
                cache[key] = link
        if link.z is None:
            continue
        noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Gaussian.Covariance(link.covariance))
        graph.add(gtsam.BetweenFactorPose2(a, b, _g(link.z), noise))
        links += 1
    if links == 0:
        return [e.pose for e in entries]
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(30)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = []
    for k in range(n):
        p = result.atPose2(k)
        out.append(Pose(p.x(), p.y(), p.theta()))
    return out


# ------------------------------------------------------------- the stage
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


@dataclass(eq=False)
class _Track:
    model: ShapeModel
    prev: np.ndarray | None = None
    prev_tree: cKDTree | None = None  # KD-tree of `prev`, for next frame's moved test
    category: int | None = None
    frozen: bool = False
    uncertain: bool = False
    unaligned: int = 0  # snapshots added since the model was last aligned
    realign: bool = False  # SLAM moved snapshots relative to each other since then
    pairs: dict[tuple[int, int], PairLink] = field(default_factory=dict)


class ImageDescription:
    """The image-description stage: keeps one shape model per live tracker.

    ``step`` consumes the trackers of one frame (and the frame's scan, for the
    compatibility test) and returns a :class:`ModelStatus` per tracker. The
    caller classifies complete models and reports back with
    :meth:`apply_classification`; classified models are frozen and, when
    their tracker ends, kept in :attr:`retained` (no longer re-projected).
    A tracker's model is released only when ``TrackingStep.ended`` lists it.
    ``no_return_free_m`` is how far a no-return beam counts as free
    (the grid's ``max_range_clear_m`` is the natural value).

    The costly work is event-driven. A model is aligned (pairwise ICP of new
    bearing neighbours, then the small graph) only when it gains a bearing
    bucket, when ``align_after_snapshots`` snapshots were added since its last
    alignment, or when SLAM moved its snapshots relative to each other; in
    between, new snapshots sit at their SLAM pose and a re-projected snapshot
    keeps its correction. Pair links survive re-projection when the two
    snapshots' relative pose did not change.
    """

    def __init__(self, cfg: ShapeConfig, poses: PoseLookup | None = None, *, no_return_free_m: float = 8.0) -> None:
        self.cfg = cfg
        self.poses = poses
        self.no_return_free_m = no_return_free_m
        self._tracks: dict[int, _Track] = {}
        self.retained: dict[int, ShapeModel] = {}
        self.retained_categories: dict[int, int | None] = {}
        self._uids = itertools.count()
        self._kf_memo: dict[int, np.ndarray] = {}
        fallback = [FALLBACK_SIGMA_XY_M, FALLBACK_SIGMA_XY_M, math.radians(FALLBACK_SIGMA_THETA_DEG)]
        self._fallback_cov = np.diag(np.square(fallback))
        self.alignments = 0  # graph alignments run (for profiling)

    # --------------------------------------------------------- projection
    def _sensor_covariance(self, key: int, relative: Pose) -> np.ndarray | None:
        """SLAM's covariance of the sensor pose keyframe(key) ∘ relative, if it has one.

        The keyframe's body-frame covariance carried to the scan:
        Σ_s = Ad_{rel⁻¹} Σ_k Ad_{rel⁻¹}ᵀ.
        """
        if not self.cfg.align_with_slam or self.poses is None or key < 0:
            return None
        cov = self.poses.keyframe_covariance(key)
        if cov is None:
            return None
        cov = np.asarray(cov, dtype=np.float64)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)) or np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
            raise ValueError(f"keyframe_covariance({key}): expected a 3×3 positive-definite matrix, got {cov!r}")
        ad = _g(relative).inverse().AdjointMap()
        return ad @ cov @ ad.T

    def _uses_slam(self, snap: Snapshot) -> bool:
        return self.cfg.align_with_slam and self.poses is not None and snap.key >= 0

    def _slam_pose(self, snap: Snapshot) -> tuple[Pose, np.ndarray, np.ndarray, float] | None:
        """(sensor pose, prior covariance, sensor-frame points, positional
        variance at the snapshot) from SLAM, if usable."""
        if not self._uses_slam(snap):
            return None
        pose = Pose(*self._keyframe_tuple(snap.key)).compose(snap.relative)
        cov = self._sensor_covariance(snap.key, snap.relative)
        var = 0.0 if cov is None else float(np.trace(point_covariance(pose, cov, snap.centre)[:2, :2]) / 2.0)
        return pose, (self._fallback_cov if cov is None else cov), np.asarray(snap.points_sensor, dtype=np.float64), var

    def _map_points(self, snap: Snapshot) -> np.ndarray:
        """The snapshot's points as a model would hold them, without the
        covariance work of a full entry (enough for the moved test)."""
        if not self._uses_slam(snap):
            return np.asarray(snap.points, dtype=np.float64)
        pose = Pose(*self._keyframe_tuple(snap.key)).compose(snap.relative)
        return pose.transform(np.asarray(snap.points_sensor, dtype=np.float64))

    def _entry(self, snap: Snapshot) -> ModelSnapshot:
        slam = self._slam_pose(snap)
        if slam is None:
            # No SLAM frame: use a frame at the viewpoint, so ICP and the graph
            # still work (with the fallback prior) when alignment is on.
            pose = Pose(float(snap.viewpoint[0]), float(snap.viewpoint[1]), 0.0)
            cov = self._fallback_cov
            local = pose.inverse().transform(snap.points)
            pts = np.asarray(snap.points, dtype=np.float64)
            var = 0.0
        else:
            pose, cov, local, var = slam
            pts = pose.transform(local)
        return ModelSnapshot(next(self._uids), snap, pose, local, pts, cov, pts, var)

    def _keyframe_tuple(self, key: int) -> tuple[float, float, float]:
        """keyframe_pose(key) as (x, y, θ), asked of SLAM once per frame."""
        got = self._kf_memo.get(key)
        if got is None:
            p = self.poses.keyframe_pose(key)
            got = self._kf_memo[key] = (p.x, p.y, p.theta)
        return got

    def _refresh_poses(self, tr: _Track) -> None:
        """Re-project snapshots whose SLAM keyframe moved (e.g. a loop closure).

        The check is one vectorized composition keyframe ∘ relative for all
        snapshots of the model; only the moved ones are re-projected. Pair
        links whose two snapshots no longer sit as they did are forgotten,
        and the model is then due for re-alignment.
        """
        if not self.cfg.align_with_slam or self.poses is None:
            return
        model = tr.model
        seen = model.key_poses
        stale = False
        for k in model.unique_keys():
            now = self._keyframe_tuple(k)
            if seen.get(k) != now:
                seen[k] = now
                stale = True
        if not stale:
            return
        keys, rel, old = model.pose_arrays()
        slam = np.flatnonzero(keys >= 0)
        if not len(slam):
            return
        kf = np.array([self._keyframe_tuple(int(k)) for k in keys[slam]])
        rel, old = rel[slam], old[slam]
        c, s = np.cos(kf[:, 2]), np.sin(kf[:, 2])
        now = np.column_stack((kf[:, 0] + c * rel[:, 0] - s * rel[:, 1], kf[:, 1] + s * rel[:, 0] + c * rel[:, 1],
                               kf[:, 2] + rel[:, 2]))
        moved_xy = np.hypot(now[:, 0] - old[:, 0], now[:, 1] - old[:, 1]) > POSE_EPS_M
        moved_th = np.abs(wrap_angle(now[:, 2] - old[:, 2])) > POSE_EPS_RAD
        moved = [model.entries[i] for i in slam[np.flatnonzero(moved_xy | moved_th)]]
        if not moved:
            return
        for e in moved:
            pose, cov, _, var = self._slam_pose(e.snapshot)
            e.reproject(pose, cov, var)
        gone = {e.uid for e in moved}
        by_uid = {e.uid: e for e in model.entries}
        kept = {}
        for k, link in tr.pairs.items():
            if (k[0] not in gone and k[1] not in gone) or link.still_valid(by_uid[k[0]], by_uid[k[1]]):
                kept[k] = link
        if len(kept) < len(tr.pairs):
            tr.realign = True
        tr.pairs = kept
        model.changed()

    def _align(self, tr: _Track) -> None:
        model = tr.model
        live = {e.uid for e in model.entries}
        tr.pairs = {k: v for k, v in tr.pairs.items() if k[0] in live and k[1] in live}
        poses = align_snapshots(model.entries, model.bearings(), self.cfg.epsilon_m, tr.pairs)
        for e, p in zip(model.entries, poses, strict=True):
            e.place(p)
        self.alignments += 1
        model.changed()
        tr.unaligned = 0
        tr.realign = False

    def _due_for_alignment(self, tr: _Track, gained_bucket: bool) -> bool:
        if not self.cfg.align_with_slam or len(tr.model) < 2:
            return False
        if tr.realign:
            return True
        return tr.unaligned > 0 and (gained_bucket or tr.unaligned >= self.cfg.align_after_snapshots)

    # ----------------------------------------------------------- the step
    def _discard(self, tr: _Track) -> None:
        if len(tr.model):
            tr.model.clear()
            tr.pairs.clear()
        tr.uncertain = False
        tr.unaligned = 0
        tr.realign = False

    def _prune(self, tr: _Track) -> None:
        """Over the limit: drop the oldest snapshot of the most crowded bearing bucket."""
        model = tr.model
        while len(model) > self.cfg.max_model_snapshots:
            buckets = model.buckets()
            crowded = int(np.argmax(np.bincount(buckets, minlength=model.pose_buckets)))
            victim = int(np.flatnonzero(buckets == crowded)[0])
            drop = np.zeros(len(model), dtype=bool)
            drop[victim] = True
            model.remove(drop)

    def _observe(self, tr: _Track, snap: Snapshot) -> tuple[str, ModelSnapshot | np.ndarray]:
        """Moved / not distinctive / added; returns the event and the new
        entry (added) or the snapshot's map points (otherwise)."""
        points = self._map_points(snap)
        if len(points) == 0:
            raise ValueError("d_D: the new snapshot has no points (|S_new| = 0)")
        prev_tree = tr.prev_tree
        tree = cKDTree(points)
        tr.prev, tr.prev_tree = points, tree
        if prev_tree is not None and _saturated(prev_tree, points, self.cfg.epsilon_m).mean() > self.cfg.delta_M:
            self._discard(tr)
            return "moved", points
        model = tr.model
        seen_bearing = len(model) and model.bucket_counts()[model.bucket_of(snap.viewpoint)] > 0
        if seen_bearing and not model.is_distinctive(points, self.cfg.epsilon_m, self.cfg.delta_N, tree):
            return "not_distinctive", points
        entry = self._entry(snap)
        entry._tree = entry._points_tree = tree  # the same points, until placed elsewhere
        if self.cfg.align_with_slam:
            # Until the model is next aligned, the newest snapshot takes the
            # map-frame correction of the latest aligned one: the graph may
            # have shifted the whole model, and SLAM's error changes slowly.
            for e in reversed(model.entries):
                if e.aligned is not None:
                    entry.place(e.aligned.compose(e.pose.inverse()).compose(entry.pose), refined=False)
                    break
        model.add(entry)
        self._prune(tr)
        tr.unaligned += 1
        tr.uncertain = False
        return "added", entry

    def _scan_correction(self, tr: _Track, event: str, seen: ModelSnapshot | np.ndarray | None) -> Pose | None:
        """How far this frame's scan sits from the model: T with T∘P = the pose
        at which the frame's snapshot agrees with the model.

        The free-space test compares old snapshots with the current scan, so
        the scan's own pose error counts as much as theirs; with alignment on
        it is taken out. A just-added snapshot refined by the graph says it
        directly; any other is registered to the model (a just-added one to
        the rest of it) by ICP.
        """
        if not self.cfg.align_with_slam or seen is None or not len(tr.model):
            return None
        model = tr.model
        if event == "added":
            entry = seen
            if entry.refined:
                return entry.aligned.compose(entry.pose.inverse())
            others = [e.points for e in model.entries if e is not entry]
            if not others:
                return None
            res = icp_point_to_line(entry.slam_points, np.concatenate(others), self.cfg.epsilon_m)
            return res.correction if res.ok else None
        if event != "not_distinctive":
            return None
        res = icp_point_to_line(seen, model.groups.points, self.cfg.epsilon_m, model.groups.tree,
                                model.groups.normals())
        return res.correction if res.ok else None

    def _seen_through_fraction(self, tr: _Track, free: FreeSpace, scan: LocalizedScan,
                               scan_cov: np.ndarray | None, correction: Pose | None) -> np.ndarray:
        model = tr.model
        groups = model.groups
        pts = groups.points
        if correction is not None:
            # Testing T⁻¹·p against the scan at P is testing p against it at T∘P.
            pts = correction.inverse().transform(pts)
        var = model.position_variances()
        if scan_cov is not None:
            var = var + self._scan_position_var(scan, scan_cov, model.mean_point())
        margin = (self.cfg.epsilon_m + 2.0 * np.sqrt(var))[groups.labels]
        return groups.group_means(free.seen_through(pts, margin).astype(np.float64))

    @staticmethod
    def _scan_position_var(scan: LocalizedScan, scan_cov: np.ndarray, at: np.ndarray) -> float:
        return float(np.trace(point_covariance(scan.pose, scan_cov, at)[:2, :2]) / 2.0)

    def _drop_incompatible(self, tr: _Track, free: FreeSpace, scan: LocalizedScan, scan_cov: np.ndarray | None,
                           event: str, seen: ModelSnapshot | np.ndarray | None) -> int:
        """Drop model snapshots the scan sees through in more than δ_N of their points.

        δ_N is the fraction of unexplained points that makes a snapshot
        distinctive; a snapshot that much contradicted by current free
        space no longer describes the object (e.g. a passer-by merged
        into it, or a part that has been taken away). The tolerance is ε,
        widened by two standard deviations of the relative position error of
        snapshot and scan when SLAM reports covariances, so pose error alone
        does not read as free space; with alignment on, the scan's own
        misalignment to the model is taken out before anything is dropped
        (:meth:`_scan_correction`; ICP only runs when something would go).
        """
        aligned_entry = event == "added" and seen.refined
        correction = self._scan_correction(tr, event, seen) if aligned_entry else None
        frac = self._seen_through_fraction(tr, free, scan, scan_cov, correction)
        if np.any(frac > self.cfg.delta_N) and not aligned_entry and event in ("added", "not_distinctive"):
            correction = self._scan_correction(tr, event, seen)
            if correction is not None:
                frac = self._seen_through_fraction(tr, free, scan, scan_cov, correction)
        drop = frac > self.cfg.delta_N
        if drop.any():
            tr.model.remove(drop)
            tr.uncertain = False
        return int(drop.sum())

    def _state(self, tr: _Track, moving: bool) -> str:
        if tr.frozen:
            return TrackerState.CLASSIFIED.value
        if moving:
            return TrackerState.MOVING.value
        if tr.uncertain:
            return TrackerState.UNCERTAIN.value
        if len(tr.model) and tr.model.complete:
            return TrackerState.COMPLETE.value
        if len(tr.model):
            return TrackerState.MODELLING.value
        return TrackerState.TRACKING.value

    def step(self, tracking: TrackingStep, scan: LocalizedScan) -> dict[int, ModelStatus]:
        """Advance every tracker's shape model by one frame (see module doc)."""
        for tid in tracking.ended:
            tr = self._tracks.pop(tid, None)
            if tr is not None and tr.frozen:
                self.retained[tid] = tr.model
                self.retained_categories[tid] = tr.category
        free: FreeSpace | None = None
        scan_cov: np.ndarray | None = None
        self._kf_memo = {}
        out: dict[int, ModelStatus] = {}
        for obs in tracking.observations:
            if obs.track_id in tracking.ended:
                continue
            tr = self._tracks.get(obs.track_id)
            if tr is None:
                tr = self._tracks[obs.track_id] = _Track(ShapeModel(self.cfg.pose_buckets))
            model = tr.model
            version, filled = model.version, model.buckets_filled if len(model) else 0
            dropped, seen = 0, None
            if tr.frozen or not obs.moving:
                self._refresh_poses(tr)
            if tr.frozen:
                # Frozen, but still re-projected when SLAM moves its keyframes.
                event = "frozen"
                if self._due_for_alignment(tr, False):
                    self._align(tr)
            else:
                if obs.moving:
                    self._discard(tr)
                    if obs.snapshot is not None:
                        tr.prev = self._map_points(obs.snapshot)
                        tr.prev_tree = cKDTree(tr.prev) if len(tr.prev) else None
                    event = "moving"
                elif obs.snapshot is None:
                    event = "missed"
                else:
                    event, seen = self._observe(tr, obs.snapshot)
                if self._due_for_alignment(tr, len(model) > 0 and model.buckets_filled > filled):
                    self._align(tr)
                if len(model):
                    if free is None:
                        free = FreeSpace(scan, self.no_return_free_m)
                        scan_cov = self._sensor_covariance(scan.key, scan.relative)
                    dropped = self._drop_incompatible(tr, free, scan, scan_cov, event, seen)
            filled_now = model.buckets_filled if len(model) else 0
            out[obs.track_id] = ModelStatus(
                track_id=obs.track_id,
                state=self._state(tr, obs.moving),
                event=event,
                snapshots=model.snapshot_points(),
                bucket_counts=tuple(int(c) for c in model.bucket_counts()) if len(model) else (0,) * model.pose_buckets,
                complete=bool(len(model) and model.complete),
                changed=model.version != version,
                dropped=dropped,
                category=tr.category,
                grew=filled_now > filled,
            )
        return out

    # ------------------------------------------------------ classification
    def apply_classification(self, track_id: int, status: str, category: int | None = None) -> None:
        """Report a categorization result for a live tracker.

        "classified" and "new" freeze the model under `category`; "uncertain"
        marks it until the model changes; anything else is ignored.
        """
        tr = self._tracks.get(track_id)
        if tr is None:
            raise KeyError(f"apply_classification: no live tracker {track_id}")
        if status in ("classified", "new"):
            if category is None:
                raise ValueError(f"apply_classification: status {status!r} needs a category")
            tr.frozen, tr.category, tr.uncertain = True, int(category), False
        elif status == "uncertain":
            tr.uncertain = True

    def standard_image(self, track_id: int):
        """A live tracker's model as a standard shape image (cached until it changes)."""
        tr = self._tracks.get(track_id)
        if tr is None:
            raise KeyError(f"standard_image: no live tracker {track_id}")
        return tr.model.standard_image(self.cfg.entropy_bins_m)

    def category_of(self, track_id: int) -> int | None:
        """The category a tracker was classified as (kept after it ends), else None."""
        tr = self._tracks.get(track_id)
        if tr is not None:
            return tr.category
        return self.retained_categories.get(track_id)

    def model(self, track_id: int) -> ShapeModel | None:
        """The live (or retained classified) shape model of a tracker."""
        tr = self._tracks.get(track_id)
        return tr.model if tr is not None else self.retained.get(track_id)

    @property
    def live_ids(self) -> tuple[int, ...]:
        return tuple(self._tracks)
