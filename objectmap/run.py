"""A run: a log through the pipeline into an output folder.

The output names and formats are a contract (README, "Outputs of a run"):
``trajectory.tum``, ``map.pgm``/``map.yaml``, ``graph.g2o``, ``tracks.jsonl``,
``scene.json``, ``objects.json``, ``categories.json``, ``labels.npz``,
``config.yaml`` and ``run.json``, written by :mod:`objectmap.runfolder.writer`
(each under a temporary name and renamed), the writer ``objectmap live`` uses too.
"""

from __future__ import annotations

import contextlib
import gc
import platform
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from objectmap.config import Config
from objectmap.io.errors import FormatError
from objectmap.pipeline import Pipeline, StepResult
from objectmap.runfolder import file_checksum, locked, prepare_out, read_labels, remove_temp_files
from objectmap.runfolder.writer import (LabelsWriter, TracksWriter, begin, named_os_error, write_outputs,
                                        write_record)

# read_labels: the README names objectmap.run.read_labels as the reader of labels.npz.
__all__ = ["execute", "read_labels", "versions", "RunSummary"]

_VERSIONED = ("objectmap", "numpy", "scipy", "gtsam", "filterpy", "pydantic", "rosbags", "pyserial", "PyYAML", "tqdm")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in _VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass
class RunSummary:
    out: Path
    scans: int = 0
    seconds: float = 0.0
    data_seconds: float = 0.0
    files: list[str] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)  # as in run.json
    warnings: list[str] = field(default_factory=list)  # about the run as a whole, also in run.json

    @property
    def realtime_factor(self) -> float:
        return self.data_seconds / self.seconds if self.seconds > 0 else float("inf")


def _frozen_clock_warning(input_path: str | None, repeated: int, scans: int) -> str:
    # SLAM does not need time, but the object stages judge motion over a time window and in m/s.
    where = f"{input_path}: " if input_path else ""
    return (f"{where}{repeated} of {scans - 1} scans carry the stamp of the scan before them (the log's timestamps "
            "are missing or too coarse): the object stages measure motion over time (objects.tracking.moving_window_s, "
            "walking speeds), so on this log which trackers move, and which are movers, means little")


def _meaningless_data_warnings(input_path: str | None, counts, scans: int) -> list[str]:
    """What a run that completes but means nothing says: no valid reading at
    all, or most scan matches failed (the trajectory is then odometry)."""
    where = f"{input_path}: " if input_path else ""
    out = []
    readings = counts.readings_static + counts.readings_dynamic + counts.readings_unlabelled
    if scans and readings == 0:
        out.append(f"{where}none of the {scans} scans holds a valid reading (every range is NaN, infinite, or outside "
                   "sensor.min_range_m .. max_range_m): the map is empty, the trajectory is odometry alone and no "
                   "object can be found")
    elif scans > 2 and 2 * counts.matches_failed > scans - 1:
        out.append(f"{where}{counts.matches_failed} of {scans - 1} scan matches failed: the trajectory is mostly "
                   "odometry and the map is blurred (too few readings per scan? see slam.matcher)")
    return out


def _stream(stream, result: StepResult) -> None:
    try:
        stream.write(result)
    except OSError as exc:
        raise named_os_error(exc, stream.path) from None


def execute(
    pipe: Pipeline,
    scans,
    out: str | Path,
    *,
    input_path: str | None = None,
    progress=None,
    reader=None,
    extra: dict | None = None,
    allow: tuple[str, ...] = (),
    finish=None,
    keep: tuple[str | Path, ...] = (),
) -> RunSummary:
    """Run ``scans`` through ``pipe`` into ``out``; ``run.json`` records the
    outcome even when the run fails (then with status "error").

    ``out`` is prepared first (:func:`objectmap.runfolder.prepare_out`): a
    previous run's outputs there are removed, so that the folder never mixes
    two runs; ``allow`` names other entries that may stay. ``finish``, when
    given, runs after the outputs are written and before ``run.json`` says
    "ok" (e.g. saving the category library), so its failure fails the run;
    ``keep`` names files in ``out`` the clean-up leaves (the library it loaded).

    The folder is locked while the run writes it (:func:`objectmap.runfolder.locked`)."""
    with locked(out):
        return _execute(pipe, scans, out, input_path=input_path, progress=progress, reader=reader, extra=extra,
                        allow=allow, finish=finish, keep=keep)


