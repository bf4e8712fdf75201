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
from objectmap.geometry import covariance_in_frame
from objectmap.slam import kernels
from objectmap.slam.graph import PoseGraph
from objectmap.slam.grid import OccupancyGrid
from objectmap.slam.local_grid import LocalGrid
from objectmap.slam.loop_closure import LoopCloser
from objectmap.slam.matching import make_matcher, voxel_downsample
from objectmap.types import LocalizedScan, Pose, PoseQuality, ReadingLabel, Scan



#: The shortest stretch of time a constant-velocity estimate is taken over (s).
VELOCITY_BASELINE_S = 0.1
#: A scan with fewer points is never searched wide: a few returns (a person's legs on a narrow
#: laser) fit somewhere in a 2.5 m window, and a wrong fit there moves the robot by metres.
_WIDE_SEARCH_MIN_POINTS = 20
#: grid.local.mode auto judges the map blind only over at least this many recent scans.
_BLIND_MIN_SCANS = 10
#: A scan-to-scan step this small is a robot standing still: its prior ("where it was") is right.
_STILL_M = 0.01
_STILL_RAD = math.radians(0.5)
#: Stamps closer than this say nothing about time (zero, repeated or clamped stamps).
_MIN_STAMP_STEP_S = 1e-6


#: A match that explains this share of a scan is trusted to say where a robot is in a whole map (a resumed
#: run's start, a global fix): a narrow match can fit a wrong place with a third of its points on walls.
TRUSTED_MATCH_SCORE = 0.6


def _rounded(p: Pose) -> list[float]:
    return [round(p.x, 5), round(p.y, 5), round(p.theta, 6)]


def _is_still(step: Pose) -> bool:
    return step.translation_norm() <= _STILL_M and abs(step.theta) <= _STILL_RAD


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


#: A later guess's match replaces an earlier one of the same kind only if it
#: explains this much more of the scan: guesses come best first.
_SCORE_MARGIN = 0.05


def _better(a, b) -> bool:
    """Is match ``a`` better than ``b``, found from an earlier guess? Success
    first, then an aligned but degenerate match, then clearly more inliers."""
    ra, rb = (a.success, a.degenerate), (b.success, b.degenerate)
    return ra > rb or (ra == rb and a.score > b.score + _SCORE_MARGIN)


def _settled(match, guess: "_Guess") -> bool:
    """Nothing to gain from other guesses or a wider window: a match that
    aligned the scan, pinned or blind along some axis, with its optimum
    inside the window. Odometry is trusted along the axis a degenerate match
    cannot see, so there only the pinned axes' edges count; from a motion
    model, a degenerate match on any edge is as often a wrong one (part of
    the scan on part of the map) as a corridor."""
    if not (match.success or match.degenerate):
        return False
    return not (match.edge_on_pinned_axes() if guess.source == "odometry" else match.at_window_edge)


def _odometry_covariance(delta: Pose, cfg) -> np.ndarray:
    sxy = 0.01 + cfg.odom_xy_sigma_m * delta.translation_norm()
    sth = (
        math.radians(0.5)
        + math.radians(cfg.odom_theta_sigma_deg) * abs(delta.theta)
        + math.radians(cfg.odom_theta_sigma_deg_per_m) * delta.translation_norm()
    )
    return np.diag([sxy**2, sxy**2, sth**2])


# A motion-model guess (no odometry) is off by up to its own size: a robot
# that moved 1 m last step may stop or turn. Floors keep a still robot's
# window as wide as the configured one.
_MOTION_MODEL_FRACTION = 0.5
_MOTION_MODEL_FLOOR_XY_M = 0.1
_MOTION_MODEL_FLOOR_THETA_RAD = math.radians(5.0)


@dataclass(frozen=True)
class _Guess:
    """Where the scan probably is, how far off that may be (covariance in
    map axes) and who said so."""

    pose: Pose
    covariance: np.ndarray
    source: str  # "odometry", "motion" or "stationary"


