"""The image-description stage: shape models of still objects, frame by frame
(Modayil & Kuipers, §Image Description).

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

The parts live in their own modules: d_D in :mod:`~objectmap.objects.dissimilarity`,
the free-space test in :mod:`~objectmap.objects.freespace`, the model in
:mod:`~objectmap.objects.shape_model` (with :class:`ModelStatus`, what this stage reports
per tracker) and ICP + GTSAM alignment in
:mod:`~objectmap.objects.alignment`; their public names are importable from
here as well.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from objectmap.config import ShapeConfig
from objectmap.geometry import ICP_ITERATIONS, IcpResult, icp_point_to_line
from objectmap.geometry import warm_up as warm_up_icp
from objectmap.geometry import pca_normals as surface_normals
from objectmap.objects.alignment import (
    ALIGN_NEIGHBOURS,
    POSE_EPS_M,
    POSE_EPS_RAD,
    PairLink,
    adjoint,
    align_snapshots,
    pair_link,
    point_covariance,
)
from objectmap.objects.dissimilarity import PointGroups, d_D, d_D_table, d_D_to_each, d_D_to_union, saturated
from objectmap.objects.freespace import FreeSpace
from objectmap.objects.shape_model import ModelSnapshot, ModelStatus, ShapeModel
from objectmap.types import (
    LocalizedScan,
    Pose,
    Snapshot,
    TrackerState,
    TrackingStep,
    wrap_angle,
)

__all__ = [
    "ALIGN_NEIGHBOURS",
    "ICP_ITERATIONS",
    "FreeSpace",
    "IcpResult",
    "ImageDescription",
    "ModelSnapshot",
    "ModelStatus",
    "PairLink",
    "PointGroups",
    "PoseLookup",
    "ShapeModel",
    "align_snapshots",
    "d_D",
    "d_D_table",
    "d_D_to_each",
    "d_D_to_union",
    "icp_point_to_line",
    "pair_link",
    "point_covariance",
    "surface_normals",
]

# Prior on a snapshot pose when SLAM gives no marginal covariance.
FALLBACK_SIGMA_XY_M = 0.05
FALLBACK_SIGMA_THETA_DEG = 2.0


class PoseLookup(Protocol):
    """What the object stages may ask SLAM (the facade provides it)."""

    def keyframe_pose(self, key: int) -> Pose: ...

    def keyframe_covariance(self, key: int) -> np.ndarray | None: ...


# ------------------------------------------------------------- the stage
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
    waiting_since: int | None = None  # scan from which a due alignment waits for the per-scan budget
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
    bucket, when a snapshot is added to a complete model, when
    ``align_after_snapshots`` snapshots were added since its last alignment,
    or when SLAM moved its snapshots relative to each other; in
    between, new snapshots sit at their SLAM pose and a re-projected snapshot
    keeps its correction. Pair links survive re-projection when the two
    snapshots' relative pose did not change. At most
    ``max_alignments_per_scan`` models are aligned in one scan; the others
    stay due and go first in the next scans, so no scan stalls on several
    models that fill a bucket together.
    """

    def __init__(self, cfg: ShapeConfig, poses: PoseLookup | None = None, *, no_return_free_m: float = 8.0) -> None:
        self.cfg = cfg
        self.poses = poses
        self.no_return_free_m = no_return_free_m
        warm_up_icp()  # here, not in the first scan that aligns a snapshot
        self._tracks: dict[int, _Track] = {}
        self.retained: dict[int, ShapeModel] = {}
        self.retained_categories: dict[int, int | None] = {}
        self._uids = itertools.count()
        self._kf_memo: dict[int, tuple[float, float, float]] = {}
        self._cov_memo: dict[int, np.ndarray | None] = {}
        fallback = [FALLBACK_SIGMA_XY_M, FALLBACK_SIGMA_XY_M, math.radians(FALLBACK_SIGMA_THETA_DEG)]
        self._fallback_cov = np.diag(np.square(fallback))
        self.alignments = 0  # graph alignments run (for profiling)
        self.alignments_deferred = 0  # due alignments that waited for a later scan's budget
        self._frame = 0
        self._align_budget: float = 0  # alignments left this scan (inf: no limit)
        self._reserved: set[int] = set()  # waiting models that get this scan's first slots

    # --------------------------------------------------------- projection
    def _sensor_covariance(self, key: int, relative: Pose) -> np.ndarray | None:
        """SLAM's covariance of the sensor pose keyframe(key) ∘ relative, if it has one.

        The keyframe's body-frame covariance carried to the scan:
        Σ_s = Ad_{rel⁻¹} Σ_k Ad_{rel⁻¹}ᵀ.
        """
        if not self.cfg.align_with_slam or self.poses is None or key < 0:
            return None
        if key in self._cov_memo:
            cov = self._cov_memo[key]
        else:
            cov = self.poses.keyframe_covariance(key)
            if cov is not None:
                cov = np.asarray(cov, dtype=np.float64)
                if cov.shape != (3, 3) or not np.all(np.isfinite(cov)) or np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
                    raise ValueError(f"keyframe_covariance({key}): expected a 3×3 positive-definite matrix, got {cov!r}")
            self._cov_memo[key] = cov  # asked of SLAM (and checked) once per frame
        if cov is None:
            return None
        ad = adjoint(relative.inverse())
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
        # Links of snapshots that left the model (an alignment waiting for
        # its turn has not dropped them yet) go without forcing one.
        live = {k: link for k, link in tr.pairs.items() if k[0] in by_uid and k[1] in by_uid}
        kept = {}
        for k, link in live.items():
            if (k[0] not in gone and k[1] not in gone) or link.still_valid(by_uid[k[0]], by_uid[k[1]]):
                kept[k] = link
        if len(kept) < len(live):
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

    def _plan_alignments(self, tracking: TrackingStep) -> None:
        """This scan's alignment budget: the models that have waited longest
        get its first slots, so none waits for ever behind newer ones."""
        limit = self.cfg.max_alignments_per_scan
        self._align_budget = limit if limit > 0 else math.inf
        waiting = sorted((tr.waiting_since, tid) for tid in {o.track_id for o in tracking.observations}
                         if (tr := self._tracks.get(tid)) is not None and tr.waiting_since is not None)
        self._reserved = {tid for _, tid in waiting[:limit]}  # none without a limit: nobody waits then

    def _align_if_due(self, tid: int, tr: _Track, gained_bucket: bool) -> None:
        due = self._due_for_alignment(tr, gained_bucket)
        reserved = tid in self._reserved
        self._reserved.discard(tid)
        if not due:
            tr.waiting_since = None
            return
        if reserved or self._align_budget > len(self._reserved):  # the unserved reserved keep their slots
            self._align(tr)
            self._align_budget -= 1
            tr.waiting_since = None
            return
        # Over budget: stay due (gaining a bucket is an event of this scan only).
        tr.realign = True
        if tr.waiting_since is None:
            tr.waiting_since = self._frame
            self.alignments_deferred += 1

    def _due_for_alignment(self, tr: _Track, gained_bucket: bool) -> bool:
        if not self.cfg.align_with_slam or len(tr.model) < 2:
            return False
        if tr.realign:
            return True
        # A complete model is what categorization compares and the scene
        # reports, so it is kept aligned (it is frozen once classified).
        due = gained_bucket or tr.model.complete or tr.unaligned >= self.cfg.align_after_snapshots
        return tr.unaligned > 0 and due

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
        if prev_tree is not None and saturated(prev_tree, points, self.cfg.epsilon_m).mean() > self.cfg.delta_M:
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
        self._kf_memo, self._cov_memo = {}, {}
        self._frame += 1
        self._plan_alignments(tracking)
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
                self._align_if_due(obs.track_id, tr, False)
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
                self._align_if_due(obs.track_id, tr, len(model) > 0 and model.buckets_filled > filled)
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
