"""Scan-matching pose-graph SLAM: what happens to one scan.

Each scan is matched against a local map made of the last few keyframes
(front end); keyframes become Pose2 variables of a GTSAM graph with odometry,
match and loop-closure factors, solved incrementally by iSAM2 (back end); the
occupancy grid is built from submaps anchored on keyframes, so it follows the
optimized poses after a loop closure without re-casting any ray.

Every scan's pose is kept as (keyframe key, pose relative to that keyframe),
so the trajectory of every scan follows the optimized keyframes too.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from objectmap.config import GridConfig, SlamConfig
from objectmap.slam.graph import PoseGraph
from objectmap.slam.grid import OccupancyGrid
from objectmap.slam.loop_closure import LoopCloser
from objectmap.slam.matching import make_matcher, voxel_downsample
from objectmap.types import LocalizedScan, Pose, PoseQuality, Scan

# Floors of a sequential match factor (MatchResult.graph_covariance).
_MIN_XY_SIGMA_M = 0.01
_MIN_THETA_SIGMA_RAD = math.radians(0.25)


#: The shortest stretch of time a constant-velocity estimate is taken over (s).
VELOCITY_BASELINE_S = 0.1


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
    grid_updates_skipped: int = 0  # scans not inserted into the grid: their match failed
    loop_closures: int = 0
    grid_recompositions: int = 0
    readings_static: int = 0
    readings_dynamic: int = 0
    readings_unlabelled: int = 0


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


def _odometry_covariance(delta: Pose, cfg) -> np.ndarray:
    sxy = 0.01 + cfg.odom_xy_sigma_m * delta.translation_norm()
    sth = math.radians(0.5) + math.radians(cfg.odom_theta_sigma_deg) * abs(delta.theta)
    return np.diag([sxy**2, sxy**2, sth**2])


class Slam:
    """The SLAM stage: ``step(scan) -> LocalizedScan`` once per scan, then ``finish()``."""

    def __init__(self, cfg: SlamConfig | None = None, grid_cfg: GridConfig | None = None) -> None:
        self.cfg = cfg or SlamConfig()
        self.grid_cfg = grid_cfg or GridConfig()
        self.matcher = make_matcher(self.cfg.matcher)
        self.graph = PoseGraph(self.cfg.graph, self.cfg.loop_closure)
        self.loops = LoopCloser(self.cfg.loop_closure, self.matcher) if self.cfg.loop_closure.enabled else None
        self.grid = OccupancyGrid(self.grid_cfg)
        self.times = StageTimes()
        self.counts = SlamCounts()
        self.trajectory = _Trajectory()
        self._keyframes: deque[_Keyframe] = deque(maxlen=self.cfg.matcher.local_map_keyframes)
        self._anchors: dict[int, int] = {}  # submap id -> anchor keyframe key
        self._reference = None
        self._last_match = None
        self._last_pose: Pose | None = None
        self._last_odom: Pose | None = None
        self._last_stamp: float | None = None
        self._velocity = Pose()  # per second, for logs without odometry
        self._recent: deque[tuple[float, Pose]] = deque()  # (stamp, pose) over the last VELOCITY_BASELINE_S
        self._kf_odom: Pose | None = None
        self._finished = False
        self._grid_stale = False
        self._recomposed_at = 0

    # ------------------------------------------------------------ one scan
    def step(self, scan: Scan) -> LocalizedScan:
        points = scan.points()
        near = points[np.einsum("ij,ij->i", points, points) <= self.cfg.matcher.max_point_range_m**2]
        thinned = voxel_downsample(near, self.cfg.matcher.voxel_m) if len(near) else near
        pose, score, quality = self._register(thinned, self._predict(scan))
        loop_closed = False
        is_keyframe = self._needs_keyframe(pose, scan.stamp)
        if is_keyframe:
            loop_closed = self._add_keyframe(scan, thinned, pose)
            pose = self.graph.pose(self._keyframes[-1].key)
        kf = self._keyframes[-1]
        relative = self.graph.pose(kf.key).between(pose)
        self._remember(scan, pose)
        self.trajectory.stamps.append(scan.stamp)
        self.trajectory.keys.append(kf.key)
        self.trajectory.relative.append((relative.x, relative.y, relative.theta))
        self.counts.scans += 1
        return self._localize(scan, points, kf, relative, pose, is_keyframe, score, loop_closed, quality)

    def _predict(self, scan: Scan) -> list[Pose]:
        """Initial guesses, best first: odometry motion when the log has it,
        then the motion prior (odometry stalls and jumps; the prior does not)."""
        if self._last_pose is None:
            return [Pose()]
        guesses = []
        odom = scan.sensor_odometry() if self.cfg.use_odometry else None
        if odom is not None and self._last_odom is not None:
            guesses.append(self._last_pose.compose(self._last_odom.between(odom)))
        if self.cfg.motion.model == "stationary" or self._last_stamp is None:
            guesses.append(self._last_pose)
        else:
            dt = max(0.0, scan.stamp - self._last_stamp)
            v = self._velocity
            guesses.append(self._last_pose.compose(Pose(v.x * dt, v.y * dt, v.theta * dt)))
        return guesses

    def _register(self, thinned: np.ndarray, guesses: list[Pose]) -> tuple[Pose, float, PoseQuality]:
        if self._reference is None:
            self._last_match = None
            return guesses[0], float("nan"), PoseQuality.CONSTRAINED
        t0 = time.perf_counter()
        match = self.matcher.match(thinned, self._reference, guesses[0])
        for guess in guesses[1:]:
            if match.success:
                break
            retry = self.matcher.match(thinned, self._reference, guess)
            if retry.success or retry.score > match.score:
                match = retry
        self.times.matching += time.perf_counter() - t0
        self._last_match = match
        if match.success:
            return match.pose, match.score, PoseQuality.CONSTRAINED
        if match.degenerate:
            # A degenerate match (a corridor) is still right across it; its
            # covariance is wide along it, where the guess keeps the pose.
            self.counts.matches_degenerate += 1
            return match.pose, match.score, PoseQuality.DEGENERATE
        self.counts.matches_failed += 1
        return guesses[0], match.score, PoseQuality.FAILED

    def _needs_keyframe(self, pose: Pose, stamp: float) -> bool:
        if not self._keyframes:
            return True
        kf = self._keyframes[-1]
        delta = self.graph.pose(kf.key).between(pose)
        k = self.cfg.keyframes
        return (
            delta.translation_norm() >= k.distance_m
            or abs(delta.theta) >= math.radians(k.rotation_deg)
            or stamp - kf.stamp >= k.interval_s
        )

    def _add_keyframe(self, scan: Scan, thinned: np.ndarray, pose: Pose) -> bool:
        key = self.counts.keyframes
        t0 = time.perf_counter()
        odom = scan.sensor_odometry() if self.cfg.use_odometry else None
        if key == 0:
            self.graph.add_keyframe(key, pose, prior=True)
        else:
            prev = self._keyframes[-1]
            prev_pose = self.graph.pose(prev.key)
            measured = prev_pose.between(pose)
            self.graph.add_keyframe(key, pose)
            match = self._last_match
            usable = match is not None and (match.success or match.degenerate)
            if usable:
                # Odometry only seeded this match; adding it as a factor too would
                # count it twice, and wheel odometry with its timing jitter pulls
                # a good match off by degrees while turning.
                cov = match.graph_covariance(_MIN_XY_SIGMA_M, _MIN_THETA_SIGMA_RAD)
                self.graph.add_between(prev.key, key, measured, cov, "match")
            if not usable or match.degenerate:
                if odom is not None and self._kf_odom is not None:
                    # Odometry pins what a failed or degenerate match cannot.
                    odelta = self._kf_odom.between(odom)
                    self.graph.add_between(prev.key, key, odelta, _odometry_covariance(odelta, self.cfg.motion), "odometry")
                elif not usable:
                    # Neither a match nor odometry: a weak motion prior keeps the graph connected.
                    cov = _odometry_covariance(measured, self.cfg.motion) * 25.0
                    self.graph.add_between(prev.key, key, measured, cov, "odometry")
        self.graph.update()
        self.times.graph += time.perf_counter() - t0
        self._kf_odom = odom
        submap = key // self.grid_cfg.submap_keyframes
        self._anchors.setdefault(submap, key)
        self._keyframes.append(_Keyframe(key, scan.stamp, thinned, submap))
        self.counts.keyframes += 1
        loop_closed = self._close_loops(key, thinned)
        t0 = time.perf_counter()
        self._reference = self.matcher.prepare(self._local_map_points())
        self.times.matching += time.perf_counter() - t0
        return loop_closed

    def _close_loops(self, key: int, thinned: np.ndarray) -> bool:
        if self.loops is None:
            return False
        t0 = time.perf_counter()
        self.loops.add_keyframe(key, thinned)
        closed = False
        if key % self.cfg.loop_closure.every_n_keyframes == 0:
            for c in self.loops.detect(key, self.graph):
                self.graph.add_loop(c.i, c.j, c.measured, c.covariance)
                closed = True
        if closed:
            self.graph.update()
            self.counts.loop_closures = sum(1 for c in self.graph.closures() if getattr(c, "active", True))
        self.times.loop_closure += time.perf_counter() - t0
        self._grid_stale = self._grid_stale or closed
        # Re-composing costs time in proportion to the whole map, and closures
        # come in bursts while revisiting: follow them at a bounded rate.
        if self._grid_stale and key - self._recomposed_at >= self.grid_cfg.recompose_every_keyframes:
            self._recompose_grid()
        return closed

    def _recompose_grid(self) -> None:
        self._grid_stale = False
        self._recomposed_at = self.counts.keyframes
        t0 = time.perf_counter()
        anchors = {sub: self.graph.pose(key) for sub, key in self._anchors.items()}
        if self.grid.update_anchors(anchors):
            self.counts.grid_recompositions += 1
        self.times.grid += time.perf_counter() - t0

    def _local_map_points(self) -> np.ndarray:
        clouds = [self.graph.pose(kf.key).transform(kf.points) for kf in self._keyframes if len(kf.points)]
        if not clouds:
            return np.empty((0, 2))
        points = np.concatenate(clouds)
        # Only points a next scan can reach matter. Normally that is all of
        # them; after a divergence (timing jumps, a kidnapped robot) the last
        # keyframes can lie hundreds of metres apart, and the matcher's field
        # over all of them would not fit in memory.
        centre = self.graph.pose(self._keyframes[-1].key)
        reach = self.cfg.matcher.max_point_range_m + self.cfg.matcher.search_xy_m + 1.0
        d = points - (centre.x, centre.y)
        return points[np.einsum("ij,ij->i", d, d) <= reach * reach]

    def _remember(self, scan: Scan, pose: Pose) -> None:
        # Velocity over at least VELOCITY_BASELINE_S: over one scan period, a
        # host stamp's jitter (a live sensor, a replay) divides a small motion
        # by a tiny dt, and the prior it feeds predicts the robot metres away.
        while len(self._recent) > 1 and scan.stamp - self._recent[1][0] >= VELOCITY_BASELINE_S:
            self._recent.popleft()
        if self._recent:
            t_old, p_old = self._recent[0]
            dt = scan.stamp - t_old
            if dt > 1e-6:
                d = p_old.between(pose)
                self._velocity = Pose(d.x / dt, d.y / dt, d.theta / dt)
        self._recent.append((scan.stamp, pose))
        self._last_pose = pose
        self._last_stamp = scan.stamp
        self._last_odom = scan.sensor_odometry() if self.cfg.use_odometry else None

    def _localize(self, scan, points, kf, relative, pose, is_keyframe, score, loop_closed, quality) -> LocalizedScan:
        endpoints = pose.transform(points)
        t0 = time.perf_counter()
        labels = self.grid.label_readings(endpoints)
        static, dynamic, unlabelled = np.bincount(labels, minlength=3)[:3]
        self.counts.readings_static += int(static)
        self.counts.readings_dynamic += int(dynamic)
        self.counts.readings_unlabelled += int(unlabelled)
        t1 = time.perf_counter()
        if quality is PoseQuality.FAILED:
            # A scan cast from a pose nobody matched would carve free space
            # through walls and turn them transient for good.
            self.counts.grid_updates_skipped += 1
        else:
            anchor_key = self._anchors[kf.submap]
            anchor = self.graph.pose(anchor_key)
            limit = self.grid_cfg.max_range_clear_m
            free = scan.free_points(limit) if limit > 0 else np.empty((0, 2))
            # No-return beams between two returns are free up to a bound their
            # neighbours give (Scan.flanked_free_points), whatever max_range_clear_m.
            bounded = scan.flanked_free_points(self.grid_cfg.free_margin_m) if self.grid_cfg.clear_flanked_no_returns else None
            self.grid.insert(kf.submap, anchor, anchor.between(pose), points, free, bounded)
        t2 = time.perf_counter()
        self.times.labelling += t1 - t0
        self.times.grid += t2 - t1
        return LocalizedScan(
            scan=scan,
            pose=pose,
            key=kf.key,
            relative=relative,
            endpoints=endpoints,
            beams=np.flatnonzero(scan.valid),
            labels=labels,
            is_keyframe=is_keyframe,
            match_score=score,
            loop_closed=loop_closed,
            pose_quality=quality,
        )

    # -------------------------------------------------- the objects' view
    def keyframe_pose(self, key: int) -> Pose:
        """Latest optimized pose of a keyframe (for re-projecting old readings)."""
        return self.graph.pose(key)

    def keyframe_covariance(self, key: int) -> np.ndarray | None:
        try:
            return self.graph.marginal_covariance(key)
        except Exception:  # noqa: BLE001 - a marginal is a refinement, never a reason to stop
            return None

    # ------------------------------------------------------------ the end
    def finish(self) -> None:
        """Final batch optimisation; the grid follows the final poses."""
        if self._finished or self.counts.keyframes == 0:
            self._finished = True
            return
        t0 = time.perf_counter()
        if self.cfg.graph.final_batch:
            self.graph.finalize()
        self.times.graph += time.perf_counter() - t0
        self._recompose_grid()
        self._finished = True

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) stamps and (n,3) sensor poses of every scan, from the latest keyframe estimates."""
        stamps = np.asarray(self.trajectory.stamps)
        if not len(stamps):
            return stamps, np.empty((0, 3))
        keys = np.asarray(self.trajectory.keys)
        rel = np.asarray(self.trajectory.relative)
        kf = self.graph.poses()
        base = np.array([kf[k].as_array() for k in range(self.counts.keyframes)])[keys]
        c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
        out = np.empty_like(rel)
        out[:, 0] = base[:, 0] + c * rel[:, 0] - s * rel[:, 1]
        out[:, 1] = base[:, 1] + s * rel[:, 0] + c * rel[:, 1]
        out[:, 2] = (base[:, 2] + rel[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return stamps, out
