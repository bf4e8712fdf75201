"""Reading a run folder back: the one reader of eval, viz and sweep.

:func:`run_file` gives the path of an output after checking it is the file
the folder's run wrote (not one copied in from another run); :func:`read_track_log`
parses ``tracks.jsonl`` into frozen values, one :class:`Frame` per scan
holding the :class:`~objectmap.types.TrackStatus` of every live tracker, so
evaluation and figures read the same fields the same way (``kind`` names the
movers, ``missed`` the scans that saw a tracker). Every problem is a
:class:`~objectmap.runfolder.RunFolderError` naming the file (and line).

Like :mod:`objectmap.runfolder`, this imports neither the pipeline nor GTSAM.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from objectmap.runfolder import RunFolderError, checked_file, read_manifest, read_run_json, why_missing
from objectmap.types import Pose, TrackStatus

__all__ = ["run_file", "Frame", "TrackLog", "read_track_log"]


def run_file(run_dir: str | Path, name: str) -> Path:
    """``run_dir/name``, checked against the run's manifest, or a
    :class:`RunFolderError` saying what is missing and why."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder (expected the --out folder of `objectmap run`)")
    if (run_dir / "run.json").exists():
        read_run_json(run_dir)  # a run.json that is not the record a run writes is refused, not read on
    path = checked_file(run_dir, name, read_manifest(run_dir))
    if not path.is_file():
        raise RunFolderError(f"{path}: no such file ({why_missing(run_dir, name)})")
    return path


@dataclass(frozen=True, eq=False)
class Frame:
    """One line of ``tracks.jsonl``: a scan's stamp, the sensor pose SLAM
    gave it then (map frame), and the live trackers after it."""

    index: int
    stamp: float
    pose: Pose
    tracks: tuple[TrackStatus, ...]


@dataclass(frozen=True, eq=False)
class TrackLog:
    """``tracks.jsonl``: its frames in file order, and whether every track
    carried ``kind`` and ``missed`` (runs of an older objectmap did not: their
    tracks read as kind "unknown", missed 0)."""

    path: Path
    frames: tuple[Frame, ...]
    has_kind: bool = True
    has_missed: bool = True


_EXPECTED = ("expected {\"stamp\", \"pose\": [x, y, θ], \"tracks\": [{\"id\", \"x\", \"y\", \"moving\", \"state\", "
             "\"category\", \"kind\", \"missed\", ...}]}")


def _optional_float(value) -> float | None:
    return None if value is None else float(value)


def _track(t: dict) -> tuple[TrackStatus, bool, bool]:
    """One track of a line, and whether it carried ``kind`` and ``missed``."""
    cat = t.get("category")
    radius = t.get("radius")  # null for a tracker whose snapshot was empty
    missed = t.get("missed")
    if missed is not None and (isinstance(missed, bool) or not isinstance(missed, int) or missed < 0):
        raise ValueError(f"missed must be a count of scans (an integer >= 0), got {missed!r}")
    kind = t.get("kind")
    status = TrackStatus(
        id=int(t["id"]), x=float(t["x"]), y=float(t["y"]), radius=math.nan if radius is None else float(radius),
        moving=bool(t["moving"]), state=str(t["state"]), category=None if cat is None else int(cat),
        vx=_optional_float(t.get("vx")), vy=_optional_float(t.get("vy")),
        missed=0 if missed is None else missed, kind="unknown" if kind is None else kind,
    )
    return status, kind is not None, missed is not None


def read_track_log(path: str | Path) -> TrackLog:
    """Parse ``tracks.jsonl``; a malformed line is a :class:`RunFolderError` naming ``file:line``."""
    path = Path(path)
    frames: list[Frame] = []
    has_kind = has_missed = True
    try:
        fh = path.open(encoding="utf-8")
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot read: {exc}") from None
    with fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                rec = json.loads(line)
                stamp = float(rec["stamp"])
                pose = [float(v) for v in rec["pose"]]
                if len(pose) != 3 or not isinstance(rec["tracks"], list):
                    raise ValueError("pose must be [x, y, theta] and tracks a list")
                tracks = []
                for t in rec["tracks"]:
                    status, kind, missed = _track(t)
                    tracks.append(status)
                    has_kind &= kind
                    has_missed &= missed
            except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError, RecursionError) as exc:
                what = f"missing key {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
                raise RunFolderError(f"{where}: {_EXPECTED} ({what})") from None
            if not (math.isfinite(stamp) and all(map(math.isfinite, pose))):
                raise RunFolderError(f"{where}: stamp and pose must be finite numbers")
            frames.append(Frame(len(frames), stamp, Pose(*pose), tuple(tracks)))
    return TrackLog(path, tuple(frames), has_kind, has_missed)
