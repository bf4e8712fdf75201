"""Running a sweep: plan the runs, prepare datasets, execute, resume.

One run is (configuration, dataset, seed). Its id is a short sha256 of the
effective configuration's digest, the dataset's checksum, the package version
and the seed, so the same sweep file over the same data names the same runs on
any machine, and editing one value of the grid re-runs only the runs it
touches. A run writes ``DIR/runs/<id>/`` through :func:`objectmap.run.execute`
in a worker process, then ``metrics.json``, then the ``done`` marker, last and
atomically: a folder without ``done`` is incomplete and is run again, so an
interrupted sweep (or one with failures) resumes by running the same command.
A failing run writes ``error.json`` (message and traceback) and the others go
on.

Two executors run the same task function: ``local`` (a process pool on this
machine) and ``dask`` (Dask distributed: a LocalCluster bound to 127.0.0.1, or
an existing scheduler). Dask is imported only when it is used. Datasets made
per seed (a simulated scenario, a log with perturbed odometry) are prepared as
tasks of their own under ``DIR/datasets/<name>-<seed>/`` and cached by a
checksum of what made them; runs that need one start when it is ready.
"""

from __future__ import annotations

import array
import collections
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import objectmap
from objectmap.io.atomic import write_json
from objectmap.sweep.spec import SweepError

from objectmap.sweep.plan import (  # noqa: F401 - the plan's types are part of this module's interface
    DONE,
    ERROR,
    LOCK,
    METRICS,
    PLAN,
    PLAN_FORMAT,
    PREPARED,
    Plan,
    PlannedRun,
    PrepareOutcome,
    PrepareTask,
    RunOutcome,
    Runs,
    RunTask,
    _read_json,
    is_done,
    outcome_from_disk,
)
from objectmap.sweep.planning import plan, prepare_task  # noqa: F401 - part of this module's interface
from objectmap.sweep.executors import (  # noqa: F401 - part of this module's interface
    DASK_EXTRA,
    HANDSHAKE_TIMEOUT_S,
    Executor,
    _DaskExecutor,
    _LocalExecutor,
    _probe_scheduler,
    make_executor,
)


# ------------------------------------------------------ worker functions
def _host() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def record_failure(run_id: str, run_dir: str | Path, error: str, tb: str, wall_s: float | None, host: str) -> None:
    write_json(
        Path(run_dir) / ERROR,
        {"run_id": run_id, "error": error, "traceback": tb, "wall_s": wall_s, "host": host,
         "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")},
    )


