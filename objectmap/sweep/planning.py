"""Planning a sweep: every run's id, without holding the runs.

A run's id is a short sha256 of the effective configuration's digest, the
dataset's checksum, the package version and the seed
(:mod:`objectmap.sweep.runner` says why). :func:`plan` computes each id once,
a configuration at a time, and keeps only the ids; a run's task, with its
configuration's text, is made again when it is asked for
(:class:`objectmap.sweep.plan.Runs`).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import objectmap
from objectmap.sweep.plan import Plan, PlannedRun, PrepareTask, Runs, RunTask
from objectmap.sweep.spec import Dataset, Point, Sweep, SweepError


# -------------------------------------------------------------- planning
def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _checksum(path: Path | None) -> str | None:
    # not through objectmap.run, which imports the whole pipeline (numba, gtsam)
    from objectmap.runfolder import file_checksum

    return None if path is None else file_checksum(path)


def run_id(config_digest: str, dataset_checksum: str, version: str, seed: int | None) -> str:
    """The deterministic id of a run (12 hex digits: collisions need ~10⁷ runs)."""
    return _sha({"config": config_digest, "dataset": dataset_checksum, "version": version, "seed": seed})[:12]


def _scenario_source(ref: str) -> str:
    """A checksum of a scenario: its file (a built-in one's is package data)."""
    if not os.path.isabs(ref):
        from objectmap import sim

        builtins = sim.builtin_scenarios()
        if ref not in builtins:  # load_sweep checked; the package changed since?
            raise SweepError(f"scenario {ref!r}: not a built-in scenario (built-in: {', '.join(builtins) or 'none'})")
        ref = str(builtins[ref])
    return _checksum(Path(ref)) or ""


class _Checksums:
    """Checksums computed once per sweep (a log can be tens of MB)."""

    def __init__(self) -> None:
        self._cache: dict[Any, str] = {}

    def get(self, key: Any, make: Callable[[], str]) -> str:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]


def _dataset_checksum(d: Dataset, sums: _Checksums) -> str:
    """What a run's result depends on besides config and seed: the log and the
    ground truth its metrics come from (``metrics.json`` is part of the run)."""
    if d.scenario is not None:
        return sums.get(("scenario", d.scenario, d.duration_s), lambda: _sha(
            {"scenario": _scenario_source(d.scenario), "duration_s": d.duration_s}
        ))

    def make() -> str:
        files = {k: _checksum(getattr(d, k)) for k in ("log", "relations", "reference", "truth", "bag_annotations")}
        if not any(files[k] for k in files if k != "log") and not d.perturb_odometry:
            return files["log"]  # a plain log: its file checksum, as in run.json
        return _sha({"files": files, "perturb_odometry": d.perturb_odometry, "format": d.format,
                     "reader": sorted(_reader_options(d).items())})

    return sums.get(("log", d.name), make)


def _prepare_task(d: Dataset, seed: int, out: Path, checksum: str) -> PrepareTask:
    key = _sha({"dataset": checksum, "seed": seed, "version": objectmap.__version__})[:16]
    folder = out / "datasets" / f"{d.name}-{seed}"
    return PrepareTask(
        key=key,
        dataset=d.name,
        seed=seed,
        folder=str(folder),
        version=objectmap.__version__,
        scenario=d.scenario,
        duration_s=d.duration_s,
        log=None if d.log is None else str(d.log),
        format=d.format,
        reader_options=tuple(sorted(_reader_options(d).items())),
    )


def _reader_options(d: Dataset) -> dict[str, Any]:
    opts: dict[str, Any] = dict(d.reader_options())
    if d.skip_bad_lines:
        opts["skip_bad_lines"] = True
    return opts


def _str(p: Path | None) -> str | None:
    return None if p is None else str(p)