def _motion_covariance(step: Pose) -> np.ndarray:
    sxy = _MOTION_MODEL_FLOOR_XY_M + _MOTION_MODEL_FRACTION * step.translation_norm()
    sth = _MOTION_MODEL_FLOOR_THETA_RAD + _MOTION_MODEL_FRACTION * abs(step.theta)
    return np.diag([sxy**2, sxy**2, sth**2])


class Slam:
    """The SLAM stage: ``step(scan) -> LocalizedScan`` once per scan, then ``finish()``."""

    def __init__(self, cfg: SlamConfig | None = None, grid_cfg: GridConfig | None = None) -> None:
        self.cfg = cfg or SlamConfig()
        self.grid_cfg = grid_cfg or GridConfig()
        self.matcher = make_matcher(self.cfg.matcher)
        self.graph = PoseGraph(self.cfg.graph, self.cfg.loop_closure)
        self.loops = LoopCloser(self.cfg.loop_closure, self._closure_matcher()) if self.cfg.loop_closure.enabled else None
        self.grid = OccupancyGrid(self.grid_cfg)
        local = self.grid_cfg.local
        self.local_grid = LocalGrid(self.grid_cfg) if local.mode != "map" else None
        self._recent_pinned: deque[tuple[float, bool]] = deque()  # (stamp, pose pinned) over blind_window_s
        self._unpinned_share: float | None = None  # of those scans, once there are enough to judge
        self._blind = local.mode == "local"
        self._pinned = True  # the last localized scan's pose was pinned (see localize)
        self.times = StageTimes()
        self.counts = SlamCounts()
        self.trajectory = _Trajectory()
        self._keyframes: deque[_Keyframe] = deque(maxlen=self.cfg.matcher.local_map_keyframes)
        self._saved_keyframes: list[tuple[float, np.ndarray]] = []  # every keyframe's (stamp, thinned points)
        self._start_search = None  # resumed without a start pose: finds the first scan in the map (resume)
        self._resumed: dict | None = None  # how a resumed run started, for run.json
        self._anchors: dict[int, int] = {}  # submap id -> anchor keyframe key
        self._reference = None
        self._last_match = None
        self._last_pose: Pose | None = None
        self._last_odom: Pose | None = None
        self._last_stamp: float | None = None
        self._velocity = Pose()  # per second, for logs without odometry
        self._velocity_valid = False  # False while the stamps cannot tell a velocity (zero, equal, backwards)
        self._last_step = Pose()  # the last scan-to-scan motion, the motion model where stamps say nothing
        self._recent: deque[tuple[float, Pose]] = deque()  # (stamp, pose) over the last VELOCITY_BASELINE_S
        self._kf_odom: Pose | None = None
        self._finished = False
        self._grid_stale = False
        self._recomposed_at = 0
        # loop_closure.on_next_scan: the last keyframe's key, points and scan, until its closure search has run
        self._pending_loops: tuple[int, np.ndarray, Scan] | None = None
        # localize -> integrate: the scan localized last, its sensor-frame points and keyframe
        self._pending_insert: tuple[LocalizedScan, np.ndarray, _Keyframe] | None = None
        kernels.warm_up()  # here, not in the first scan's step (about 0.5 s when loaded from numba's cache)

    def _closure_matcher(self):
        """The front end's matcher at the loop closer's (coarser) resolution:
        a closure window is metres wide and its pyramid is built per submap."""
        m, lc = self.cfg.matcher, self.cfg.loop_closure
        fine = max(m.fine_resolution_m, lc.resolution_m)
        cfg = m.model_copy(update={"fine_resolution_m": fine, "coarse_resolution_m": max(m.coarse_resolution_m, 4 * fine)})
        return make_matcher(cfg)

    # ------------------------------------------------------------ one scan
    def step(self, scan: Scan) -> LocalizedScan:
        """Localize the scan, label its readings, then map it (every reading an obstacle)."""
        localized = self.localize(scan)
        self.integrate(localized)
        return localized

    def localize(self, scan: Scan) -> LocalizedScan:
        """Register the scan and label its readings against the grid as it
        stands; :meth:`integrate` must follow before the next scan. In
        between, the object stages decide which readings are movers, whose
        endpoints the map must not learn."""
        if self._pending_insert is not None:
            raise RuntimeError(f"Slam.localize: scan {self._pending_insert[0].scan.index} was localized but never "
                               "integrated (call Slam.integrate after each localize)")
        points = scan.points()
        near = points[np.einsum("ij,ij->i", points, points) <= self.cfg.matcher.max_point_range_m**2]
        thinned = voxel_downsample(near, self.cfg.matcher.voxel_m) if len(near) else near
        loop_closed = self._close_pending_loops()
        previous = self._last_pose
        pose, score, quality = self._register(thinned, self._predict(scan))
        if self._start_search is not None:
            pose, score, quality = self._find_start(thinned, pose, score, quality)
        # A degenerate match leaves the map unpinned only if something fills in its blind axis badly: not
        # odometry (_register fuses it), nor "where it was" for a robot that stands still.
        still = previous is not None and _is_still(previous.between(pose))
        self._pinned = quality is PoseQuality.CONSTRAINED or (
            quality is PoseQuality.DEGENERATE and ((self.cfg.use_odometry and scan.odometry is not None) or still))
        is_keyframe = self._needs_keyframe(pose, scan.stamp)
        if is_keyframe:
            loop_closed = self._add_keyframe(scan, thinned, pose) or loop_closed
            pose = self.graph.pose(self._keyframes[-1].key)
        kf = self._keyframes[-1]
        relative = self.graph.pose(kf.key).between(pose)
        if self._pending_loops is None:
            self._remember(scan, pose)
        # else the motion model learns this keyframe's pose once its closure search may have moved it
        self.trajectory.stamps.append(scan.stamp)
        self.trajectory.keys.append(kf.key)
        self.trajectory.relative.append((relative.x, relative.y, relative.theta))
        self.counts.scans += 1
        return self._localize(scan, points, kf, relative, pose, is_keyframe, score, loop_closed, quality)

    def _predict(self, scan: Scan) -> list[_Guess]:
        """Initial guesses, best first: odometry when the log has it, then
        the motion model; without odometry, the motion model and "where it
        was".

        The motion model is constant velocity when the stamps can say how
        long the step took, and otherwise the last step repeated: corrected
        logs carry zero, equal or garbage stamps, and a rate nobody can
        assume, so nothing here divides by a time that may be zero."""
        if self._last_pose is None:
            return [_Guess(Pose(), np.diag([1e-4, 1e-4, 1e-4]), "stationary")]
        guesses = []
        odom = scan.sensor_odometry() if self.cfg.use_odometry else None
        if odom is not None and self._last_odom is not None:
            step = self._last_odom.between(odom)
            pose = self._last_pose.compose(step)
            cov = covariance_in_frame(_odometry_covariance(step, self.cfg.motion), self._last_pose.theta)
            guesses.append(_Guess(pose, cov, "odometry"))
        motion = None
        if self.cfg.motion.model == "constant_velocity":
            step = self._motion_step(scan.stamp)
            if step is not None:
                pose = self._last_pose.compose(step)
                motion = _Guess(pose, covariance_in_frame(_motion_covariance(step), self._last_pose.theta), "motion")
                guesses.append(motion)
        if not guesses or guesses[0].source != "odometry":
            # Odometry stalls and then jumps (MIT CSAIL: 0 for four scans, then
            # 50° at once); the motion model covers that, standing still
            # only a log without odometry, and only when "where it was" lies
            # outside the motion guess's own window (else it searched there).
            still = _Guess(self._last_pose, _motion_covariance(self._last_step), "stationary")
            if motion is None or not self._inside_window(still.pose, motion):
                guesses.append(still)
        return guesses

    def _inside_window(self, pose: Pose, guess: _Guess) -> bool:
        xy_m, theta_deg = self._window(guess)
        d = guess.pose.between(pose)
        return max(abs(d.x), abs(d.y)) <= 0.5 * xy_m and abs(math.degrees(d.theta)) <= 0.5 * theta_deg

    def _motion_step(self, stamp: float) -> Pose | None:
        """The constant-velocity step to ``stamp``: velocity × Δt with usable
        stamps, else the last step again; None for a robot that stood still."""
        dt = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        if self._velocity_valid and dt > _MIN_STAMP_STEP_S:
            v = self._velocity
            step = Pose(v.x * dt, v.y * dt, v.theta * dt)
        else:
            step = self._last_step
        if step.translation_norm() < 1e-4 and abs(step.theta) < 1e-4:
            return None
        return step

    def _register(self, thinned: np.ndarray, guesses: list[_Guess]) -> tuple[Pose, float, PoseQuality]:
        if self._reference is None:
            self._last_match = None
            return guesses[0].pose, float("nan"), PoseQuality.CONSTRAINED
        t0 = time.perf_counter()
        m = self.cfg.matcher
        match, used = None, guesses[0]
        for guess in guesses:
            xy_m, theta_deg = self._window(guess)
            trial = self.matcher.match(thinned, self._reference, guess.pose, search_xy_m=xy_m, search_theta_deg=theta_deg)
            if match is None or _better(trial, match):
                match, used = trial, guess
            if _settled(match, used):
                break
        else:
            # No guess matched inside its window, or the best pose sat on the
            # window's edge: the robot went farther than the prior allows
            # (a long step between sparse scans, a slipping wheel). Search wide
            # before giving up rather than mapping from a wrong pose.
            xy_m, theta_deg = self._window(used)
            if (m.wide_search_xy_m > xy_m or m.wide_search_theta_deg > theta_deg) and len(thinned) >= _WIDE_SEARCH_MIN_POINTS:
                self.counts.wide_searches += 1
                trial = self.matcher.match(
                    thinned, self._reference, used.pose,
                    search_xy_m=max(xy_m, m.wide_search_xy_m), search_theta_deg=max(theta_deg, m.wide_search_theta_deg),
                    max_search_points=m.wide_search_points,
                )  # fmt: skip
                # Only a match that pins every axis: a degenerate one, metres and tens of degrees from every
                # prior, is as often part of the scan laid on part of the map (a narrow laser in a room turned
                # by 37° at once), and a wrong heading bends the map for good.
                if trial.success and _better(trial, match):
                    match = trial
        self.times.matching += time.perf_counter() - t0
        self._last_match = match
        if match.success:
            return match.pose, match.score, PoseQuality.CONSTRAINED
        if match.degenerate:
            # Right across the corridor, blind along it: the prior keeps what
            # the scan cannot see.
            self.counts.matches_degenerate += 1
            return match.fused_with(used.pose, used.covariance), match.score, PoseQuality.DEGENERATE
        self.counts.matches_failed += 1
        return guesses[0].pose, match.score, PoseQuality.FAILED

    def _window(self, guess: _Guess) -> tuple[float, float]:
        """Search half-widths for a guess: as many σ of its uncertainty as
        configured, never narrower than the configured window."""
        m = self.cfg.matcher
        k = m.prior_window_sigmas
        sxy = math.sqrt(max(float(np.linalg.eigvalsh(guess.covariance[:2, :2])[-1]), 0.0))
        sth = math.degrees(math.sqrt(max(float(guess.covariance[2, 2]), 0.0)))
        xy = min(max(m.search_xy_m, k * sxy), max(m.search_xy_m, m.wide_search_xy_m))
        th = min(max(m.search_theta_deg, k * sth), max(m.search_theta_deg, m.wide_search_theta_deg), 180.0)
        return xy, th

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
                g = self.cfg.graph
                cov = match.graph_covariance(g.match_min_xy_sigma_m, math.radians(g.match_min_theta_sigma_deg))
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
        self._saved_keyframes.append((scan.stamp, thinned))  # what a saved state needs to close loops later
        self.counts.keyframes += 1
        if self.cfg.loop_closure.on_next_scan:
            self._pending_loops = (key, thinned, scan)
            loop_closed = False
        else:
            loop_closed = self._close_loops(key, thinned)
        self._prepare_reference()
        return loop_closed

    def _prepare_reference(self) -> None:
        t0 = time.perf_counter()
        self._reference = self.matcher.prepare(self._local_map_points())
        self.times.matching += time.perf_counter() - t0

    def _close_pending_loops(self) -> bool:
        """The last keyframe's closure search (loop_closure.on_next_scan),
        before this scan is registered. A closure moves the local map's
        keyframes, so the reference is built again, and the motion model
        learns the keyframe's pose as it stands now: both as they would have
        been after the search in the keyframe's own scan."""
        if self._pending_loops is None:
            return False
        key, thinned, scan = self._pending_loops
        self._pending_loops = None
        closed = self._close_loops(key, thinned)
        if closed:
            self._prepare_reference()
        self._remember(scan, self.graph.pose(key))
        return closed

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
            st = self.loops.stats
            self.counts.loop_matches = st.matches
            self.counts.loop_candidates_uninformative = st.uninformative
            self.counts.loop_matches_deferred = st.deferred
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

    def _recompose_grid(self, *, now: bool = False) -> None:
        """Move the grid's submaps to the optimized anchors: at once (the end
        of the log, or recompose_cells_per_scan = 0), else deferred and
        spread over the next scans (OccupancyGrid.request_recompose)."""
        self._grid_stale = False
        self._recomposed_at = self.counts.keyframes
        t0 = time.perf_counter()
        anchors = {sub: self.graph.pose(key) for sub, key in self._anchors.items()}
        if now or self.grid_cfg.recompose_cells_per_scan == 0:
            moved = self.grid.update_anchors(anchors)
        else:
            moved = self.grid.request_recompose(anchors)
        if moved:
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
        self._velocity_valid = False
        if self._recent:
            t_old, p_old = self._recent[0]
            dt = scan.stamp - t_old
            if dt > _MIN_STAMP_STEP_S:
                d = p_old.between(pose)
                self._velocity = Pose(d.x / dt, d.y / dt, d.theta / dt)
                self._velocity_valid = True
        if self._last_pose is not None:
            self._last_step = self._last_pose.between(pose)
        self._recent.append((scan.stamp, pose))
        self._last_pose = pose
        self._last_stamp = scan.stamp
        self._last_odom = scan.sensor_odometry() if self.cfg.use_odometry else None

    def _localize(self, scan, points, kf, relative, pose, is_keyframe, score, loop_closed, quality) -> LocalizedScan:
        endpoints = pose.transform(points)
        t0 = time.perf_counter()
        if self.grid.recomposing:
            self.grid.advance(self.grid_cfg.recompose_cells_per_scan)
        t_adv = time.perf_counter()
        self._judge_blindness(scan.stamp, self._pinned)
        if self._blind:
            labels, occupied, seen_free = self.local_grid.read_readings(endpoints)
            # A short memory cannot learn porous clutter: a leaf lands on cells seen free a moment ago. A lone
            # return, on no surface with its neighbours, is no evidence of a body there.
            labels[(labels == ReadingLabel.DYNAMIC) & ~scan.on_surface()] = ReadingLabel.UNLABELLED
            self.counts.scans_labelled_by_local_grid += 1
        else:
            labels, occupied, seen_free = self.grid.read_readings(endpoints)
            self.counts.scans_labelled_by_map += 1
        static, dynamic, unlabelled = np.bincount(labels, minlength=3)[:3]
        self.counts.readings_static += int(static)
        self.counts.readings_dynamic += int(dynamic)
        self.counts.readings_unlabelled += int(unlabelled)
        t1 = time.perf_counter()
        self.times.labelling += t1 - t_adv
        self.times.grid += t_adv - t0
        localized = LocalizedScan(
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
            occupied=occupied,
            seen_free=seen_free,
        )
        self._pending_insert = (localized, points, kf)
        return localized

    def _judge_blindness(self, stamp: float, pinned: bool) -> None:
        """grid.local.mode auto: the map is blind while most recent scans were not pinned (a smeared map labels
        everything transient), and sees again once fewer than half that share are."""
        local = self.grid_cfg.local
        if local.mode != "auto":
            return
        recent = self._recent_pinned
        recent.append((stamp, pinned))
        while len(recent) > 1 and (stamp - recent[0][0] > local.blind_window_s or stamp < recent[0][0]):
            recent.popleft()
        # Judged once the window holds enough scans to say (a log's first scans, frozen stamps).
        if len(recent) < _BLIND_MIN_SCANS:
            self._unpinned_share = None
            return
        self._unpinned_share = bad = 1.0 - sum(ok for _, ok in recent) / len(recent)
        if self._blind:
            self._blind = bad >= 0.5 * local.blind_fraction
        else:
            self._blind = bad > local.blind_fraction

    @property
    def labels_from_local_grid(self) -> bool:
        """Whether the last scan's readings were labelled by the local grid (the map was blind)."""
        return self._blind

    def integrate(self, localized: LocalizedScan, keep_out: np.ndarray | None = None) -> None:
        """Map the scan :meth:`localize` returned last. ``keep_out`` (one bool
        per reading) marks readings whose endpoints are no evidence of
        structure (a mover's): their beams still clear the space before them."""
        pending = self._pending_insert
        if pending is None or pending[0] is not localized:
            raise RuntimeError("Slam.integrate: expected the scan returned by the last Slam.localize")
        _, points, kf = pending
        if keep_out is not None:
            keep_out = np.asarray(keep_out, dtype=bool).reshape(-1)
            if len(keep_out) != len(points):
                raise ValueError(f"Slam.integrate: keep_out has {len(keep_out)} entries for {len(points)} readings "
                                 f"of scan {localized.scan.index}")
        self._pending_insert = None
        t0 = time.perf_counter()
        scan = localized.scan
        limit = self.grid_cfg.max_range_clear_m
        free = scan.free_points(limit) if limit > 0 else np.empty((0, 2))
        # No-return beams between two returns are free up to a bound their
        # neighbours give (Scan.flanked_free_points), whatever max_range_clear_m.
        bounded = scan.flanked_free_points(self.grid_cfg.free_margin_m) if self.grid_cfg.clear_flanked_no_returns else None
        hits = None if keep_out is None or not keep_out.any() else ~keep_out
        if self.local_grid is not None and self._local_grid_wanted():
            # A failed match's pose goes in too: the local grid forgets a smear in seconds.
            self.local_grid.insert(scan.stamp, localized.pose, points,
                                   free if bounded is None else np.concatenate((free, bounded)), hits)
        if localized.pose_quality is PoseQuality.FAILED:
            # A scan cast from a pose nobody matched would carve free space
            # through walls and turn them transient for good.
            self.counts.grid_updates_skipped += 1
        else:
            anchor = self.graph.pose(self._anchors[kf.submap])
            self.grid.insert(kf.submap, anchor, anchor.between(localized.pose), points, free, bounded, hits)
        self.times.grid += time.perf_counter() - t0

    def _local_grid_wanted(self) -> bool:
        """Keep the local grid up to date while it labels, or could soon: from half the blind share on, so it
        holds a few seconds of evidence when the map goes blind; never while matches pin every scan."""
        if self._blind or self.grid_cfg.local.mode == "local":
            return True
        share = self._unpinned_share
        return share is not None and share >= 0.5 * self.grid_cfg.local.blind_fraction

    # ------------------------------------------ saved state (objectmap.slam.state)
    @property
    def finished(self) -> bool:
        return self._finished

    def state_arrays(self) -> dict[str, np.ndarray]:
        """What it takes to continue mapping, as plain arrays: the graph, every keyframe's thinned scan, the
        grid with its records and every scan's pose relative to its keyframe. Call after :meth:`finish`."""
        if not self._finished:
            raise RuntimeError("Slam.state_arrays: call finish() first")
        clouds = [pts for _, pts in self._saved_keyframes]
        lengths = np.array([len(c) for c in clouds], dtype=np.int64)
        out = {
            **self.graph.state_arrays(),
            **self.grid.state_arrays(),
            "kf_stamps": np.array([t for t, _ in self._saved_keyframes], dtype=np.float64),
            "kf_point_offsets": np.concatenate(([0], np.cumsum(lengths))).astype(np.int64),
            "kf_points": np.concatenate(clouds).astype(np.float64) if clouds else np.empty((0, 2)),
            **self._closure_clouds(),
            "anchor_submaps": np.array(list(self._anchors), dtype=np.int64),
            "anchor_keys": np.array(list(self._anchors.values()), dtype=np.int64),
            "scan_stamps": np.asarray(self.trajectory.stamps, dtype=np.float64),
            "scan_keys": np.asarray(self.trajectory.keys, dtype=np.int64),
            "scan_relative": np.asarray(self.trajectory.relative, dtype=np.float64).reshape(-1, 3),
        }
        return out

    def _closure_clouds(self) -> dict[str, np.ndarray]:
        """The loop closer's own (re-thinned) keyframe clouds: stored, so a resumed run need not thin them again."""
        if self.loops is None:
            return {}
        clouds = [self.loops.cloud(k) for k in range(self.counts.keyframes)]
        lengths = np.array([len(c) for c in clouds], dtype=np.int64)
        return {"lc_point_offsets": np.concatenate(([0], np.cumsum(lengths))).astype(np.int64),
                "lc_points": np.concatenate(clouds).astype(np.float64) if clouds else np.empty((0, 2))}

    def resume(self, a: dict[str, np.ndarray], start: Pose | None = None, search=None) -> None:
        """Continue the run whose :meth:`state_arrays` ``a`` holds, on this fresh Slam: new keyframes extend its
        graph (the first matched against its last keyframes, later ones closing loops with any of them) and its
        grid. ``start`` is the pose of the next scan in the map; without it, where the saved run's last scan was,
        unless the next scan does not match there and ``search`` (thinned points -> a match in the map, or None;
        :class:`objectmap.slam.relocalize.GlobalSearch`) finds it elsewhere.
        Raises ValueError for arrays that do not fit together."""
        if self.counts.scans or self.counts.keyframes:
            raise RuntimeError("Slam.resume: this Slam has already processed scans")
        keys = np.asarray(a["kf_keys"])
        k = len(keys)
        if not np.array_equal(keys, np.arange(k)):
            raise ValueError("kf_keys must be 0, 1, ... in order")
        offsets, points = np.asarray(a["kf_point_offsets"]), np.asarray(a["kf_points"], dtype=np.float64)
        if (len(offsets) != k + 1 or len(a["kf_stamps"]) != k or offsets[0] != 0 or offsets[-1] != len(points)
                or (np.diff(offsets) < 0).any() or points.ndim != 2 or points.shape[1] != 2):
            raise ValueError("kf_point_offsets, kf_stamps and kf_points do not describe one cloud per keyframe")
        n = len(a["scan_stamps"])
        if np.shape(a["scan_keys"]) != (n,) or np.shape(a["scan_relative"]) != (n, 3) or k == 0 or n == 0:
            raise ValueError("scan_stamps, scan_keys and scan_relative must describe the same scans (at least one)")
        if (np.asarray(a["scan_keys"]) >= k).any() or (np.asarray(a["scan_keys"]) < 0).any():
            raise ValueError("scan_keys names keyframes that kf_keys does not list")
        if len(a["anchor_submaps"]) != len(a["anchor_keys"]) or (np.asarray(a["anchor_keys"]) >= k).any():
            raise ValueError("anchor_submaps and anchor_keys do not name one keyframe per submap")
        self.graph.restore(a)
        self.grid.restore_arrays(a)
        self._anchors = {int(s): int(key) for s, key in zip(a["anchor_submaps"], a["anchor_keys"], strict=True)}
        lc = None
        if "lc_points" in a and "lc_point_offsets" in a:
            lc_off, lc_pts = np.asarray(a["lc_point_offsets"]), np.asarray(a["lc_points"], dtype=np.float64)
            if len(lc_off) == k + 1 and lc_off[0] == 0 and lc_off[-1] == len(lc_pts) and (np.diff(lc_off) >= 0).all():
                lc = (lc_off, lc_pts)
            else:
                raise ValueError("lc_point_offsets and lc_points do not describe one cloud per keyframe")
        for key in range(k):
            stamp, pts = float(a["kf_stamps"][key]), points[offsets[key]:offsets[key + 1]]
            self._saved_keyframes.append((stamp, pts))
            if self.loops is not None:
                if lc is None:
                    self.loops.add_keyframe(key, pts)
                else:
                    self.loops.add_keyframe(key, lc[1][lc[0][key]:lc[0][key + 1]], thinned=True)
            if key >= k - self._keyframes.maxlen:
                self._keyframes.append(_Keyframe(key, stamp, pts, key // self.grid_cfg.submap_keyframes))
        self.counts.keyframes = self._recomposed_at = k
        self.trajectory.stamps = [float(t) for t in a["scan_stamps"]]
        self.trajectory.keys = [int(key) for key in a["scan_keys"]]
        self.trajectory.relative = [tuple(float(v) for v in r) for r in a["scan_relative"]]
        source = "initial_pose"
        if start is None:
            last = self.graph.pose(self.trajectory.keys[-1])
            start = last.compose(Pose(*self.trajectory.relative[-1]))
            source, self._start_search = "last_pose", search
        self._resumed = {"mode": "continue", "start": {"source": source, "pose": _rounded(start)}}
        self._last_pose = start
        self._prepare_reference()

    def _find_start(self, thinned: np.ndarray, pose: Pose, score: float, quality: PoseQuality):
        """A resumed run's first scan, when it did not match where the saved run stopped: found by the global
        search, then matched against the saved keyframes nearest to it, the last of which the first new
        keyframe hangs on."""
        search, self._start_search = self._start_search, None
        if quality is PoseQuality.CONSTRAINED and score >= TRUSTED_MATCH_SCORE:
            return pose, score, quality
        fix = search(thinned)
        if fix is None or not fix.score > (score if math.isfinite(score) else 0.0):
            self._resumed["start"]["matched"] = bool(quality is PoseQuality.CONSTRAINED)
            return pose, score, quality
        here = fix.pose
        poses = self.graph.poses()
        keys = sorted(poses, key=lambda k: -poses[k].between(here).translation_norm())[-self._keyframes.maxlen:]
        self._keyframes.clear()
        for key in keys:  # nearest last
            stamp, pts = self._saved_keyframes[key]
            self._keyframes.append(_Keyframe(key, stamp, pts, key // self.grid_cfg.submap_keyframes))
        self._last_pose = here
        self._prepare_reference()
        guess = _Guess(here, np.array(fix.covariance), "stationary")
        pose, score, quality = self._register(thinned, [guess])
        self._resumed["start"] = {"source": "global_search", "pose": _rounded(pose), "score": round(float(score), 4)}
        return pose, score, quality

    def report(self) -> dict | None:
        """run.json's ``localization`` for a resumed run (how it started); None for a run from nothing."""
        return self._resumed

    # -------------------------------------------------- the objects' view
    def keyframe_pose(self, key: int) -> Pose:
        """Latest optimized pose of a keyframe (for re-projecting old readings)."""
        return self.graph.pose(key)

    def keyframe_covariance(self, key: int) -> np.ndarray | None:
        """The marginal of a keyframe, or None when GTSAM cannot give one: an
        indeterminate linear system (gtsam's IndeterminantLinearSystemException,
        which its Python binding raises as RuntimeError). A marginal refines
        the object stages; it is never a reason to stop. Asking for a keyframe
        that does not exist is a caller's bug and raises."""
        try:
            return self.graph.marginal_covariance(key)
        except RuntimeError:
            return None

    # ------------------------------------------------------------ the end
    def finish(self) -> None:
        """Final batch optimisation; the grid follows the final poses."""
        if self._finished or self.counts.keyframes == 0:
            self._finished = True
            return
        self._close_pending_loops()
        t0 = time.perf_counter()
        if self.cfg.graph.final_batch:
            self.graph.finalize()
        self.times.graph += time.perf_counter() - t0
        self._recompose_grid(now=True)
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
