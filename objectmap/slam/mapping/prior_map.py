"""A new map made in the frame of a fixed one (a ROS map): each keyframe matched against the fixed map's walls.

A run started on a ROS map (``objectmap run LOG --from map.yaml``) builds its own graph and grid, and its
first keyframe is placed in the ROS map's frame. Without more, the graph drifts away from that frame as the
robot goes, and the ROS map's cells, which label readings as well (``OccupancyGrid.set_prior``), would be
read at the wrong place. So each new keyframe is also matched against the ROS map's walls near its pose,
and a good match (every axis pinned, ``TRUSTED_MATCH_SCORE`` of the scan explained, within ``GATE_M`` /
``GATE_DEG`` of the keyframe's estimate) becomes a unary factor on it: the map frame is held by the whole
ROS map, not by one pose. Where the ROS map has nothing (a part of the building it does not cover), the
new graph carries on alone.
"""

from __future__ import annotations

import math

import numpy as np

from objectmap.slam.relocalize import WallsNear
from objectmap.types import Pose

#: A map match farther than this from the keyframe's estimate is another place that looks the same.
GATE_M = 0.5
GATE_DEG = 10.0


class MapAnchor:
    """Keyframe scans matched against a fixed map's walls (see module doc)."""

    def __init__(self, matcher, matcher_cfg, walls: np.ndarray, min_score: float) -> None:
        if not len(walls):
            raise ValueError("the map has no occupied cell to match against")
        self.matcher, self.cfg, self.min_score = matcher, matcher_cfg, float(min_score)
        reach = matcher_cfg.max_point_range_m + matcher_cfg.search_xy_m + 1.0
        self._near = WallsNear(matcher, np.asarray(walls, dtype=np.float64), reach)
        self.fixes = 0  # keyframes the map pinned
        self.tried = 0
        self.active = True  # False while the run is not placed in the map
        self.frame = Pose()  # the map's frame from the run's: a pose p of the run is frame ∘ p in the map

    def match(self, thinned: np.ndarray, pose: Pose):
        """A keyframe's pose in the run's frame by its thinned scan matched in the fixed map around ``pose``,
        with the match's covariance for the graph (its own axes, the same in either frame): (pose, match), or
        None (inactive, no good match, or no wall of the map within reach)."""
        if not self.active:
            return None
        there = self.frame.compose(pose)
        ref = self._near(there)
        if ref.size == 0 or len(thinned) < 3:
            return None
        self.tried += 1
        m = self.matcher.match(thinned, ref, there, search_xy_m=self.cfg.search_xy_m,
                               search_theta_deg=self.cfg.search_theta_deg)
        if not m.success or not m.score >= self.min_score:
            return None
        step = there.between(m.pose)
        if step.translation_norm() > GATE_M or abs(math.degrees(step.theta)) > GATE_DEG:
            return None
        self.fixes += 1
        return self.frame.inverse().compose(m.pose), m
