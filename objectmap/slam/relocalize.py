"""Localization in a frozen map, with a global search when the pose is unknown.

The map (a saved run's grid, or a ROS map loaded as one) does not change:
each scan is matched against the walls of the map near the robot (its
occupied cells), and its readings are labelled by the map's cells, so the
object stages see what the earlier session saw free as transient from the
first scan on (the paper's labels, section Individuation).

Where the robot is unknown (no ``--initial-pose``, or lost), the whole map
is searched: the correlative matcher's branch and bound (exact over its
likelihood-field pyramid, :mod:`objectmap.slam.matching`) over every
position of the map and every heading, at a coarser lattice
(:data:`GLOBAL_FINE_M`), then refined by the ordinary matcher. A fix is
accepted when the refined match pins every axis and explains at least
:data:`GLOBAL_MIN_SCORE` of the scan.

The robot is *lost* after :data:`LOST_AFTER_SCANS` scans in a row that did
not match; from then on every :data:`RETRY_EVERY_SCANS`-th scan gets a
global search until one is accepted. Every loss and recovery is reported
(run.json, ``localization``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from objectmap.config import GridConfig, SlamConfig
from objectmap.geometry import covariance_in_frame
from objectmap.slam.grid import OccupancyGrid
from objectmap.slam.mapping import TRUSTED_MATCH_SCORE, StageTimes, _motion_covariance, _odometry_covariance
from objectmap.slam.matching import make_matcher, voxel_downsample
from objectmap.types import LocalizedScan, Pose, PoseQuality, ReadingLabel, Scan

#: Consecutive unmatched scans after which the robot counts as lost.
LOST_AFTER_SCANS = 5
#: While lost (or not yet found), a global search on every this many scans.
RETRY_EVERY_SCANS = 10
#: A global fix must explain at least this share of the scan's points (after refinement).
GLOBAL_MIN_SCORE = TRUSTED_MATCH_SCORE
#: The global search's lattice (fine, coarse) and rotation step: coarse enough for a whole building.
GLOBAL_FINE_M = 0.1
GLOBAL_COARSE_M = 0.4
GLOBAL_ANGLE_STEP_DEG = 1.0
#: Scan points the global search scores (an even subsample; the refinement uses all).
GLOBAL_POINTS = 120
GLOBAL_MAX_NODES = 3_000_000
#: The local reference is rebuilt once the robot is this share of its reach away from its centre.
_REBUILD_SHARE = 0.25


@dataclass
class LocalizeCounts:
    scans: int = 0
    keyframes: int = 0  # of the frozen map (none for a ROS map)
    loop_closures: int = 0  # none: the map is frozen
    matches_failed: int = 0
    matches_degenerate: int = 0
    global_searches: int = 0
    global_fixes: int = 0
    local_fixes: int = 0  # recoveries by a wide match around the dead-reckoned pose
    scans_lost: int = 0  # scans while lost (not localized; their readings unlabelled)
    times_lost: int = 0
    references_built: int = 0
    readings_static: int = 0
    readings_dynamic: int = 0
    readings_unlabelled: int = 0


@dataclass
class _Events:
    start: dict | None = None
    lost: list[dict] = field(default_factory=list)


def map_points(grid: OccupancyGrid) -> np.ndarray:
    """Centres of the map's occupied cells (its walls), world frame."""
    img = grid.map_image()[::-1]  # row 0 = min y again
    rows, cols = np.nonzero(img == 0)
    ox, oy = grid.origin
    r = grid.resolution
    return np.column_stack((ox + (cols + 0.5) * r, oy + (rows + 0.5) * r))


class WallsNear:
    """A map's walls within reach of a pose, prepared for a matcher; prepared again only after the pose moved
    a share (``_REBUILD_SHARE``) of that reach, so a scan's cost does not grow with the map."""

    def __init__(self, matcher, walls: np.ndarray, reach_m: float, tree: cKDTree | None = None) -> None:
        self.matcher, self.walls, self.reach_m = matcher, walls, float(reach_m)
        self._tree = tree if tree is not None else cKDTree(walls)
        self._reference = None
        self._centre: np.ndarray | None = None
        self.built = 0  # references prepared so far

    def __call__(self, pose: Pose):
        here = np.array([pose.x, pose.y])
        if self._centre is None or np.hypot(*(here - self._centre)) > _REBUILD_SHARE * self.reach_m:
            idx = self._tree.query_ball_point(here, self.reach_m * (1.0 + _REBUILD_SHARE))
            self._reference = self.matcher.prepare(self.walls[np.sort(np.asarray(idx, dtype=np.int64))])
            self._centre = here
            self.built += 1
        return self._reference


