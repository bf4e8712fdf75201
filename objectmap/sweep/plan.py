"""A sweep's plan and outcomes as plain data: what runs, where, and what each left on disk.

Both :mod:`objectmap.sweep.runner` (which makes and executes plans) and
:mod:`objectmap.sweep.results` (which tabulates outcomes) use these; neither
imports the other for them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import objectmap
from objectmap.sweep.spec import Dataset, Point, Sweep

DONE = "done"
ERROR = "error.json"
METRICS = "metrics.json"
PREPARED = "prepared.json"
PLAN = "sweep.json"
LOCK = ".sweep.lock"
PLAN_FORMAT = "objectmap-sweep"


# ----------------------------------------------------------------- tasks
@dataclass(frozen=True)
class PrepareTask:
    """Make one per-seed dataset folder (picklable: it crosses to a worker)."""

    key: str  # checksum of what makes the folder; the cache key
    dataset: str
    seed: int
    folder: str
    version: str
    scenario: str | None = None
    duration_s: float | None = None
    log: str | None = None  # perturb_odometry: the corrected log
    format: str | None = None
    reader_options: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class PrepareOutcome:
    key: str
    ok: bool
    error: str | None = None
    cached: bool = False


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run, as plain data: the worker
    re-validates the configuration itself and refuses a different package
    version, so a remote worker cannot silently compute something else."""

    run_id: str
    run_dir: str
    config_yaml: str
    config_digest: str
    version: str
    log: str
    format: str | None
    reader_options: tuple[tuple[str, Any], ...]  # open_log keywords (topics, skip_bad_lines)
    relations: str | None
    reference: str | None
    truth: str | None
    bag_annotations: str | None
    info: tuple[tuple[str, Any], ...]  # recorded in run.json under "sweep"


@dataclass(frozen=True)
class RunOutcome:
    run_id: str
    status: str  # "ok" | "failed"
    metrics: dict
    wall_s: float | None
    error: str | None = None
    skipped: bool = False  # found complete, not executed
    host: str = ""
    metric_errors: dict = dataclasses.field(default_factory=dict)  # metrics undefined for this run, and why


@dataclass(frozen=True)
class PlannedRun:
    run_id: str
    index: int  # row order: datasets, then configurations, then seeds, as in the sweep file
    dataset: Dataset
    point: Point
    seed: int | None
    task: RunTask
    prepare: PrepareTask | None  # the dataset folder this run needs first

    @property
    def params(self) -> tuple[tuple[str, Any], ...]:
        return self.point.values


@dataclass(frozen=True)
class Plan:
    sweep: Sweep
    out: Path
    runs: tuple[PlannedRun, ...]
    skipped_datasets: tuple[str, ...]  # missing files (dry runs only)

    def describe(self) -> dict:
        """The plan as JSON (``DIR/sweep.json``), enough for the tables and the report."""
        return {
            "format": PLAN_FORMAT,
            "version": 1,
            "spec": str(self.sweep.path),
            "objectmap": objectmap.__version__,
            "parameters": list(self.sweep.parameters),
            "metrics": list(self.sweep.metrics),
            "runs": [
                {"run_id": r.run_id, "dataset": r.dataset.name, "seed": r.seed, "params": [[k, v] for k, v in r.params]}
                for r in self.runs
            ],
        }



def is_done(run_dir: str | Path) -> bool:
    return (Path(run_dir) / DONE).is_file()


def _read_json(path: Path) -> dict | None:
    from objectmap.userfile import load_json_file

    try:
        return load_json_file(path, ValueError, "sweep record")
    except ValueError:
        return None


def outcome_from_disk(run_id: str, run_dir: str | Path) -> RunOutcome | None:
    """What a previous sweep left in a run folder: a complete run, a recorded
    failure, or nothing (None)."""
    run_dir = Path(run_dir)
    if is_done(run_dir):
        m = _read_json(run_dir / METRICS) or {}
        return RunOutcome(
            run_id, "ok", dict(m.get("metrics", {})), m.get("wall_s"), skipped=True, host=m.get("host", ""),
            metric_errors=dict(m.get("metric_errors", {})),
        )
    err = _read_json(run_dir / ERROR)
    if err is not None:
        return RunOutcome(run_id, "failed", {}, err.get("wall_s"), error=err.get("error"), host=err.get("host", ""))
    return None


