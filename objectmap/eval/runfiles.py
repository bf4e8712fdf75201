"""Reading a run folder back for evaluation, and bringing it into the world frame.

A run folder (see :mod:`objectmap.run`) is the contract between the pipeline
and evaluation: the metrics read only files, never a live pipeline, so any
run, old or new, can be scored. This module turns the files the metrics need
into arrays:

* ``tracks.jsonl`` → :class:`TrackRows` (one row per tracker per scan);
* ``objects.json`` → final category and state of every tracker;
* ``categories.json`` → how many categories were learned;
* ``trajectory.tum`` → the sensor pose of every scan in the map frame.

The run's map frame is wherever SLAM put its origin; the simulator's world
frame is another. :func:`map_to_world` finds the rigid transform between them
by overlaying the run's trajectory on the true one (the same alignment ATE
uses), so run positions can be compared with true positions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.eval.trajectory import ATEResult, absolute_trajectory_error
from objectmap.geometry import readonly
from objectmap.runfolder import RunFolderError
from objectmap.runfolder.reader import read_track_log
from objectmap.userfile import load_json_file
from objectmap.types import Pose

#: Tracker states from which the shape model is complete (paper §Image Description).
COMPLETE_STATES = ("complete", "classified", "uncertain")


#: The one error type of run folders (:mod:`objectmap.runfolder`); the old name stays for callers.
RunFileError = RunFolderError


def _frozen(a: np.ndarray) -> np.ndarray:
    return readonly(a, None, copy=False)  # freshly built here: freeze in place


@dataclass(frozen=True, eq=False)
class TrackRows:
    """``tracks.jsonl`` as arrays.

    Per scan ``s``: ``stamps[s]`` and ``poses[s]`` (the online sensor pose in
    the map frame when the scan was processed). Per row ``k`` (one tracker at
    one scan): ``scan[k]`` indexes the scan, ``track_id[k]``, ``xy[k]`` (map
    frame unless moved with :meth:`transformed`), ``moving[k]``, ``state[k]``
    and ``category[k]`` (−1 for none), ``kind[k]`` (``"mover"``, ``"object"``
    or ``"unknown"``; ``kind`` is None for a run written before tracks carried
    it) and ``missed[k]`` (scans in a row without a snapshot of the tracker, 0
    when it was seen in that scan; None for a run written before tracks
    carried it). Rows are in file order, so each tracker's rows are in time order.
    """

    stamps: np.ndarray
    poses: np.ndarray
    scan: np.ndarray
    track_id: np.ndarray
    xy: np.ndarray
    moving: np.ndarray
    state: np.ndarray
    category: np.ndarray
    kind: np.ndarray | None = None
    missed: np.ndarray | None = None

    @property
    def scans(self) -> int:
        return len(self.stamps)

    def people(self, which: str = "mover", where: str = "tracks.jsonl", *, seen_only: bool = False) -> np.ndarray:
        """Row indices of the tracker's people: ``"mover"`` (kind mover), ``"moving"`` (moving at that
        scan) or ``"all"``; with ``seen_only`` only at scans where the tracker has a snapshot. A run
        without ``kind`` cannot name its movers, nor one without ``missed`` its seen rows: :class:`RunFileError`."""
        if which == "all":
            rows = np.ones(len(self.track_id), dtype=bool)
        elif which == "moving":
            rows = self.moving.copy()
        elif which == "mover":
            if self.kind is None:
                raise RunFileError(f"{where}: its tracks carry no \"kind\" (a run of an older objectmap); "
                                   "re-run it, or score the tracks moving at each scan (--people moving)")
            rows = self.kind == "mover"
        else:
            raise ValueError(f"people must be 'mover', 'moving' or 'all', got {which!r}")
        if seen_only:
            if self.missed is None:
                raise RunFileError(f"{where}: its tracks carry no \"missed\" (a run of an older objectmap), so "
                                   "the scans that saw each track are unknown; re-run it, or score without --seen-only")
            rows &= self.missed == 0
        return np.flatnonzero(rows)

    def transformed(self, T: Pose) -> TrackRows:
        """The same rows with positions mapped by ``T`` (e.g. map → world)."""
        return TrackRows(self.stamps, self.poses, self.scan, self.track_id, _frozen(T.transform(self.xy)),
                         self.moving, self.state, self.category, self.kind, self.missed)


def read_tracks(path: str | Path) -> TrackRows:
    """``tracks.jsonl`` as rows (read by :func:`objectmap.runfolder.reader.read_track_log`); a
    malformed line raises :class:`RunFileError` naming ``file:line``."""
    log = read_track_log(path)
    tracks = [(f.index, t) for f in log.frames for t in f.tracks]
    return TrackRows(
        stamps=_frozen(np.array([f.stamp for f in log.frames], dtype=np.float64)),
        poses=_frozen(np.array([(f.pose.x, f.pose.y, f.pose.theta) for f in log.frames],
                               dtype=np.float64).reshape(-1, 3)),
        scan=_frozen(np.array([s for s, _ in tracks], dtype=np.int64)),
        track_id=_frozen(np.array([t.id for _, t in tracks], dtype=np.int64)),
        xy=_frozen(np.array([(t.x, t.y) for _, t in tracks], dtype=np.float64).reshape(-1, 2)),
        moving=_frozen(np.array([t.moving for _, t in tracks], dtype=bool)),
        state=_frozen(np.array([t.state for _, t in tracks], dtype=str)),
        category=_frozen(np.array([-1 if t.category is None else t.category for _, t in tracks], dtype=np.int64)),
        # A run with no track at all has every field, trivially: only rows can lack one.
        kind=_frozen(np.array([t.kind for _, t in tracks], dtype=str)) if log.has_kind else None,
        missed=_frozen(np.array([t.missed for _, t in tracks], dtype=np.int64)) if log.has_missed else None,
    )


@dataclass(frozen=True)
class ObjectRecord:
    """One tracker's end-of-run summary from ``objects.json``."""

    id: int
    category: int | None
    last_state: str
    moving: bool