class GlobalSearch:
    """Where a scan is anywhere in a map: branch and bound over every position and heading of the map's
    walls at a coarse lattice, then the ordinary matcher around the optimum (module docstring)."""

    def __init__(self, matcher_cfg, walls: np.ndarray) -> None:
        m = self.cfg = matcher_cfg
        coarse = m.model_copy(update={
            "fine_resolution_m": max(m.fine_resolution_m, GLOBAL_FINE_M),
            "coarse_resolution_m": max(m.coarse_resolution_m, GLOBAL_COARSE_M),
            "angle_step_deg": max(m.angle_step_deg, GLOBAL_ANGLE_STEP_DEG),
            "voxel_m": max(m.voxel_m, GLOBAL_FINE_M),
            "max_search_nodes": GLOBAL_MAX_NODES,
        })
        self.walls = walls
        self._tree = cKDTree(walls)
        self._coarse = make_matcher(coarse)
        self._fine = make_matcher(m)
        self._reference = self._coarse.prepare(walls)
        lo, hi = walls.min(axis=0), walls.max(axis=0)
        self._centre = 0.5 * (lo + hi)
        self._half = float(0.5 * (hi - lo).max()) + 1.0
        self._reach = m.max_point_range_m + m.search_xy_m + 1.0

    def find(self, thinned: np.ndarray):
        """The refined match (a :class:`~objectmap.slam.matching.MatchResult`) of the scan's thinned points,
        or None when no pose explains :data:`GLOBAL_MIN_SCORE` of them with every axis pinned."""
        pts = thinned[:: max(1, len(thinned) // GLOBAL_POINTS)]
        found = self._coarse.search(pts, self._reference, Pose(self._centre[0], self._centre[1], 0.0),
                                    search_xy_m=self._half, search_theta_deg=180.0)
        if not found.num_points or found.score <= 0:
            return None
        here = np.array([found.pose.x, found.pose.y])
        local = self._fine.prepare(self.walls[np.sort(np.asarray(self._tree.query_ball_point(here, self._reach),
                                                                 dtype=np.int64))])
        m = self.cfg
        match = self._fine.match(thinned, local, found.pose, search_xy_m=max(m.search_xy_m, 2 * GLOBAL_FINE_M),
                                 search_theta_deg=max(m.search_theta_deg, 2 * GLOBAL_ANGLE_STEP_DEG))
        return match if match.success and match.score >= GLOBAL_MIN_SCORE else None


class Localizer:
    """The SLAM stage's interface (``localize``/``integrate`` per scan, ``finish``, ``poses``) over a frozen map."""

    def __init__(self, cfg: SlamConfig, grid_cfg: GridConfig, grid: OccupancyGrid, *, graph=None,
                 initial: Pose | None = None, keyframes: int = 0) -> None:
        self.cfg, self.grid_cfg, self.grid, self.graph = cfg, grid_cfg, grid, graph
        self.matcher = make_matcher(cfg.matcher)
        self.times = StageTimes()
        self.counts = LocalizeCounts(keyframes=keyframes)
        self._walls = map_points(grid)
        if not len(self._walls):
            raise ValueError("the map has no occupied cell to localize against")
        self._tree = cKDTree(self._walls)
        self._reach = cfg.matcher.max_point_range_m + cfg.matcher.search_xy_m + 1.0
        self._near = WallsNear(self.matcher, self._walls, self._reach, self._tree)
        self._search: GlobalSearch | None = None  # built at the first global search
        self._pose: Pose | None = initial  # None: not localized (search globally)
        self._last_odom: Pose | None = None
        self._last_step = Pose()
        self._failures = 0
        self._since_search = RETRY_EVERY_SCANS  # a search at once when the start is unknown
        self._events = _Events(start=None if initial is None else {"source": "initial_pose", "pose": _json(initial)})
        self._stamps: list[float] = []
        self._poses: list[tuple[float, float, float]] = []
        self._covs: list[np.ndarray | None] = []
        self._pending: LocalizedScan | None = None
        # The last pose a match or a fix pinned, and the odometry then: where dead reckoning starts when lost.
        self._pinned_pose: Pose | None = None
        self._pinned_odom: Pose | None = None

    # ------------------------------------------------------------ one scan
    def localize(self, scan: Scan) -> LocalizedScan:
        if self._pending is not None:
            raise RuntimeError(f"Localizer.localize: scan {self._pending.scan.index} was never integrated")
        t0 = time.perf_counter()
        points = scan.points()
        near = points[np.einsum("ij,ij->i", points, points) <= self.cfg.matcher.max_point_range_m**2]
        thinned = voxel_downsample(near, self.cfg.matcher.voxel_m) if len(near) else near
        odom = scan.sensor_odometry() if self.cfg.use_odometry else None
        pose, quality, score, cov = self._track(scan, thinned, odom)
        self._last_odom = odom
        self.times.matching += time.perf_counter() - t0
        t1 = time.perf_counter()
        endpoints = pose.transform(points)
        if quality is PoseQuality.FAILED and self._pose is None:
            n = len(points)
            labels = np.full(n, ReadingLabel.UNLABELLED, dtype=np.int8)
            occupied, seen_free = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        else:
            labels, occupied, seen_free = self.grid.read_readings(endpoints)
        static, dynamic, unlabelled = np.bincount(labels, minlength=3)[:3]
        self.counts.readings_static += int(static)
        self.counts.readings_dynamic += int(dynamic)
        self.counts.readings_unlabelled += int(unlabelled)
        self.times.labelling += time.perf_counter() - t1
        key = len(self._poses)
        self._stamps.append(scan.stamp)
        self._poses.append((pose.x, pose.y, pose.theta))
        self._covs.append(cov)
        self.counts.scans += 1
        self._pending = LocalizedScan(
            scan=scan, pose=pose, key=key, relative=Pose(), endpoints=endpoints, beams=np.flatnonzero(scan.valid),
            labels=labels, match_score=score, pose_quality=quality, occupied=occupied, seen_free=seen_free,
        )
        return self._pending

    def integrate(self, localized: LocalizedScan, keep_out: np.ndarray | None = None) -> None:
        """The map is frozen: nothing is learnt; only the localize/integrate pairing is checked."""
        if localized is not self._pending:
            raise RuntimeError("Localizer.integrate: expected the scan returned by the last Localizer.localize")
        self._pending = None

    def _track(self, scan: Scan, thinned: np.ndarray, odom: Pose | None):
        last = self._pose
        if last is None:
            # Lost after being localized, with odometry: where it was carried by the odometry since is a guess
            # good for a while (a crowd hid the walls; the map is still right), matched first in the wide window.
            dead = self._dead_reckoned(odom)
            if dead is not None and len(thinned) >= 20:
                m = self.cfg.matcher
                match = self.matcher.match(thinned, self._reference_near(dead), dead, search_xy_m=m.wide_search_xy_m,
                                           search_theta_deg=m.wide_search_theta_deg, max_search_points=m.wide_search_points)
                if match.success:
                    self._found(scan, match, odom, "dead_reckoning")
                    return match.pose, PoseQuality.CONSTRAINED, match.score, match.covariance
            self._since_search += 1
            if self._since_search >= RETRY_EVERY_SCANS and len(thinned) >= 20:
                self._since_search = 0
                fix = self._global_fix(thinned)
                if fix is not None:
                    self._found(scan, fix, odom)
                    return fix.pose, PoseQuality.CONSTRAINED, fix.score, fix.covariance
            self.counts.scans_lost += 1
            fallback = dead if dead is not None else (Pose(*self._poses[-1]) if self._poses else Pose())
            return fallback, PoseQuality.FAILED, float("nan"), None
        if odom is not None and self._last_odom is not None:
            step = self._last_odom.between(odom)
            cov = covariance_in_frame(_odometry_covariance(step, self.cfg.motion), last.theta)
        else:
            step = self._last_step
            cov = covariance_in_frame(_motion_covariance(step), last.theta)
        guess = last.compose(step)
        xy, th = self._window(cov)
        match = self.matcher.match(thinned, self._reference_near(guess), guess, search_xy_m=xy, search_theta_deg=th)
        if match.success:
            pose, quality = match.pose, PoseQuality.CONSTRAINED
        elif match.degenerate:
            self.counts.matches_degenerate += 1
            pose, quality = match.fused_with(guess, cov), PoseQuality.DEGENERATE
        else:
            self.counts.matches_failed += 1
            pose, quality = guess, PoseQuality.FAILED
        self._failures = self._failures + 1 if quality is PoseQuality.FAILED else 0
        if quality is PoseQuality.CONSTRAINED:
            self._pinned_pose, self._pinned_odom = pose, odom
        self._last_step = last.between(pose)
        self._pose = pose
        if self._failures >= LOST_AFTER_SCANS:
            self.counts.times_lost += 1
            self._events.lost.append({"scan": int(scan.index), "stamp": round(scan.stamp, 6), "last_pose": _json(pose),
                                      "recovered_scan": None, "recovered_stamp": None, "recovered_by": None})
            self._pose, self._failures, self._since_search = None, 0, RETRY_EVERY_SCANS
        return pose, quality, match.score, match.covariance if quality is not PoseQuality.FAILED else None

    def _dead_reckoned(self, odom: Pose | None) -> Pose | None:
        """While lost: the last pinned pose carried by the odometry since, not the guesses that failed (None
        without odometry, or before the robot was ever localized)."""
        if self._pinned_pose is None or odom is None or self._pinned_odom is None:
            return None
        return self._pinned_pose.compose(self._pinned_odom.between(odom))

    def _found(self, scan: Scan, fix, odom: Pose | None, how: str = "global_search") -> None:
        if how == "global_search":
            self.counts.global_fixes += 1
        else:
            self.counts.local_fixes += 1
        self._pinned_pose, self._pinned_odom = fix.pose, odom
        self._pose, self._failures, self._last_step = fix.pose, 0, Pose()
        where = {"scan": int(scan.index), "stamp": round(scan.stamp, 6), "pose": _json(fix.pose),
                 "score": round(float(fix.score), 4)}
        if self._events.lost:
            self._events.lost[-1].update(recovered_scan=where["scan"], recovered_stamp=where["stamp"], recovered_by=how)
        elif self._events.start is None:
            self._events.start = {"source": "global_search", **where}

    def _window(self, cov: np.ndarray) -> tuple[float, float]:
        m = self.cfg.matcher
        sxy = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0))
        sth = math.degrees(math.sqrt(max(float(cov[2, 2]), 0.0)))
        xy = min(max(m.search_xy_m, m.prior_window_sigmas * sxy), max(m.search_xy_m, m.wide_search_xy_m))
        th = min(max(m.search_theta_deg, m.prior_window_sigmas * sth), max(m.search_theta_deg, m.wide_search_theta_deg))
        return xy, th

    def _reference_near(self, pose: Pose):
        """The map's walls within reach of ``pose``, prepared for the matcher (:class:`WallsNear`)."""
        reference = self._near(pose)
        self.counts.references_built = self._near.built
        return reference

    def _global_fix(self, thinned: np.ndarray):
        self.counts.global_searches += 1
        t0 = time.perf_counter()
        if self._search is None:
            self._search = GlobalSearch(self.cfg.matcher, self._walls)
        fix = self._search.find(thinned)
        self.times.loop_closure += time.perf_counter() - t0  # reported as the global search's time
        return fix

    # ------------------------------------------------------------ what the rest reads
    @property
    def labels_from_local_grid(self) -> bool:
        return False

    def keyframe_pose(self, key: int) -> Pose:
        return Pose(*self._poses[key])

    def keyframe_covariance(self, key: int) -> np.ndarray | None:
        cov = self._covs[key]
        return None if cov is None else np.array(cov)

    def finish(self) -> None:
        pass

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self._stamps), np.asarray(self._poses, dtype=np.float64).reshape(-1, 3)

    def report(self) -> dict:
        """run.json's ``localization``: how the start was found, every loss and its recovery."""
        c = self.counts
        return {
            "mode": "localize",
            "start": self._events.start,
            "scans_localized": c.scans - c.scans_lost,
            "scans_not_localized": c.scans_lost,
            "times_lost": c.times_lost,
            "recovered": sum(e["recovered_scan"] is not None for e in self._events.lost),
            "lost": self._events.lost[:100],
        }


def _json(p: Pose) -> list[float]:
    return [round(p.x, 5), round(p.y, 5), round(p.theta, 6)]