def plan(sweep: Sweep, out: str | Path) -> Plan:
    """Every run of ``sweep`` with its id, in table order. Datasets with
    missing files (allowed only in a dry run) are left out and named.

    Only the run ids are kept (8 bytes a run); a run's task, with its
    configuration's text, is made again when it is asked for
    (:class:`objectmap.sweep.plan.Runs`)."""
    out = Path(out).expanduser().resolve()
    sums = _Checksums()
    blocks = []
    skipped = []
    total = 0
    for d in sweep.datasets:
        if d.missing:
            skipped.extend(d.missing)
            continue
        seeds: tuple[int | None, ...] = sweep.seeds if d.prepared else (None,)
        blocks.append((d, seeds, total, _dataset_checksum(d, sums)))
        total += len(sweep.points) * len(seeds)
    ids = _ids(sweep, blocks, total)
    texts: dict[str, str] = {}  # the latest configurations' YAML: dumping is slow, and datasets share them

    def make(index: int, d: Dataset, point_index: int, seed: int | None, checksum: str) -> PlannedRun:
        point = sweep.points[point_index]
        cfg = sweep.config(d, point)
        digest = cfg.digest()
        if digest not in texts:
            if len(texts) >= 64:
                texts.pop(next(iter(texts)))
            texts[digest] = cfg.to_yaml()
        return _planned(sweep, out, index, d, point, seed, checksum, digest, texts[digest])

    runs = Runs(blocks, ids, sweep.points, make)
    order = np.argsort(ids, kind="stable")
    same = np.flatnonzero(ids[order][1:] == ids[order][:-1])
    if same.size:
        # the first run in table order that another repeats, and the first that repeats it
        j = same[np.argmin(order[same])]
        first, second = runs[int(order[j])], runs[int(order[j + 1])]
        raise SweepError(
            f"{sweep.path}: two runs are the same computation (run {first.run_id}: dataset {first.dataset.name}, "
            f"configurations {first.point.index} and {second.point.index} give the same effective config); "
            "drop the duplicate values"
        )
    return Plan(sweep=sweep, out=out, runs=runs, skipped_datasets=tuple(skipped))


def _ids(sweep: Sweep, blocks: list, total: int) -> np.ndarray:
    """Every run's id as an integer, in table order: each configuration
    validated once for all the datasets that share their overrides."""
    ids = np.empty(total, dtype=np.int64)
    groups: dict[tuple[str, ...], list] = {}
    for block in blocks:
        groups.setdefault(block[0].overrides, []).append(block)
    for same in groups.values():
        for p, point in enumerate(sweep.points):
            digest = sweep.config(same[0][0], point).digest()
            for _, seeds, start, checksum in same:
                for k, seed in enumerate(seeds):
                    ids[start + p * len(seeds) + k] = int(run_id(digest, checksum, objectmap.__version__, seed), 16)
    return ids


def _planned(sweep: Sweep, out: Path, index: int, d: Dataset, point: Point, seed: int | None,
             checksum: str, digest: str, config_yaml: str) -> PlannedRun:
    rid = run_id(digest, checksum, objectmap.__version__, seed)
    prep = _prepare_task(d, seed, out, checksum) if d.prepared and seed is not None else None
    folder = Path(prep.folder) if prep is not None else None
    if d.scenario is not None:
        log, fmt, reference, truth = folder / "log.clf", "carmen", None, folder
    elif d.perturb_odometry:
        log, fmt, reference, truth = folder / "log.clf", "carmen", folder / "reference.tum", d.truth
    else:
        log, fmt, reference, truth = d.log, d.format, d.reference, d.truth
    info = (
        ("run_id", rid),
        ("spec", str(sweep.path)),
        ("dataset", d.name),
        ("seed", seed),
        ("params", [[k, v] for k, v in point.values]),
    )
    task = RunTask(
        run_id=rid,
        run_dir=str(out / "runs" / rid),
        config_yaml=config_yaml,
        config_digest=digest,
        version=objectmap.__version__,
        log=str(log),
        format=fmt,
        reader_options=() if d.prepared else tuple(sorted(_reader_options(d).items())),
        relations=_str(d.relations),
        reference=_str(reference),
        truth=_str(truth),
        bag_annotations=_str(d.bag_annotations),
        info=info,
    )
    return PlannedRun(rid, index, d, point, seed, task, prep)


def prepare_task(the_plan: Plan, i: int) -> PrepareTask | None:
    """The dataset folder run ``i`` needs first, without making its configuration."""
    d, _, seed, checksum = the_plan.runs.locate(i)
    return _prepare_task(d, seed, the_plan.out, checksum) if d.prepared and seed is not None else None
