"""A sweep's plan and outcomes as plain data: what runs, where, and what each left on disk.

Both :mod:`objectmap.sweep.runner` (which makes and executes plans) and
:mod:`objectmap.sweep.results` (which tabulates outcomes) use these; neither
imports the other for them.
"""

from __future__ import annotations

import bisect
import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import objectmap
from objectmap.io.atomic import atomic_open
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


class Runs(Sequence):
    """A plan's runs, each made from its index when asked for: a sweep of 10^6
    runs holds their ids (8 bytes each), not 10^6 tasks with a configuration's
    text in each. :meth:`run_id`, :meth:`brief` and :meth:`locate` answer
    without making the configuration."""

    def __init__(self, blocks: Sequence[Any], ids: np.ndarray, points: Sequence[Point], make: Any) -> None:
        # blocks: (dataset, seeds, first index, dataset checksum), in table order
        self._blocks = tuple(blocks)
        self._starts = [b[2] for b in self._blocks]
        self._ids = ids
        self._points = points
        self._make = make  # (index, dataset, configuration index, seed, checksum) -> PlannedRun

    def __len__(self) -> int:
        return len(self._ids)

    def locate(self, i: int) -> tuple[Dataset, int, int | None, str]:
        """(dataset, configuration index, seed, dataset checksum) of run ``i``."""
        if not 0 <= i < len(self._ids):
            raise IndexError(f"run {i} of {len(self._ids)}")
        d, seeds, start, checksum = self._blocks[bisect.bisect_right(self._starts, i) - 1]
        point, k = divmod(i - start, len(seeds))
        return d, point, seeds[k], checksum

    def run_id(self, i: int) -> str:
        return f"{int(self._ids[i]):012x}"

    def brief(self, i: int) -> tuple[str, str, int | None, tuple[tuple[str, Any], ...]]:
        """(run id, dataset name, seed, varied values): a row of the table."""
        d, point, seed, _ = self.locate(i)
        return self.run_id(i), d.name, seed, self._points[point].values

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        d, point, seed, checksum = self.locate(i)
        return self._make(i, d, point, seed, checksum)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


@dataclass(frozen=True)
class Plan:
    sweep: Sweep
    out: Path
    runs: Runs
    skipped_datasets: tuple[str, ...]  # missing files (dry runs only)

    def run_dir(self, run_id: str) -> Path:
        return self.out / "runs" / run_id

    def write(self, path: str | Path) -> None:
        """The plan as JSON (``DIR/sweep.json``), enough for the tables and the
        report; written a run at a time, atomically."""
        head = {
            "format": PLAN_FORMAT,
            "version": 1,
            "spec": str(self.sweep.path),
            "objectmap": objectmap.__version__,
            "parameters": list(self.sweep.parameters),
            "metrics": list(self.sweep.metrics),
        }
        with atomic_open(path, "w") as fh:
            fh.write(json.dumps(head, allow_nan=False)[:-1] + ', "runs": [')
            for i in range(len(self.runs)):
                rid, name, seed, params = self.runs.brief(i)
                fh.write(("\n" if i == 0 else ",\n") + json.dumps(
                    {"run_id": rid, "dataset": name, "seed": seed, "params": [[k, v] for k, v in params]},
                    allow_nan=False))
            fh.write("\n]}\n")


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


