"""Evaluation of SLAM trajectories.

* :mod:`~objectmap.eval.relations` — the relation metric of Kümmerle et al.
  2009 against a benchmark's ``.relations`` file;
* :mod:`~objectmap.eval.trajectory` — TUM trajectory files, stamp
  association, absolute (ATE) and relative (RPE) pose errors;
* :mod:`~objectmap.eval.perturb` — synthetic drifting odometry made from a
  corrected trajectory, for testing SLAM on logs that lack raw odometry.
"""

from objectmap.eval.perturb import perturb_odometry
from objectmap.eval.relations import (
    RelationErrors,
    Relations,
    evaluate_relations,
    read_relations,
    relation_errors,
)
from objectmap.eval.trajectory import (
    ATEResult,
    RPEResult,
    absolute_trajectory_error,
    align_se2,
    associate,
    compose_poses,
    nearest_stamps,
    read_tum,
    relative_pose_error,
    relative_poses,
    write_tum,
)

__all__ = [
    "ATEResult",
    "RPEResult",
    "RelationErrors",
    "Relations",
    "absolute_trajectory_error",
    "align_se2",
    "associate",
    "compose_poses",
    "evaluate_relations",
    "nearest_stamps",
    "perturb_odometry",
    "read_relations",
    "read_tum",
    "relation_errors",
    "relative_pose_error",
    "relative_poses",
    "write_tum",
]
