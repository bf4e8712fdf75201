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

import collections
import concurrent.futures
import concurrent.futures.process
import contextlib
import hashlib
import json
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import objectmap
from objectmap.io.atomic import write_json
from objectmap.sweep.spec import Dataset, Point, Sweep, SweepError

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
    RunTask,
    _read_json,
    is_done,
    outcome_from_disk,
)

# -------------------------------------------------------------- planning
def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _checksum(path: Path | None) -> str | None:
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
    missing files (allowed only in a dry run) are left out and named."""
    out = Path(out).expanduser().resolve()
    sums = _Checksums()
    texts: dict[str, str] = {}  # config digest -> YAML: configurations repeat across datasets, and dumping is slow
    runs: list[PlannedRun] = []
    skipped = []
    for d in sweep.datasets:
        if d.missing:
            skipped.extend(d.missing)
            continue
        checksum = _dataset_checksum(d, sums)
        seeds: tuple[int | None, ...] = sweep.seeds if d.prepared else (None,)
        for point in sweep.points:
            cfg = sweep.config(d, point)
            digest = cfg.digest()
            if digest not in texts:
                texts[digest] = cfg.to_yaml()
            for seed in seeds:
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
                    config_yaml=texts[digest],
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
                runs.append(PlannedRun(rid, len(runs), d, point, seed, task, prep))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        same = [r for r in runs if r.run_id == dup]
        raise SweepError(
            f"{sweep.path}: two runs are the same computation (run {dup}: dataset {same[0].dataset.name}, "
            f"configurations {same[0].point.index} and {same[1].point.index} give the same effective config); "
            "drop the duplicate values"
        )
    return Plan(sweep=sweep, out=out, runs=tuple(runs), skipped_datasets=tuple(skipped))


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


# -------------------------------------------------------------- executors
def _exit_on_interrupt(signum: int, frame: Any) -> None:
    os._exit(130)


def _quiet_interrupt() -> None:
    """Ctrl-C reaches the whole process group. A worker then just exits: its
    run has no ``done`` marker (and every file it wrote is whole, written
    atomically), so the next invocation redoes it; the client reports the
    interruption once instead of every worker printing a traceback."""
    signal.signal(signal.SIGINT, _exit_on_interrupt)


@contextlib.contextmanager
def _children_ignore_interrupts() -> Iterator[None]:
    """Processes started in here begin with SIGINT ignored (an ignored signal
    stays ignored across exec), so a Ctrl-C while a worker is still importing
    cannot print its traceback; :func:`_quiet_interrupt` then takes over."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _LocalExecutor:
    """A process pool on this machine. Spawned, not forked: the client may
    hold threads (progress bar, a Dask client in the same program) that a fork
    would copy in a broken state."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_quiet_interrupt
        )

    def submit(self, fn: Callable, arg: Any, key: str):
        with _children_ignore_interrupts():  # the pool starts its processes in submit
            try:
                return self._pool.submit(fn, arg)
            except concurrent.futures.process.BrokenProcessPool:
                # A worker died (killed, out of memory): the runs it took down are
                # recorded as failed; the rest continue in a fresh pool.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                return self._pool.submit(fn, arg)

    def wait(self, pending: set) -> set:
        done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
        return done

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


DASK_EXTRA = "pip install 'objectmap[distributed]'"


class _DaskExecutor:
    """Dask distributed: a LocalCluster on 127.0.0.1 (never every interface:
    a Dask scheduler runs whatever code it is sent), or an existing cluster."""

    name = "dask"

    def __init__(self, workers: int, scheduler: str | None, connect_timeout_s: float = 20.0) -> None:
        try:
            import distributed
        except ImportError as exc:
            raise SweepError(
                f"--executor dask needs Dask distributed, which is not installed ({exc}); install the optional extra: {DASK_EXTRA}"
            ) from None
        self._distributed = distributed
        self._cluster = None
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,  # one run per process: runs are CPU-bound Python
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = distributed.Client(self._cluster)
        else:
            _probe_scheduler(scheduler, connect_timeout_s)
            try:
                self._client = distributed.Client(scheduler, timeout=f"{connect_timeout_s}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there: {exc}") from None
        self._session = uuid.uuid4().hex[:8]

    def submit(self, fn: Callable, arg: Any, key: str):
        # A readable key per session: a long-lived scheduler may still know an older one.
        return self._client.submit(fn, arg, key=f"objectmap-{key}-{self._session}", pure=False, retries=0)

    def wait(self, pending: set) -> set:
        done, _ = self._distributed.wait(list(pending), return_when="FIRST_COMPLETED")
        return set(done)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


Executor = _LocalExecutor | _DaskExecutor

#: A scheduler sends its handshake as soon as a connection opens: milliseconds on a LAN.
HANDSHAKE_TIMEOUT_S = 10.0


def _probe_scheduler(address: str, timeout_s: float) -> None:
    """Refuse a ``tcp://`` scheduler address that does not answer like a Dask
    scheduler, within ``timeout_s`` to connect and :data:`HANDSHAKE_TIMEOUT_S`
    for its handshake. Dask's own connect hangs for ever on a port that
    accepts and never speaks, or speaks another protocol (HTTP, ssh ...)."""
    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "tcp"):
        return  # tls://, ws://, ucx://: the client's own timeout is all there is
    host, _, port_text = rest.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise SweepError(f"--scheduler {address}: expected tcp://HOST:PORT (Dask's default port is 8786)") from None
    try:
        sock = socket.create_connection((host or "127.0.0.1", port), timeout=timeout_s)
    except TimeoutError:
        raise SweepError(f"--scheduler {address}: cannot connect to a Dask scheduler there: no answer within "
                         f"{timeout_s:g} s (the wrong host, or a firewall?)") from None
    except OSError as exc:
        raise SweepError(f"--scheduler {address}: cannot connect to a Dask scheduler there: "
                         f"{exc.strerror or exc}") from None
    data = b""
    wait = min(timeout_s, HANDSHAKE_TIMEOUT_S)
    deadline = time.monotonic() + wait
    with sock:
        while b"compression" not in data and len(data) < 4096:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            sock.settimeout(left)
            try:
                chunk = sock.recv(4096)
            except (TimeoutError, OSError):
                break
            if not chunk:
                break
            data += chunk
    if b"compression" in data:
        return
    said = ("closed the connection without a word" if not data and time.monotonic() < deadline
            else f"sent nothing in {wait:g} s" if not data
            else "speaks HTTP" if data.startswith(b"HTTP") or data.lstrip().startswith(b"<")
            else f"sent something else ({data[:24]!r})")
    raise SweepError(f"--scheduler {address}: accepts connections but {said}: not a Dask scheduler "
                     "(its default port is 8786; 8787 is its dashboard, which speaks HTTP)")


def make_executor(
    kind: str, workers: int | None = None, scheduler: str | None = None, *, connect_timeout_s: float = 20.0
) -> Executor:
    """``local`` or ``dask`` with ``workers`` processes (default: CPU count;
    ignored with a ``scheduler``, whose cluster has its own workers); close it
    with ``.close()``."""
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise SweepError(f"--workers {workers}: expected at least 1")
    if kind == "local":
        if scheduler is not None:
            raise SweepError("--scheduler is for --executor dask")
        return _LocalExecutor(workers)
    if kind == "dask":
        return _DaskExecutor(workers, scheduler, connect_timeout_s)
    raise SweepError(f"--executor {kind!r}: expected local or dask")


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
    t0 = time.monotonic()
    with _locked(out):
        write_json(out / PLAN, the_plan.describe())
        table = Table.from_plan(the_plan)
        outcomes: dict[str, RunOutcome] = {}
        for r in the_plan.runs:
            previous = outcome_from_disk(r.run_id, r.task.run_dir)
            if previous is not None:
                table.set(r.run_id, previous)
                if previous.status == "ok":
                    outcomes[r.run_id] = previous
        todo = [r for r in the_plan.runs if r.run_id not in outcomes]
        complete = len(the_plan.runs) - len(todo)
        if max_runs is not None:
            todo = todo[:max_runs]
        table.write(out)
        report = Progress(len(the_plan.runs), complete, stream=stream, enabled=progress)
        executed = 0
        try:
            if todo:
                if isinstance(executor, str):
                    ex = make_executor(executor, workers, scheduler)
                    try:
                        executed = _dispatch(ex, todo, table, out, report)
                    finally:
                        ex.close()
                else:
                    executed = _dispatch(executor, todo, table, out, report)
        finally:
            report.close()
            table.write(out)
    ok = sum(1 for r in the_plan.runs if table.status(r.run_id) == "ok")
    failed = sum(1 for r in the_plan.runs if table.status(r.run_id) == "failed")
    return SweepSummary(
        total=len(the_plan.runs),
        complete_before=complete,
        executed=executed,
        ok=ok,
        failed=failed,
        pending=len(the_plan.runs) - ok - failed,
        seconds=time.monotonic() - t0,
    )


def _dispatch(ex, todo: list[PlannedRun], table, out: Path, report: Progress) -> int:
    """Prepare datasets and run, each run as soon as its dataset is ready."""
    executed = 0
    waiting: dict[str, list[PlannedRun]] = {}  # prepare key -> runs
    preps: dict[str, PrepareTask] = {}
    ready: list[PlannedRun] = []
    for r in todo:
        if r.prepare is None:
            ready.append(r)
        else:
            waiting.setdefault(r.prepare.key, []).append(r)
            preps[r.prepare.key] = r.prepare
    pending: dict[Any, tuple[str, Any]] = {}
    # Runs are handed to the executor only as workers free up, so that after
    # Ctrl-C nothing more starts: only the runs already running finish.
    queue: collections.deque[PlannedRun] = collections.deque(ready)
    # A Dask scheduler spreads work over a cluster of unknown size: it gets everything at once.
    capacity = ex.workers if isinstance(ex, _LocalExecutor) else max(1, len(todo))

    def fill() -> None:
        while queue and sum(kind == "run" for kind, _ in pending.values()) < capacity:
            r = queue.popleft()
            pending[ex.submit(execute_run, r.task, f"run-{r.run_id}")] = ("run", r)

    def finish(run: PlannedRun, outcome: RunOutcome) -> None:
        table.set(run.run_id, outcome)
        table.write(out)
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
                    for r in waiting.pop(what):
                        if error is None:
                            queue.append(r)
                        else:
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
