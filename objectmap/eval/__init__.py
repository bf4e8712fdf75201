"""Evaluation: SLAM trajectories, and every stage against ground truth.

* :mod:`~objectmap.eval.relations` — the relation metric of Kümmerle et al.
  2009 against a benchmark's ``.relations`` file;
* :mod:`~objectmap.eval.trajectory` — TUM trajectory files, stamp
  association, absolute (ATE) and relative (RPE) pose errors;
* :mod:`~objectmap.eval.perturb` — synthetic drifting odometry made from a
  corrected trajectory, for testing SLAM on logs that lack raw odometry;
* :mod:`~objectmap.eval.mot` — CLEAR MOT with the leg_tracker protocol;
* :mod:`~objectmap.eval.labels` — precision/recall of the dynamic label per reading;
* :mod:`~objectmap.eval.categories` — purity, ARI, NMI and shape-model timings;
* :mod:`~objectmap.eval.all` — all of them for a run against a simulation
  (:func:`evaluate_all`, with the stable metric names sweeps collect);
* :mod:`~objectmap.eval.bag` — CLEAR MOT against a leg_tracker benchmark bag;
* :mod:`~objectmap.eval.runfiles` — reading a run folder back.
"""

from objectmap.lazy import exports_of, lazy_exports

__getattr__ = lazy_exports(__name__, {
    **exports_of("objectmap.eval.all",
        "METRIC_NAMES", "Evaluation", "evaluate_all", "evaluate_tracking", "pair_run_with_truth"),
    **exports_of("objectmap.eval.bag", "BagEvalError", "evaluate_bag_mot"),
    **exports_of("objectmap.eval.categories",
        "CategoryResult", "PartitionScores", "evaluate_categories", "partition_scores"),
    **exports_of("objectmap.eval.labels", "LabelScores", "evaluate_labels", "label_scores"),
    **exports_of("objectmap.eval.mot", "MOTFrame", "MOTResult", "clear_mot"),
    **exports_of("objectmap.eval.perturb", "perturb_odometry", "perturb_scans"),
    **exports_of("objectmap.eval.relations",
        "RelationErrors", "Relations", "evaluate_relations", "read_relations", "relation_errors"),
    **exports_of("objectmap.eval.runfiles", "RunFileError", "read_tracks"),
    **exports_of("objectmap.eval.trajectory",
        "ATEResult", "RPEResult", "absolute_trajectory_error", "align_se2", "associate", "compose_poses",
        "nearest_stamps", "read_tum", "relative_pose_error", "relative_poses", "write_tum"),
})

__all__ = [
    "METRIC_NAMES",
    "ATEResult",
    "BagEvalError",
    "CategoryResult",
    "Evaluation",
    "LabelScores",
    "MOTFrame",
    "MOTResult",
    "PartitionScores",
    "RPEResult",
    "RelationErrors",
    "Relations",
    "RunFileError",
    "absolute_trajectory_error",
    "align_se2",
    "associate",
    "clear_mot",
    "compose_poses",
    "evaluate_all",
    "evaluate_bag_mot",
    "evaluate_categories",
    "evaluate_labels",
    "evaluate_relations",
    "evaluate_tracking",
    "label_scores",
    "nearest_stamps",
    "pair_run_with_truth",
    "partition_scores",
    "perturb_odometry",
    "perturb_scans",
    "read_relations",
    "read_tracks",
    "read_tum",
    "relation_errors",
    "relative_pose_error",
    "relative_poses",
    "write_tum",
]
