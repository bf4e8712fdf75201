"""Keyframes: when a scan becomes one, the factors that tie it to the last, the local map the next scans match
against, the loop closure search it triggers and the grid following the moved anchors."""

from __future__ import annotations

import math
import time

import numpy as np

from objectmap.slam.mapping.records import _Keyframe
from objectmap.slam.mapping.registration import _odometry_covariance
from objectmap.types import Pose, Scan


class _Keyframes:
    """The part of :class:`~objectmap.slam.mapping.Slam` that adds keyframes to the graph and keeps what depends
    on them (the local map, the loop closer, the grid's anchors) up to date."""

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
        if self._map_anchor is not None:
            fix = self._map_anchor.match(thinned, pose)
            if fix is not None:
                g = self.cfg.graph
                self.graph.add_prior(key, fix[0], fix[1].graph_covariance(g.match_min_xy_sigma_m,
                                                                          math.radians(g.match_min_theta_sigma_deg)))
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
        due = key % self.cfg.loop_closure.every_n_keyframes == 0
        if due and self._blind and self.grid_cfg.local.mode == "auto":
            # Where most recent matches pinned nothing (open space, a short narrow laser), a closure match
            # against the same geometry pins nothing either: the keyframe is kept for later searches only.
            self.counts.loop_searches_blind += 1
        elif due:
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
