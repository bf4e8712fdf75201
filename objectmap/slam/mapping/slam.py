"""The SLAM stage: one scan localized (registered, keyframed), its readings labelled against the map or the
local grid, then mapped; the final batch at the end and every scan's pose from the optimized keyframes."""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from objectmap.config import GridConfig, SlamConfig
from objectmap.slam import kernels
from objectmap.slam.graph import PoseGraph
from objectmap.slam.grid import OccupancyGrid
from objectmap.slam.local_grid import LocalGrid
from objectmap.slam.loop_closure import LoopCloser
from objectmap.slam.mapping.keyframes import _Keyframes
from objectmap.slam.mapping.records import SlamCounts, StageTimes, _Keyframe, _Trajectory
from objectmap.slam.mapping.registration import _is_still, _Registration
from objectmap.slam.mapping.resume import MAP_RETRY_SCANS, _Resume
from objectmap.slam.matching import make_matcher, voxel_downsample
from objectmap.types import LocalizedScan, Pose, PoseQuality, ReadingLabel, Scan

#: grid.local.mode auto judges the map blind only over at least this many recent scans.
_BLIND_MIN_SCANS = 10


class Slam(_Registration, _Keyframes, _Resume):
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
        self._start_pose: Pose | None = None  # where the first scan is, in a prior map's frame (start_on_map)
        self._map_search = None  # started on a map without a start pose: finds the first scan in it
        self._map_anchor = None  # started on a map: keyframes matched in it (objectmap.slam.mapping.prior_map)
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
        if self._map_search is not None and self.counts.scans == 0:
            self._search_map(thinned, None)
        previous = self._last_pose
        pose, score, quality = self._register(thinned, self._predict(scan))
        if self._map_search is not None and self.counts.scans % MAP_RETRY_SCANS == 0 and self.counts.scans:
            self._search_map(thinned, pose)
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

    @property
    def finished(self) -> bool:
        return self._finished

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
