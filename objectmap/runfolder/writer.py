"""Writing a run folder: the one writer of ``objectmap run`` and ``objectmap live``.

Both commands write the same files the same way, so a live session's folder
is a run folder like any other: its ``config.yaml`` starts with the run id,
and its ``run.json`` carries that id and the manifest of the files written
(:func:`write_record`), which readers check (:func:`objectmap.runfolder.checked_file`).

The stages hand over data (the trajectory, the grid's image, the graph's
g2o text, the scene's JSON); every file is written here, under a temporary
name and renamed (:mod:`objectmap.io.atomic`).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from objectmap.io.atomic import atomic_open, temp_sibling, write_json, write_text
from objectmap.io.mapfile import write_map
from objectmap.io.tum import write_tum
from objectmap.runfolder import manifest, new_run_id

if TYPE_CHECKING:
    from objectmap.config import Config
    from objectmap.pipeline import Pipeline, StepResult

__all__ = ["begin", "write_record", "write_outputs", "TracksWriter", "LabelsWriter"]


def begin(out: Path, cfg: Config) -> str:
    """Start a run in the prepared folder ``out``: a new run id, and the
    configuration tagged with it (so a run killed before ``run.json`` is
    still recognised as a run folder); returns the id."""
    run_id = new_run_id()
    write_text(out / "config.yaml", f"# run_id: {run_id}\n" + cfg.to_yaml())
    return run_id


def write_record(out: Path, info: dict, files: list[str], *, kept: tuple[str, ...] = ()) -> None:
    """``run.json``: ``info`` (which holds the ``run_id`` of :func:`begin`)
    with the outputs listed (``files``, then ``kept`` files that are not
    outputs, such as live's recording) and the manifest of ``files`` and
    ``config.yaml``, by which readers refuse a file of another run."""
    info["outputs"] = files + [*kept, "config.yaml", "run.json"]
    info["files"] = manifest(out, files + ["config.yaml"])
    write_json(out / "run.json", info)


def named_os_error(exc: OSError, path) -> OSError:
    """The same error naming ``path`` (a failed write() names no file)."""
    if exc.filename is None:
        return OSError(exc.errno, exc.strerror or str(exc), str(path))
    return exc


def _close_quietly(fh) -> None:
    # Closing flushes the buffer, which fails again on a full disk; the
    # temporary file is removed either way and the first error is the one told.
    with contextlib.suppress(OSError):
        fh.close()


class TracksWriter:
    """``tracks.jsonl`` streamed to a temporary sibling, renamed on commit."""

    def __init__(self, path: Path) -> None:
        self.path = path
        fd, self._tmp = temp_sibling(path)
        self._fh = os.fdopen(fd, "w")

    def write(self, result: StepResult) -> None:
        pose = result.localized.pose
        record = {
            "stamp": round(result.stamp, 6),
            "pose": [round(pose.x, 5), round(pose.y, 5), round(pose.theta, 6)],
            "tracks": [t.to_json() for t in result.tracks],
        }
        self._fh.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")

    def flushed(self) -> int:
        """Flush the stream; the bytes written so far."""
        self._fh.flush()
        return self._fh.tell()

    def snapshot(self, size: int | None = None) -> None:
        """An atomic copy of the first ``size`` bytes (default: all written so
        far) under the final name, for a viewer following a live session; the
        stream goes on. With ``size`` nothing is flushed, so a forked child
        can copy what its parent flushed without writing to the shared file."""
        if size is None:
            size = self.flushed()
        with open(self._tmp, "rb") as src, atomic_open(self.path, "wb", fsync=False) as dst:
            left = size
            while left > 0:
                chunk = src.read(min(left, 1 << 20))
                if not chunk:
                    break
                dst.write(chunk)
                left -= len(chunk)

    def commit(self) -> None:
        try:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            os.replace(self._tmp, self.path)
        except OSError as exc:
            raise named_os_error(exc, self.path) from None

    def abort(self) -> None:
        _close_quietly(self._fh)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._tmp)


class LabelsWriter:
    """``labels.npz`` built from rows streamed to a temporary file, so memory
    does not grow with the log: ``labels`` (int8, every beam of every scan,
    -1 where the beam gave no valid reading, else its :class:`ReadingLabel`),
    ``offsets`` (int64, scan i is ``labels[offsets[i]:offsets[i+1]]``) and
    ``stamps`` (float64, the scans' stamps)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        fd, self._rows = temp_sibling(path)
        self._fh = os.fdopen(fd, "wb")
        self._counts: list[int] = []
        self._stamps: list[float] = []

    def write(self, result: StepResult) -> None:
        loc = result.localized
        row = np.full(len(loc.scan.ranges), -1, dtype=np.int8)
        row[loc.beams] = result.labels
        self._fh.write(row.tobytes())
        self._counts.append(len(row))
        self._stamps.append(loc.scan.stamp)

    def commit(self) -> None:
        try:
            self._fh.close()
        except OSError as exc:
            raise named_os_error(exc, self.path) from None
        try:
            labels = np.fromfile(self._rows, dtype=np.int8)
            offsets = np.concatenate(([0], np.cumsum(self._counts, dtype=np.int64)))
            with atomic_open(self.path, "wb") as fh:
                np.savez_compressed(fh, labels=labels, offsets=offsets, stamps=np.asarray(self._stamps))
        finally:
            os.unlink(self._rows)

    def abort(self) -> None:
        _close_quietly(self._fh)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._rows)


def write_outputs(pipe: Pipeline, out: Path, run_id: str | None = None) -> list[str]:
    """Write the end-of-run products of a pipeline (finished, or between two
    steps for a live snapshot: it only reads the pipeline); returns their names.
    ``run_id`` marks the objects this run classified in the saved object library."""
    cfg = pipe.config
    written = []
    stamps, poses = pipe.slam.poses()
    write_tum(out / "trajectory.tum", stamps, poses)
    written.append("trajectory.tum")
    if cfg.output.map:
        grid = pipe.slam.grid
        meta = grid.map_metadata()
        write_map(
            out,
            grid.map_image(),
            resolution=meta.resolution,
            origin=meta.origin,
            occupied_thresh=meta.occupied_thresh,
            free_thresh=meta.free_thresh,
        )
        written += ["map.pgm", "map.yaml"]
    if cfg.output.graph and pipe.slam.graph is not None:
        write_text(out / "graph.g2o", pipe.slam.graph.to_g2o())
        written.append("graph.g2o")
    library = None
    if pipe.objects is not None:
        from objectmap.objects.changes import library_json

        objects, changes = pipe.objects.object_library(run_id)
        library = library_json(objects)
        for name, data in pipe.objects.outputs(pipe.slam, changes).items():
            write_json(out / name, data)
            written.append(name)
    if cfg.output.state and getattr(pipe.slam, "finished", False):  # not a live snapshot, nor a frozen map
        from objectmap.slam.state import save_state

        st = pipe.slam.grid.stats()
        written += save_state(pipe.slam.state_arrays(), out, summary={
            "keyframes": pipe.slam.counts.keyframes, "scans": len(pipe.slam.trajectory.stamps),
            "grid_cells": int(st.shape[0] * st.shape[1]), "grid_record_entries": int(st.record_entries)},
            categories=None if pipe.objects is None else pipe.objects.library.to_json(),
            objects=library)
    return written