def execute_run(task: RunTask) -> RunOutcome:
    """One run, in a worker process: pipeline → run folder → metrics → done.

    Never raises for a failing run: the error and traceback go to
    ``error.json`` and into the outcome, so one bad dataset cannot stop a
    sweep. A folder already marked done is left alone."""
    run_dir = Path(task.run_dir)
    host = _host()
    if is_done(run_dir):
        return outcome_from_disk(task.run_id, run_dir)  # type: ignore[return-value]
    if run_dir.exists():
        shutil.rmtree(run_dir)  # an interrupted or failed attempt: start clean
    run_dir.mkdir(parents=True)
    _imports()
    t0 = time.perf_counter()
    try:
        metrics, metric_errors = _execute(task, run_dir)
        wall = time.perf_counter() - t0
        write_json(
            run_dir / METRICS,
            {"run_id": task.run_id, **dict(task.info), "metrics": metrics, "metric_errors": metric_errors,
             "wall_s": round(wall, 4), "host": host},
        )
        write_json(run_dir / DONE, {"run_id": task.run_id, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        return RunOutcome(task.run_id, "ok", metrics, round(wall, 4), host=host, metric_errors=metric_errors)
    except Exception as exc:  # noqa: BLE001 - the run failed; the sweep goes on
        wall = round(time.perf_counter() - t0, 4)
        error = f"{type(exc).__name__}: {exc}"
        record_failure(task.run_id, run_dir, error, traceback.format_exc(), wall, host)
        return RunOutcome(task.run_id, "failed", {}, wall, error=error, host=host)


def _imports() -> None:
    """GTSAM and SciPy take seconds to import: once per worker, outside the runs' wall time."""
    import objectmap.pipeline
    import objectmap.run  # noqa: F401


def _execute(task: RunTask, run_dir: Path) -> tuple[dict, dict]:
    import yaml

    from objectmap.config import validate
    from objectmap.io import open_log, sensor_options
    from objectmap.pipeline import Pipeline
    from objectmap.run import execute
    from objectmap.sweep import metrics

    if objectmap.__version__ != task.version:
        raise SweepError(f"this worker has objectmap {objectmap.__version__}, the sweep was planned with {task.version}")
    cfg = validate(yaml.safe_load(task.config_yaml), f"run {task.run_id} configuration")
    if cfg.digest() != task.config_digest:
        raise SweepError(f"run {task.run_id}: the worker reads the configuration as {cfg.digest()}, not {task.config_digest}")
    pipe = Pipeline(cfg)
    opts = dict(task.reader_options)
    with open_log(task.log, task.format, **sensor_options(cfg.sensor), **opts) as reader:
        execute(pipe, reader, run_dir, input_path=task.log, reader=reader, extra={"sweep": dict(task.info)})

    def path(p: str | None) -> Path | None:
        return None if p is None else Path(p)

    return metrics.collect(
        run_dir,
        relations=path(task.relations),
        reference=path(task.reference),
        truth=path(task.truth),
        bag_annotations=path(task.bag_annotations),
        scan_topic=opts.get("scan_topic"),
    )


def prepare_dataset(task: PrepareTask) -> PrepareOutcome:
    """Simulate a scenario, or perturb a corrected log's odometry, into the
    task's folder, unless a folder made from the same inputs is there."""
    folder = Path(task.folder)
    marker = _read_json(folder / PREPARED)
    if marker is not None and marker.get("key") == task.key:
        return PrepareOutcome(task.key, True, cached=True)
    try:
        if objectmap.__version__ != task.version:
            raise SweepError(f"this worker has objectmap {objectmap.__version__}, the sweep was planned with {task.version}")
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        if task.scenario is not None:
            from objectmap import sim

            sim.simulate(sim.load_scenario(task.scenario), folder, seed=task.seed, duration_s=task.duration_s)
        else:
            _perturbed_log(task, folder)
        write_json(folder / PREPARED, {"key": task.key, "dataset": task.dataset, "seed": task.seed})
        return PrepareOutcome(task.key, True)
    except Exception as exc:  # noqa: BLE001 - its runs are recorded as failed; the others go on
        return PrepareOutcome(task.key, False, error=f"{type(exc).__name__}: {exc}")


def _perturbed_log(task: PrepareTask, folder: Path) -> None:
    """A corrected log's scans with drifting odometry made from its own poses
    (:func:`objectmap.eval.perturb_odometry`, seeded), and those poses as the
    reference: SLAM must then undo the drift the way it would on a raw log."""
    import numpy as np

    from objectmap.eval import perturb_scans
    from objectmap.io import open_log
    from objectmap.io.carmen import write_carmen
    from objectmap.io.tum import write_tum

    with open_log(task.log, task.format, **dict(task.reader_options)) as reader:
        scans = list(reader)
    if not scans or any(s.logged_pose is None for s in scans):
        raise SweepError(f"{task.log}: perturb_odometry needs a log whose every scan states its pose (a corrected CARMEN log)")
    out, truth, _ = perturb_scans(scans, seed=task.seed)
    write_carmen(folder / "log.clf", out)
    write_tum(folder / "reference.tum", np.array([s.stamp for s in scans]), truth)


# ---------------------------------------------------------------- progress
class Progress:
    """Runs done / failed / remaining and the time left: a tqdm bar on a
    terminal, one plain line per finished run otherwise (logs, CI)."""

    def __init__(self, total: int, complete: int, stream=None, enabled: bool = True) -> None:
        self.total, self.complete = total, complete
        self.done = self.failed = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.t0 = time.monotonic()
        self._bar = None
        if enabled and hasattr(self.stream, "isatty") and self.stream.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total - complete, unit="run", file=self.stream, dynamic_ncols=True)

    @property
    def remaining(self) -> int:
        return self.total - self.complete - self.done - self.failed

    def eta_s(self) -> float | None:
        finished = self.done + self.failed
        if not finished:
            return None
        return (time.monotonic() - self.t0) / finished * self.remaining

    def update(self, run: PlannedRun, outcome: RunOutcome) -> None:
        if outcome.status == "ok":
            self.done += 1
        else:
            self.failed += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix(done=self.done, failed=self.failed, refresh=False)
            self._bar.update(1)
            if outcome.status != "ok":
                self._bar.write(f"run {run.run_id} ({run.dataset.name}) failed: {outcome.error}")
            return
        eta = self.eta_s()
        eta_text = "-" if eta is None else time.strftime("%H:%M:%S", time.gmtime(eta))
        params = " ".join(f"{k}={v}" for k, v in run.params)
        what = outcome.status if outcome.status == "ok" else f"FAILED ({outcome.error})"
        wall = "" if outcome.wall_s is None else f" in {outcome.wall_s:.1f} s"
        print(
            f"[{self.complete + self.done + self.failed}/{self.total}] run {run.run_id} {run.dataset.name}"
            f"{'' if run.seed is None else f' seed {run.seed}'} {params} {what}{wall}; "
            f"done {self.done}, failed {self.failed}, remaining {self.remaining}, ETA {eta_text}",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


# ------------------------------------------------------------------- sweep
@dataclass(frozen=True)
class SweepSummary:
    total: int
    complete_before: int  # found done, skipped
    executed: int  # run now (ok or failed)
    ok: int  # complete now, including those found complete
    failed: int
    pending: int  # not run (a --max-runs limit, an interruption)
    seconds: float


def _locked(out: Path):
    """One sweep process per output folder: two would run the same runs
    into the same folders (the run folder's lock, under the sweep's name)."""
    from objectmap.runfolder import locked

    return locked(out, name=LOCK, what="sweep", error=SweepError)


def run_sweep(
    the_plan: Plan,
    *,
    executor: str | Executor = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    max_runs: int | None = None,
    progress: bool = True,
    stream=None,
) -> SweepSummary:
    """Execute the plan's incomplete runs; rewrite the tables after each.

    ``executor`` is ``"local"``, ``"dask"`` or an executor from
    :func:`make_executor`, which is then left open for the caller to reuse
    (its workers stay warm). ``max_runs`` starts at most that many runs this
    time (the others stay pending for the next invocation)."""
    from objectmap.sweep.results import Table

    out = the_plan.out
    runs = the_plan.runs
    t0 = time.monotonic()
    with _locked(out):
        the_plan.write(out / PLAN)
        table = Table.from_plan(the_plan)
        # Indices, not runs: a run's task is made when it is handed to a worker.
        todo = array.array("q")
        for i in range(len(runs)):
            rid = runs.run_id(i)
            previous = outcome_from_disk(rid, the_plan.run_dir(rid))
            if previous is not None:
                table.set(rid, previous)
            if previous is None or previous.status != "ok":
                todo.append(i)
        complete = len(runs) - len(todo)
        if max_runs is not None:
            del todo[max_runs:]
        table.write(out)
        report = Progress(len(runs), complete, stream=stream, enabled=progress)
        executed = 0
        try:
            if todo:
                if isinstance(executor, str):
                    ex = make_executor(executor, workers, scheduler)
                    try:
                        executed = _dispatch(ex, the_plan, todo, table, out, report)
                    finally:
                        ex.close()
                else:
                    executed = _dispatch(executor, the_plan, todo, table, out, report)
        finally:
            report.close()
            table.write(out)
    counts = table.counts()
    return SweepSummary(
        total=len(runs),
        complete_before=complete,
        executed=executed,
        ok=counts["ok"],
        failed=counts["failed"],
        pending=counts["pending"],
        seconds=time.monotonic() - t0,
    )


#: Runs handed to a Dask scheduler ahead of its workers: enough to keep a large
#: cluster busy, few enough that a sweep of 10^6 runs is not all in memory at once.
DASK_IN_FLIGHT = 4096


def _dispatch(ex, the_plan: Plan, todo: array.array, table, out: Path, report: Progress) -> int:
    """Prepare datasets and run, each run as soon as its dataset is ready."""
    executed = 0
    waiting: dict[str, array.array] = {}  # prepare key -> run indices
    preps: dict[str, PrepareTask] = {}
    ready = array.array("q")
    for i in todo:
        prep = prepare_task(the_plan, i)
        if prep is None:
            ready.append(i)
        else:
            waiting.setdefault(prep.key, array.array("q")).append(i)
            preps[prep.key] = prep
    pending: dict[Any, tuple[str, Any]] = {}
    # Runs are handed to the executor only as workers free up, so that after
    # Ctrl-C nothing more starts: only the runs already running finish.
    queue: collections.deque[Iterator[int]] = collections.deque([iter(ready)])
    capacity = ex.workers if isinstance(ex, _LocalExecutor) else min(max(1, len(todo)), DASK_IN_FLIGHT)

    def next_run() -> PlannedRun | None:
        while queue:
            i = next(queue[0], None)
            if i is not None:
                return the_plan.runs[i]
            queue.popleft()
        return None

    def fill() -> None:
        while sum(kind == "run" for kind, _ in pending.values()) < capacity:
            r = next_run()
            if r is None:
                return
            pending[ex.submit(execute_run, r.task, f"run-{r.run_id}")] = ("run", r)

    def finish(run: PlannedRun, outcome: RunOutcome) -> None:
        table.set(run.run_id, outcome)
        table.write(out, throttle=True)
        report.update(run, outcome)

    try:
        for key, prep in preps.items():
            pending[ex.submit(prepare_dataset, prep, f"prepare-{prep.dataset}-{prep.seed}")] = ("prepare", key)
        fill()
        while pending:
            for fut in ex.wait(set(pending)):
                kind, what = pending.pop(fut)
                try:
                    result = fut.result()
                    crash = None
                except BaseException as exc:  # the worker itself died (out of memory, killed, lost)
                    if isinstance(exc, KeyboardInterrupt):
                        raise
                    result, crash = None, f"{type(exc).__name__}: {exc or 'the worker process died'}"
                if kind == "prepare":
                    error = crash or (None if result.ok else result.error)
                    indices = waiting.pop(what)
                    if error is None:
                        queue.append(iter(indices))
                        continue
                    for i in indices:
                        r = the_plan.runs[i]
                        message = f"preparing dataset {r.dataset.name} seed {r.seed} failed: {error}"
                        Path(r.task.run_dir).mkdir(parents=True, exist_ok=True)
                        record_failure(r.run_id, r.task.run_dir, message, "", None, "")
                        executed += 1
                        finish(r, RunOutcome(r.run_id, "failed", {}, None, error=message))
                    continue
                run: PlannedRun = what
                executed += 1
                if crash is not None:
                    Path(run.task.run_dir).mkdir(parents=True, exist_ok=True)
                    record_failure(run.run_id, run.task.run_dir, crash, "", None, "")
                    result = RunOutcome(run.run_id, "failed", {}, None, error=crash)
                finish(run, result)
            fill()
    finally:
        for fut in pending:  # only after an interruption: nothing more should start
            fut.cancel()
    return executed