def _read_json(path: Path) -> object:
    return load_json_file(path, RunFileError, "run's JSON output", max_bytes=64 << 20)


def read_objects(path: str | Path) -> tuple[ObjectRecord, ...]:
    """Every tracker of ``objects.json``: id, final category and last live state."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
        raise RunFileError(f"{path}: expected {{\"objects\": [...]}}")
    out = []
    for i, o in enumerate(data["objects"]):
        try:
            cat = o.get("category")
            out.append(ObjectRecord(int(o["id"]), None if cat is None else int(cat),
                                    str(o.get("last_state", o["state"])), bool(o.get("moving", False))))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RunFileError(f"{path}: objects[{i}]: expected id, state and category ({exc})") from None
    return tuple(out)


def read_category_count(path: str | Path) -> int:
    """How many categories ``categories.json`` holds."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("categories"), list):
        raise RunFileError(f"{path}: expected {{\"categories\": [...]}}")
    return len(data["categories"])


def map_to_world(
    run_stamps: np.ndarray,
    run_poses: np.ndarray,
    true_stamps: np.ndarray,
    true_poses: np.ndarray,
    *,
    tolerance_s: float = 1e-3,
) -> ATEResult:
    """ATE of the run's trajectory against the truth; its ``alignment`` is the
    map → world transform (least-squares overlay of the sensor positions).

    One rigid transform for the whole run, rather than one per scan, on
    purpose: positions in the map are what the run claims about the world, so
    SLAM drift shows up in the downstream metrics as it would to a user.
    """
    try:
        return absolute_trajectory_error(true_stamps, true_poses, run_stamps, run_poses, tolerance_s=tolerance_s)
    except ValueError as exc:
        raise RunFileError(f"cannot align the run's trajectory with the truth: {exc}") from None
