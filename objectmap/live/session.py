"""The live runner: a serial laser through the same :class:`~objectmap.pipeline.Pipeline` as ``run``.

Two threads, one rule: *recording never waits for processing*.

* The **reader thread** owns the driver and the recording. Every scan the
  driver delivers is appended to ``OUT/recording.clf`` (a CARMEN log, via
  :class:`~objectmap.io.carmen.CarmenWriter`) first, then offered to a
  bounded queue. The recording is flushed and fsync'd at least every
  ``live.fsync_period_s`` (≤ 1 s), so a crash or power cut loses at most that
  much; ``objectmap run OUT/recording.clf`` replays the session offline.
  When the queue is full the oldest queued scan is dropped from processing
  (it is already recorded).
* The **main thread** takes scans off the queue and runs ``Pipeline.step``.
  A scan whose turn comes more than ``live.max_lag_s`` after it was received
  is *stale*: with ``live.skip_stale`` it is skipped (counted, never lost from
  the recording) and a line says how far behind processing is, in seconds and
  scans; when processing catches up another line says so. Every
  ``live.snapshot_period_s`` the current trajectory, map, graph, scene,
  objects, categories and tracks are written atomically
  (:func:`objectmap.runfolder.writer.write_outputs`, which only reads the pipeline, so it
  is safe between two steps; ``Pipeline.finish`` is not called mid-run), and
  ``run.json`` with status ``running``. By default a forked child process
  writes them (``live.snapshot_in_child``), so the next scans do not wait.

On SIGINT/SIGTERM (:meth:`LiveSession.install_signal_handlers`) the current
scan is finished, the reader stops (closing the port and the recording), the
scans still queued are processed (stale ones skipped), ``Pipeline.finish``
runs the final optimisation, every output of a run folder is written, and
``run.json`` gets status ``ok`` with the counts, the sensor's link statistics,
lag and latency. A second signal interrupts at once (status ``interrupted``;
the recording is intact).

Odometry
--------
Without odometry SLAM runs from the scans alone (its constant-velocity
motion prior seeds each match). A robot with wheel odometry sets
:attr:`LiveSession.odometry` to a callable ``stamp -> Pose | None`` returning
the base pose in the odometry frame at ``stamp`` (host time, seconds since
the epoch, as ``time.time()``; interpolate your odometry to it). It is called
on the reader thread for each scan, so it must be quick and thread-safe; a
None reuses the last pose (counted as ``odometry_missing``). Set
``sensor_offset`` on the driver for the laser's pose on the base. The
recording then holds ``ODOM`` lines next to the scans, so ``objectmap run``
replays with the same odometry (scans before the first pose get the first
pose there, and none live).
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from objectmap.config import LiveConfig
from objectmap.io.carmen import CarmenWriter
from objectmap.io.sensors.base import Reading, SerialDriver
from objectmap.pipeline import Pipeline, StepResult
from objectmap.run import memory_report, startup_objects_frozen, versions
from objectmap.runfolder import remove_temp_files
from objectmap.runfolder.writer import LabelsWriter, TracksWriter, begin, write_outputs, write_record
from objectmap.types import Pose, Scan

RECORDING = "recording.clf"
# A child that runs numpy after fork() without exec() is safe on Linux; on
# macOS the system's BLAS (Accelerate) and libdispatch are not fork-safe.
_FORK_SAFE = hasattr(os, "fork") and sys.platform.startswith("linux")
_SNAPSHOT_WAIT_S = 60.0  # longest the end of a session waits for a snapshot being written
_JOIN_TIMEOUT_S = 15.0  # a reader inside a reconnect handshake may take a few seconds to notice


@dataclass
class LiveStats:
    """What a session did (``run.json`` → ``live``)."""

    received: int = 0  # scans the driver delivered
    recorded: int = 0  # appended to recording.clf
    processed: int = 0
    skipped_stale: int = 0
    skipped_overflow: int = 0  # dropped from a full queue (recorded, not processed)
    lag_episodes: int = 0
    max_lag_s: float = 0.0
    max_backlog: int = 0
    odometry_missing: int = 0
    odometry_errors: int = 0
    fsyncs: int = 0
    snapshots: int = 0  # written (by a forked child: counted once it exited cleanly)
    snapshot_seconds: float = 0.0  # the main thread's time on them (forking, or writing inline)
    snapshots_skipped: int = 0  # due while the previous child was still writing
    snapshots_failed: int = 0  # a child that exited with an error
    latencies_s: list[float] = field(default_factory=list, repr=False)

    def latency_ms(self) -> dict[str, float | None]:
        """End-to-end latency per processed scan: last byte received → pose and tracks updated."""
        if not self.latencies_s:
            return {"p50": None, "p99": None, "max": None}
        a = np.asarray(self.latencies_s) * 1000.0
        return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3),
                "max": round(float(a.max()), 3)}

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in asdict(self).items() if k != "latencies_s"}
        out["max_lag_s"] = round(self.max_lag_s, 4)
        out["snapshot_seconds"] = round(self.snapshot_seconds, 4)
        out["latency_ms"] = self.latency_ms()
        return out


@dataclass
class LiveSummary:
    out: Path
    status: str
    stats: LiveStats
    files: list[str]


def _set_aside(path: Path) -> Path | None:
    """Never overwrite a recording: move an old one to ``recording-<time>.clf``."""
    if not path.exists() or path.stat().st_size == 0:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(path.stat().st_mtime))
    for i in range(1000):
        target = path.with_name(f"{path.stem}-{stamp}{'' if i == 0 else f'-{i}'}{path.suffix}")
        if not target.exists():
            os.replace(path, target)
            return target
    raise FileExistsError(f"{path}: too many old recordings next to it")


class LiveSession:
    """One live session into an output folder (see the module doc).

    ``driver`` is a :class:`~objectmap.io.sensors.base.SerialDriver`
    (opened here if it is not yet); ``pipeline`` the pipeline to feed.
    ``max_scans`` / ``duration_s`` end the session by themselves (tests,
    benchmarks); otherwise it runs until :meth:`request_stop` or a signal.
    ``on_result`` is called on the main thread with each ``(Reading,
    StepResult)`` — e.g. to publish poses.
    """

    def __init__(
        self,
        driver: SerialDriver,
        pipeline: Pipeline,
        out: str | os.PathLike,
        *,
        config: LiveConfig | None = None,
        odometry: Callable[[float], Pose | None] | None = None,
        max_scans: int | None = None,
        duration_s: float | None = None,
        on_result: Callable[[Reading, StepResult], None] | None = None,
        log: Callable[[str], None] | None = None,
        extra: dict | None = None,
    ) -> None:
        self.extra = dict(extra or {})  # more for run.json (e.g. "from": the session it started from)
        self.driver = driver
        self.pipeline = pipeline
        self.out = Path(out)
        self.cfg = config or pipeline.config.live
        self.odometry = odometry
        self.max_scans = max_scans
        self.duration_s = duration_s
        self.on_result = on_result
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        driver.on_link = lambda text: self.log(f"live: {text}")  # the moment it happens, not only in run.json
        self.stats = LiveStats()
        self.last_result: StepResult | None = None
        self._queue: queue.Queue[tuple[Reading, Scan]] = queue.Queue(maxsize=self.cfg.queue_scans)
        self._stop = threading.Event()
        self._reader_done = threading.Event()
        self._reader_error: BaseException | None = None
        self._reader: threading.Thread | None = None
        self._writer: CarmenWriter | None = None
        self._last_odometry: Pose | None = None
        self._lagging = False
        self._stop_reason = ""
        self._signals: dict[int, Any] = {}
        self._first_stamp: float | None = None
        self._last_stamp: float | None = None
        self._child: int | None = None  # the process writing a snapshot
        self._killed_child = False
        self._fork_failed = False
        self._run_id = ""  # set when the session starts writing (runfolder.writer.begin)

    # ------------------------------------------------------------ control
    def request_stop(self, reason: str = "") -> None:
        """Finish the current scan, then end the session (thread-safe)."""
        if reason and not self._stop_reason:
            self._stop_reason = reason
        self._stop.set()

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM: the first stops cleanly, a second interrupts at once."""

        def handler(signum, frame):
            if self._stop.is_set():
                raise KeyboardInterrupt
            name = signal.Signals(signum).name
            self.log(f"live: {name}: finishing the current scan, then the final optimisation (again to abort)")
            self.request_stop(name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._signals[sig] = signal.signal(sig, handler)

    def _restore_signals(self) -> None:
        for sig, previous in self._signals.items():
            signal.signal(sig, previous)
        self._signals.clear()

    # ------------------------------------------------------------- reader
    def _reader_loop(self) -> None:
        writer = self._writer
        last_sync = time.monotonic()
        unsynced = False
        try:
            while not self._stop.is_set():
                if unsynced and not self.driver.connected:
                    # a reconnect handshake can block read() for seconds: sync first
                    writer.flush(fsync=True)
                    self.stats.fsyncs += 1
                    last_sync = time.monotonic()
                    unsynced = False
                reading = self.driver.read(self.cfg.read_timeout_s)
                if reading is not None:
                    self._record(reading)
                    unsynced = True
                    if self.max_scans is not None and self.stats.recorded >= self.max_scans:
                        self.request_stop(f"{self.max_scans} scans recorded")
                if unsynced and time.monotonic() - last_sync >= self.cfg.fsync_period_s:
                    writer.flush(fsync=True)
                    self.stats.fsyncs += 1
                    last_sync = time.monotonic()
                    unsynced = False
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, which reports it
            self._reader_error = exc
            self._stop.set()
        finally:
            try:
                writer.flush(fsync=True)
                self.stats.fsyncs += 1
                writer.close()
            finally:
                self.driver.close()
                self._reader_done.set()

    def _record(self, reading: Reading) -> None:
        scan = reading.scan
        self.stats.received += 1
        if self.odometry is not None:
            try:
                pose = self.odometry(scan.stamp)
            except Exception:  # noqa: BLE001 - a user hook must not stop the recording
                self.stats.odometry_errors += 1
                pose = None
            if pose is None:
                self.stats.odometry_missing += 1
                pose = self._last_odometry
            if pose is not None:
                self._last_odometry = pose
                self._writer.write_odometry(scan.stamp, pose)
                scan = replace(scan, odometry=pose)
        # RAWLASER1 + ODOM lines: one kind of line whether or not odometry has started.
        self._writer.write_scan(replace(scan, odometry=None) if scan.odometry is not None else scan)
        self.stats.recorded += 1
        item = (reading, scan)
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            try:
                self._queue.get_nowait()
                self.stats.skipped_overflow += 1
            except queue.Empty:
                pass
            self._queue.put_nowait(item)

    # --------------------------------------------------------------- main
    def run(self) -> LiveSummary:
        """Run until stopped; write every output; return what happened."""
        if not self.driver.connected:
            self.driver.open()  # a missing or silent sensor fails here, before any output exists
        out = self.out
        out.mkdir(parents=True, exist_ok=True)
        pipe = self.pipeline
        cfg = pipe.config
        moved = _set_aside(out / RECORDING)
        if moved is not None:
            self.log(f"live: an earlier recording was moved to {moved}")
        self._run_id = begin(out, cfg)
        self._writer = CarmenWriter(out / RECORDING, params={"objectmap_live_sensor": self.driver.protocol.replace(" ", "_")})
        tracks = TracksWriter(out / "tracks.jsonl") if cfg.output.tracks else None
        labels = LabelsWriter(out / "labels.npz") if cfg.output.reading_labels else None
        started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        t0 = time.monotonic()
        self._reader = threading.Thread(target=self._reader_loop, name="objectmap-live-reader", daemon=True)
        self._reader.start()
        status, error, files = "error", None, []
        try:
            with startup_objects_frozen():  # no full collector pass over every module's objects mid-stream
                self._process(tracks, labels, t0)
            self._join_reader()
            self._reap_snapshot(block=True)  # before the final outputs, which it must not overwrite
            if pipe.scans:
                pipe.finish()
            if tracks is not None:
                tracks.commit()
                files.append("tracks.jsonl")
            if labels is not None:
                labels.commit()
                files.append("labels.npz")
            if pipe.scans:
                files += write_outputs(pipe, out, self._run_id)
            else:
                self.log("live: no scan was processed; only the recording and run.json are written")
            if self._reader_error is not None:
                error = self._reader_error
                status = "error"
            else:
                status = "ok"
        except BaseException as exc:
            for stream in (tracks, labels):
                if stream is not None:
                    stream.abort()
            status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
            error = exc
            raise
        finally:
            self._stop.set()
            self._join_reader()
            self._restore_signals()
            self._reap_snapshot(block=True)
            if self._killed_child:
                remove_temp_files(out)  # what the stopped snapshot writer left half-written
            self._write_run_json(status, error, files, started, time.monotonic() - t0)
        if error is not None:
            raise error
        return LiveSummary(out, status, self.stats, files + [RECORDING, "config.yaml", "run.json"])

    def _join_reader(self) -> None:
        if self._reader is not None and self._reader.is_alive():
            self._stop.set()
            self._reader.join(_JOIN_TIMEOUT_S)
            if self._reader.is_alive():
                self.log("live: the reader thread did not stop in time; the recording may miss its last second")

    def _process(self, tracks, labels, t0: float) -> None:
        cfg = self.cfg
        pipe = self.pipeline
        next_snapshot = t0 + cfg.snapshot_period_s
        while True:
            if self.duration_s is not None and time.monotonic() - t0 >= self.duration_s:
                self.request_stop(f"{self.duration_s:g} s elapsed")
            try:
                reading, scan = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._reader_done.is_set():
                    return
                if time.monotonic() >= next_snapshot:
                    self._snapshot(tracks)
                    next_snapshot = time.monotonic() + cfg.snapshot_period_s
                continue
            now = time.monotonic()
            lag = now - reading.host_monotonic
            backlog = self._queue.qsize()
            self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
            self.stats.max_backlog = max(self.stats.max_backlog, backlog + 1)
            if cfg.skip_stale and lag > cfg.max_lag_s:
                self.stats.skipped_stale += 1
                if not self._lagging:
                    self._lagging = True
                    self.stats.lag_episodes += 1
                    self.log(f"live: processing is {lag:.2f} s ({backlog + 1} scans) behind; skipping stale scans "
                             "(they are recorded)")
                continue
            if self._lagging:
                self._lagging = False
                self.log(f"live: caught up ({self.stats.skipped_stale} stale scans skipped so far)")
            result = pipe.step(scan)
            if tracks is not None:
                tracks.write(result)
            if labels is not None:
                labels.write(result)
            done = time.monotonic()
            self.stats.latencies_s.append(done - reading.host_monotonic)
            self.stats.processed += 1
            self._first_stamp = scan.stamp if self._first_stamp is None else self._first_stamp
            self._last_stamp = scan.stamp
            self.last_result = result
            if self.on_result is not None:
                self.on_result(reading, result)
            if done >= next_snapshot:
                self._snapshot(tracks)
                next_snapshot = time.monotonic() + cfg.snapshot_period_s

    def _snapshot(self, tracks: TracksWriter | None) -> None:
        """The outputs so far, atomically, for a viewer (and a crash).

        Forked (``live.snapshot_in_child``): the child holds a copy-on-write
        image of the pipeline as it is between these two scans, writes from
        it and exits, while this process goes on with the next scan (the
        fork costs milliseconds; writing grew with the session to 300 ms).
        The child writes nothing but the snapshot's own temporary files:
        the streams' buffers are flushed here first, and it leaves with
        ``os._exit`` (no buffer of this process is flushed twice)."""
        if not self.pipeline.scans:
            return
        t = time.perf_counter()
        if self._child is not None and not self._reap_snapshot(block=False):
            self.stats.snapshots_skipped += 1
            return
        if not (self.cfg.snapshot_in_child and _FORK_SAFE and self._fork_snapshot(tracks)):
            self._write_snapshot(tracks, None)
            self.stats.snapshots += 1
        self.stats.snapshot_seconds += time.perf_counter() - t

    def _fork_snapshot(self, tracks: TracksWriter | None) -> bool:
        """Fork a child that writes the snapshot; False if no process could be forked."""
        size = tracks.flushed() if tracks is not None else None
        with warnings.catch_warnings():
            # Python 3.12+ warns of forking with threads: the child only
            # writes files and never takes a lock the reader thread uses.
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                pid = os.fork()
            except OSError as exc:  # out of memory or processes: written here, as without the option
                if not self._fork_failed:
                    self._fork_failed = True
                    self.log(f"live: cannot fork a snapshot writer ({exc}); snapshots are written between scans")
                return False
        if pid:
            self._child = pid
            return True
        code = 1  # the child, from here on
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
            self.stats.snapshots += 1
            self._write_snapshot(tracks, size)
            code = 0
        except BaseException as exc:  # noqa: BLE001 - reported, then the child's exit code says it
            with contextlib.suppress(Exception):
                os.write(2, f"live: writing a snapshot failed: {type(exc).__name__}: {exc}\n".encode())
        finally:
            os._exit(code)

    def _write_snapshot(self, tracks: TracksWriter | None, size: int | None) -> None:
        files = write_outputs(self.pipeline, self.out, self._run_id)
        if tracks is not None:
            tracks.snapshot(size)
            files.append("tracks.jsonl")
        self._write_run_json("running", None, files, None, None)

    def _reap_snapshot(self, block: bool) -> bool:
        """Has the snapshot child exited (waiting for it with ``block``)?"""
        pid = self._child
        if pid is None:
            return True
        deadline = time.monotonic() + _SNAPSHOT_WAIT_S
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if not block:
                return False
            if time.monotonic() > deadline:
                self.log(f"live: the snapshot writer (pid {pid}) did not finish in {_SNAPSHOT_WAIT_S:g} s; stopping it")
                os.kill(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
                self._killed_child = True
                break
            time.sleep(0.01)
        self._child = None
        if os.waitstatus_to_exitcode(status) == 0:
            self.stats.snapshots += 1
        else:
            self.stats.snapshots_failed += 1
        return True

    def _write_run_json(self, status: str, error: BaseException | None, files: list[str], started, wall) -> None:
        pipe = self.pipeline
        cfg = pipe.config
        driver = self.driver
        info: dict[str, Any] = {
            "run_id": self._run_id,
            "versions": versions(),
            "config_hash": cfg.digest(),
            "input": {"sensor": driver.protocol, "port": driver.port_name, "baud": driver.baud, "recording": RECORDING},
            "command": sys.argv,
            "status": status,
        }
        if started is not None:
            info["started"] = started
        if error is not None:
            info["error"] = f"{type(error).__name__}: {error}"
        if self._stop_reason:
            info["stopped_by"] = self._stop_reason
        counts = {"scans": pipe.scans, **pipe.slam.counts.__dict__}
        if pipe.objects is not None:
            counts.update(pipe.objects.counts())
        info["counts"] = counts
        info["live"] = self.stats.to_dict()
        info["sensor"] = {**driver.stats.to_dict(), "info": _jsonable(driver.info)}
        data = (self._last_stamp - self._first_stamp) if self._first_stamp is not None else 0.0
        info["seconds"] = {"wall": None if wall is None else round(wall, 4), "data": round(data, 4)}
        info["stage_seconds"] = {k: round(v, 4) for k, v in pipe.timings().items()}
        info["memory"] = memory_report(pipe)
        report = pipe.slam.report() if hasattr(pipe.slam, "report") else None
        if report is not None:  # a session started from an earlier one (objectmap.lifelong)
            info["localization"] = report
        info.update(self.extra)
        write_record(self.out, info, files, kept=(RECORDING,))


def _jsonable(value: Any) -> Any:
    """Driver info as plain JSON (bytes and odd numbers made strings)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, (int, str, bool)) or value is None:
        return value
    if isinstance(value, bytes):
        return value.decode("ascii", "replace")
    return str(value)
