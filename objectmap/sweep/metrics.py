"""The numbers one sweep run contributes to the table.

Every run gets the ``run.*`` counts from its ``run.json`` and ``time.*``
costs; a dataset's ground truth adds the metrics `objectmap eval` computes
from it:

* ``relations`` — ``slam.relations_*`` (Kümmerle et al. 2009);
* ``reference`` TUM (or a perturbed-odometry log's own poses) —
  ``slam.ate_*``, ``slam.rpe_*`` and ``slam.poses``, named and computed as
  :func:`objectmap.eval.all.evaluate_all` does against a simulation, so the
  columns line up across real and simulated datasets;
* ``truth`` (a simulator folder) — everything
  :func:`objectmap.eval.all.evaluate_all` reports;
* ``bag_annotations`` — :func:`objectmap.eval.bag.evaluate_bag_mot`.

A metric that is undefined for a run (too short a trajectory for a 1 m RPE,
no relation stamps in it) is left out and its reason kept in
``metric_errors``: the run itself did not fail. ``time.*`` depend on the
machine and its load; everything else is a deterministic function of the
configuration and the data.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

TIMING_PREFIX = "time."


def _finite(value: Any) -> float | int | None:
    """JSON has no NaN/inf, and an undefined value should read as empty, not as a number."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return None


def run_metrics(run_dir: Path) -> dict[str, float | int | None]:
    """``run.*`` counts and ``time.*`` costs from a run's ``run.json``."""
    from objectmap.runfolder import read_run_json

    info = read_run_json(run_dir)
    counts = info.get("counts", {})
    out: dict[str, float | int | None] = {f"run.{k}": _finite(v) for k, v in counts.items() if _finite(v) is not None}
    readings = sum(counts.get(k, 0) for k in ("readings_static", "readings_dynamic", "readings_unlabelled"))
    if readings:
        out["run.readings_dynamic_fraction"] = counts.get("readings_dynamic", 0) / readings
    scans = counts.get("scans", 0)
    if scans:
        wall = info.get("seconds", {}).get("wall")
        if wall is not None:
            out[TIMING_PREFIX + "ms_per_scan"] = 1000.0 * wall / scans
        for stage in ("slam", "objects"):
            seconds = info.get("stage_seconds", {}).get(stage)
            if seconds is not None:
                out[f"{TIMING_PREFIX}{stage}_ms_per_scan"] = 1000.0 * seconds / scans
    return out


def relations_metrics(trajectory: Path, relations: Path) -> dict[str, float | int | None]:
    from objectmap.eval import evaluate_relations

    r = evaluate_relations(relations, trajectory)
    return {
        "slam.relations_trans_mean_m": r.trans_mean_m,
        "slam.relations_trans_std_m": r.trans_std_m,
        "slam.relations_rot_mean_deg": r.rot_mean_deg,
        "slam.relations_rot_std_deg": r.rot_std_deg,
        "slam.relations_count": r.count,
    }


def ate_metrics(trajectory: Path, reference: Path) -> dict[str, float | int | None]:
    from objectmap.eval import absolute_trajectory_error
    from objectmap.io.tum import read_tum

    ate = absolute_trajectory_error(*read_tum(reference), *read_tum(trajectory))
    return {
        "slam.ate_rmse_m": ate.rmse_m,
        "slam.ate_mean_m": ate.mean_m,
        "slam.ate_max_m": ate.max_m,
        "slam.ate_heading_rmse_deg": ate.rot_rmse_deg,
        "slam.poses": float(ate.count),  # as evaluate_all reports it
    }


def rpe_metrics(trajectory: Path, reference: Path) -> dict[str, float | int | None]:
    from objectmap.eval import relative_pose_error
    from objectmap.io.tum import read_tum

    rpe = relative_pose_error(*read_tum(reference), *read_tum(trajectory), delta_m=1.0)
    return {"slam.rpe_trans_rmse_m": rpe.trans_rmse_m, "slam.rpe_rot_rmse_deg": rpe.rot_rmse_deg}


def _named_metrics(result: Any, what: str) -> dict[str, float | int | None]:
    """The flat metrics of an evaluation result (``.metrics``, a mapping or a method returning one)."""
    metrics = getattr(result, "metrics", result)
    if callable(metrics):
        metrics = metrics()
    if not isinstance(metrics, Mapping):
        raise TypeError(f"{what} returned {type(result).__name__}, expected flat metrics (a mapping)")
    return {str(k): _finite(v) for k, v in metrics.items()}


def truth_metrics(run_dir: Path, truth: Path) -> dict[str, float | int | None]:
    from objectmap.eval.all import evaluate_all

    return _named_metrics(evaluate_all(run_dir, truth), "evaluate_all")


def bag_metrics(run_dir: Path, bag: Path, scan_topic: str | None = None) -> dict[str, float | int | None]:
    from objectmap.eval.bag import evaluate_bag_mot

    return _named_metrics(evaluate_bag_mot(run_dir, bag, scan_topic=scan_topic), "evaluate_bag_mot")


def collect(
    run_dir: Path,
    *,
    relations: Path | None = None,
    reference: Path | None = None,
    truth: Path | None = None,
    bag_annotations: Path | None = None,
    scan_topic: str | None = None,
) -> tuple[dict[str, float | int | None], dict[str, str]]:
    """``(metrics, metric_errors)`` of a finished run folder.

    Undefined metrics (a ``ValueError`` from the evaluation: e.g. fewer
    poses than a 1 m RPE needs) go to ``metric_errors``; anything else
    (a broken ground-truth file, a bug) propagates and fails the run, since a
    silently missing column would read as if nobody had asked for it."""
    from objectmap.errors import InputError
    from objectmap.runfolder.reader import run_file

    # checked against run.json's manifest, as eval reads a run folder
    trajectory = run_file(run_dir, "trajectory.tum") if relations is not None or reference is not None else None
    metrics = run_metrics(run_dir)
    errors: dict[str, str] = {}
    steps: list[tuple[str, Callable[[], dict]]] = []
    if relations is not None:
        steps.append(("slam.relations", lambda: relations_metrics(trajectory, relations)))
    if reference is not None:
        steps.append(("slam.ate", lambda: ate_metrics(trajectory, reference)))
        steps.append(("slam.rpe", lambda: rpe_metrics(trajectory, reference)))
    if truth is not None:
        steps.append(("truth", lambda: truth_metrics(run_dir, truth)))
    if bag_annotations is not None:
        steps.append(("bag_annotations", lambda: bag_metrics(run_dir, bag_annotations, scan_topic)))
    for name, step in steps:
        try:
            values = step()
        except ValueError as exc:
            if isinstance(exc, InputError):
                raise
            errors[name] = str(exc)
            continue
        metrics.update({k: _finite(v) for k, v in values.items()})
    return metrics, errors