def _execute(pipe: Pipeline, scans, out, *, input_path, progress, reader, extra, allow, finish, keep) -> RunSummary:
    reads = () if input_path is None else (("log", input_path),)
    out = prepare_out(out, allow=allow, reads=reads, keep=keep)
    cfg: Config = pipe.config
    run_id = begin(out, cfg)
    summary = RunSummary(out)
    info: dict = {
        "run_id": run_id,
        "versions": versions(),
        "config_hash": cfg.digest(),
        # the sha256 is filled in at the end: readers that can compute it while reading do
        "input": None if input_path is None else {"path": str(Path(input_path).resolve()), "sha256": None},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": sys.argv,
    }
    info.update(extra or {})
    tracks = labels = None
    t0 = time.perf_counter()
    seen = _Seen()
    io_seconds = {"read": 0.0, "outputs": 0.0}
    failed = False
    try:
        # Inside the try: a Ctrl-C between opening one stream and the next
        # must still remove the first one's temporary file.
        tracks = TracksWriter(out / "tracks.jsonl") if cfg.output.tracks else None
        labels = LabelsWriter(out / "labels.npz") if cfg.output.reading_labels else None
        with startup_objects_frozen():
            _step_all(pipe, scans, (tracks, labels), progress, io_seconds, seen)
        if pipe.scans == 0:
            raise _no_scans(input_path, reader)
        pipe.finish()
        t_out = time.perf_counter()
        if tracks is not None:
            tracks.commit()
            summary.files.append("tracks.jsonl")
        if labels is not None:
            labels.commit()
            summary.files.append("labels.npz")
        summary.files += write_outputs(pipe, out, run_id)
        if finish is not None:
            finish()
        io_seconds["outputs"] += time.perf_counter() - t_out
        info["status"] = "ok"
    except BaseException as exc:
        failed = True
        for stream in (tracks, labels):
            if stream is not None:
                stream.abort()
        remove_temp_files(out)  # one caught half-way through its constructor
        info["status"] = "interrupted" if isinstance(exc, (KeyboardInterrupt, SystemExit)) else "error"
        info["error"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        summary.seconds = time.perf_counter() - t0
        _account(info, summary, pipe, reader, io_seconds, seen, input_path, failed)
        try:
            write_record(out, info, summary.files)
        except OSError:
            if not failed:
                raise
            # e.g. a full disk: the error already on its way is the one to tell
    return summary


@dataclass
class _Seen:
    """The stamps a run has seen: the first, the last, and how many scans were
    stamped no later than the scan before them."""

    first: float | None = None
    last: float | None = None
    repeated: int = 0


def _step_all(pipe: Pipeline, scans, streams, progress, io_seconds: dict, seen: _Seen) -> None:
    """Every scan through the pipeline, its results streamed out. Reading (the
    reader's own work) and writing are timed apart from the pipeline, so
    run.json accounts for the whole wall time; ``seen`` is kept up to date
    scan by scan, for the record of a run that fails half-way."""
    it = iter(scans)
    while True:
        t_read = time.perf_counter()
        scan = next(it, None)
        io_seconds["read"] += time.perf_counter() - t_read
        if scan is None:
            return
        result = pipe.step(scan)
        seen.repeated += seen.last is not None and scan.stamp <= seen.last
        seen.first = scan.stamp if seen.first is None else seen.first
        seen.last = scan.stamp
        t_out = time.perf_counter()
        for stream in streams:
            if stream is not None:
                _stream(stream, result)
        io_seconds["outputs"] += time.perf_counter() - t_out
        if progress is not None:
            progress.update(1)


def _account(info: dict, summary: RunSummary, pipe: Pipeline, reader, io_seconds: dict, seen: _Seen, input_path,
             failed: bool) -> None:
    """run.json's counts, times, memory and input quality, and the run's warnings."""
    summary.scans = pipe.scans
    summary.data_seconds = (seen.last - seen.first) if seen.first is not None else 0.0
    info["counts"] = {"scans": pipe.scans, **pipe.slam.counts.__dict__, **(pipe.objects.counts() if pipe.objects else {})}
    info["seconds"] = {"wall": round(summary.seconds, 4), "data": round(summary.data_seconds, 4)}
    summary.stage_seconds = {**io_seconds, **pipe.timings()}
    info["stage_seconds"] = {k: round(v, 4) for k, v in summary.stage_seconds.items()}
    info["realtime_factor"] = round(summary.realtime_factor, 2) if summary.seconds > 0 else None
    info["memory"] = memory_report(pipe)
    report = pipe.slam.report() if hasattr(pipe.slam, "report") else None
    if report is not None:  # a session started from an earlier one (objectmap.lifelong)
        info["localization"] = report
    if reader is not None:
        info["skipped_lines"] = reader.skipped
        info["warnings"] = list(reader.warnings)[:20]
        info["input_quality"] = dict(getattr(reader, "quality", None) or {})
        unknown = getattr(reader, "unknown_messages", None)
        if unknown:
            info["input_quality"]["unknown_messages"] = {k: {"lines": n, "first_line": first}
                                                         for k, (n, first) in unknown.items()}
        if getattr(reader, "stamps_clamped", 0):
            info["input_quality"]["stamps_clamped"] = reader.stamps_clamped
    if seen.repeated:
        info.setdefault("input_quality", {})["stamps_repeated"] = seen.repeated
        if pipe.config.objects.enabled and 2 * seen.repeated >= pipe.scans - 1:
            summary.warnings.append(_frozen_clock_warning(input_path, seen.repeated, pipe.scans))
    summary.warnings += _meaningless_data_warnings(input_path, pipe.slam.counts, pipe.scans)
    info["warnings"] = [*info.get("warnings", []), *summary.warnings]
    if input_path is not None and not failed:
        info["input"]["sha256"] = _input_checksum(input_path, reader)


@contextlib.contextmanager
def startup_objects_frozen():
    """Keep what exists now (modules, compiled kernels, the configuration) out
    of the cyclic garbage collector's full passes while a run goes on.

    A full pass visits every tracked object; after importing gtsam, scipy,
    numba and pydantic that is ~170,000 of them, and a pass stalled one scan
    of the 40 Hz lab (lab_utm30) for 70 ms, three times its budget. The
    pipeline itself makes almost no cyclic garbage (7 objects over that log),
    so nothing it leaves for the collector is held back by this."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def peak_rss_mb() -> float | None:
    """Peak resident set size of this process so far, in MiB (None where the OS does not say)."""
    try:
        import resource  # POSIX only
    except ImportError:
        return None
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1 << 20 if sys.platform == "darwin" else 1 << 10)  # bytes on macOS, KiB on Linux


def memory_report(pipe) -> dict:
    """What the run held: the process's peak resident set and the grid's size, the two that grow with a log."""
    peak = peak_rss_mb()
    st = pipe.slam.grid.stats()
    return {
        "peak_rss_mb": None if peak is None else round(peak, 1),
        "grid_cells": int(st.shape[0] * st.shape[1]),
        "grid_cells_stored": int(st.cells_stored),
        "grid_record_entries": int(st.record_entries),
    }


def _input_checksum(input_path: str, reader) -> str | None:
    """The input's sha256: from the reader when it hashed the bytes as it read
    them (CARMEN), else by reading the file again (bags)."""
    digest = getattr(reader, "input_sha256", None) if reader is not None else None
    if digest is None:
        try:
            digest = file_checksum(input_path)
        except OSError:
            return None
    return digest


def _no_scans(input_path: str | None, reader) -> Exception:
    """The error for a log that gave no scan to process, saying why if the reader knows."""
    source = input_path or getattr(reader, "path", "the input")
    skipped = getattr(reader, "skipped", 0) if reader is not None else 0
    why = getattr(reader, "no_scans_reason", None)
    detail = why() if callable(why) else None
    if detail is None and skipped:
        detail = f"every scan was dropped ({skipped} bad line(s) skipped; first: {reader.warnings[0]})"
    return FormatError(str(source), f"holds no usable scans{': ' + detail if detail else ''}")
