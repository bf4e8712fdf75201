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

from objectmap.slam.mapping.records import SlamCounts, StageTimes
from objectmap.slam.mapping.registration import _motion_covariance, _odometry_covariance
from objectmap.slam.mapping.resume import TRUSTED_MATCH_SCORE
from objectmap.slam.mapping.slam import Slam

__all__ = ["TRUSTED_MATCH_SCORE", "Slam", "SlamCounts", "StageTimes"]
