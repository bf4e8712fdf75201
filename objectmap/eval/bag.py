"""CLEAR MOT of a run on a leg_tracker benchmark bag with hand-annotated people.

The benchmark bags of Leigh et al. 2015 (``general_tracking_moving_1.bag``)
carry ``/ground_truth_people_tracks``: one ``leg_tracker/msg/Person`` per
annotated person per annotated scan, its position in the **laser frame**
of that scan. The run's tracks are in its **map frame**, so each is brought
into the laser frame with the run's own sensor pose of the same scan:
``p_laser = pose⁻¹ · p_map``. No alignment with any external frame is
needed, and SLAM error cancels out (it moves the track and the pose alike).

Which pose: by default the final optimized one (``trajectory.tum``);
``pose_source="online"`` takes the pose ``tracks.jsonl`` recorded when the
scan was processed — the pose the track positions were computed with, so it
undoes them exactly even where a loop closure later moved the trajectory.

Two protocols (``protocol=``):

``"benchmark"`` (default) — exactly the benchmark's ``clear_mot.py`` and the
launch files of ``general_tracking_*``, the protocol of the published numbers
(Leigh et al. 2015, Table III):

* the bag is read in receive order and every message between scan k and
  scan k+1 belongs to **scan k** (annotations are written at the midpoint of
  the two scans' receive times); annotations before the first scan are left
  out and counted;
* **every scan is a frame**: hypotheses on a scan without annotation are
  false positives;
* with ``sector_deg=(min, max)`` only annotations and hypotheses whose
  bearing ``atan2(y, x)`` in the laser frame lies within ``[min, max]``
  degrees count (``general_tracking_*``: −80…12);
* counting with :func:`objectmap.eval.mot.clear_mot`'s ``rules="benchmark"``.

``"objectmap"`` — this project's earlier protocol: each annotation goes to
the scan whose header stamp is nearest its receive time (within half a scan
period; which puts them one scan late on the benchmark bags), only annotated
scans are frames, ``rules="objectmap"``.

Which of the run's tracks are the tracker's people (``people=``): ``"mover"``
— the tracks whose ``kind`` is ``"mover"`` (seen to move, no stable shape; the
default, as leg_tracker reports a person once confirmed), ``"moving"`` — the
tracks moving at that scan, ``"all"`` — every track.

Which annotated people are scored (``annotations=``): ``"all"`` (the
benchmark's rule: every annotated person, standing or walking) or
``"walkers"``: the people whose annotated positions, taken into the map frame
with the run's pose of each scan, spread more than the gate (0.75 m) from
their first one. The others stand; they are *don't-care*: an estimate within
the gate of one of them is neither a match nor a false positive. The spread
is measured over all of a person's annotations, inside the sector or not.

Which scans are frames (``frames=``): ``"all"`` (the benchmark's rule) or
``"span"``: from the first annotated scan to the last (in the sector, any
person, scored or don't-care; moving_1 is annotated only on scans 133–404 of
873, and a false positive outside that stretch says nothing of what the
annotators saw).

A scan the run has no pose or tracks for (dropped, say, for lack of
odometry) still counts: its annotations are misses.

A ``.bag.zip`` (how the benchmark distributes its bags) is read as ``objectmap
run`` reads it (:mod:`objectmap.io.bagzip`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from objectmap.errors import InputError
from objectmap.eval.mot import GATE_M, MOTFrame, MOTResult, clear_mot
from objectmap.eval.runfiles import RunFileError, read_tracks
from objectmap.eval.trajectory import associate, nearest_stamps
from objectmap.io.bagzip import extracted_bag
from objectmap.io.tum import read_tum
from objectmap.runfolder.reader import run_file
from objectmap.types import Pose

ANNOTATION_TOPIC = "/ground_truth_people_tracks"
POSE_SOURCES = ("trajectory", "online")
PROTOCOLS = ("benchmark", "objectmap")
PEOPLE = ("mover", "moving", "all")
ANNOTATIONS = ("all", "walkers")
FRAMES = ("all", "span")
# The benchmark's launch files for general_tracking_* (constrain_to_specific_angle).
GENERAL_TRACKING_SECTOR_DEG = (-80.0, 12.0)


class BagEvalError(InputError):
    """A bag (or zip) that cannot be scored: unreadable, unsafe, or without annotations."""


class SectorError(BagEvalError, ValueError):
    """A ``--sector`` that is not MIN < MAX within ±180°."""


@contextlib.contextmanager
def bag_file(path: str | os.PathLike) -> Iterator[Path]:
    """``path`` itself, or for a ``.zip`` its one ``.bag`` member extracted
    into a temporary folder that is removed afterwards (as ``objectmap run`` reads it)."""
    path = Path(path)
    if not path.exists():
        raise BagEvalError(f"{path}: no such file (expected a .bag or a .bag.zip)")
    with extracted_bag(path) as bag:
        yield bag


def read_annotations(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Receive time (s), id and laser-frame position of every annotation."""
    from objectmap.io.rosbag import read_messages

    stamps, ids, xy = [], [], []
    for stamp, msg in read_messages(path, ANNOTATION_TOPIC):
        stamps.append(stamp)  # Person has no header: this is the receive time
        ids.append(int(msg.id))
        xy.append((float(msg.pose.position.x), float(msg.pose.position.y)))
    if not stamps:
        raise BagEvalError(f"{path}: {ANNOTATION_TOPIC} holds no message")
    return np.array(stamps), np.array(ids, dtype=np.int64), np.array(xy).reshape(-1, 2)


def read_scan_stamps(path: Path, scan_topic: str | None) -> tuple[np.ndarray, np.ndarray, bool]:
    """Header stamps and receive times of the bag's scans, in receive order,
    and whether the laser is mounted upside down (the run then negated its
    beam angles, so the sensor frame is the laser frame mirrored about x)."""
    from objectmap.io.rosbag import BagReader
    from objectmap.io.rosbag.messages import _stamp
    from objectmap.io.rosbag.storage import _open_any_reader, _stream

    reader = BagReader(path, scan_topic=scan_topic)
    try:
        topic = reader.scan_topic
        # BagReader keeps the mounting to itself; the flag is what it applied to every scan.
        flipped = bool(getattr(reader, "_flip_angles", False))
    finally:
        reader.close()
    _, raw_reader = _open_any_reader(path)
    header, receive = [], []
    try:
        conns = [c for c in raw_reader.connections if c.topic == topic]
        for conn, t_ns, raw, _ in _stream(raw_reader, str(path), conns):
            stamp = _stamp(raw_reader.deserialize(raw, conn.msgtype).header)
            header.append(stamp if stamp > 0.0 else t_ns * 1e-9)  # as BagReader stamps the run's scans
            receive.append(t_ns * 1e-9)
    finally:
        raw_reader.close()
    return np.array(header, dtype=np.float64), np.array(receive, dtype=np.float64), flipped


def scan_before(received: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """Index of the scan each annotation belongs to under the benchmark's rule:
    the last scan received at or before it (annotations are written between
    scan k and k+1 and belong to k); -1 before the first scan."""
    return np.searchsorted(received, stamps, side="right") - 1


def in_sector(xy: np.ndarray, sector_rad: tuple[float, float] | None) -> np.ndarray:
    """Which laser-frame points ``(n, 2)`` lie within the bearings ``sector_rad``
    (radians, min and max; None keeps all), as the benchmark's launch files keep them."""
    if sector_rad is None:
        return np.ones(len(xy), dtype=bool)
    bearing = np.arctan2(xy[:, 1], xy[:, 0])
    return (bearing >= sector_rad[0]) & (bearing <= sector_rad[1])  # the script drops only a < min or a > max


def _check_sector(sector_deg) -> tuple[float, float] | None:
    if sector_deg is None:
        return None
    try:
        lo, hi = (float(v) for v in sector_deg)
    except (TypeError, ValueError):
        raise SectorError(f"--sector: expected two bearings (MIN MAX) in degrees, got {sector_deg!r}") from None
    if not (-180.0 <= lo < hi <= 180.0):
        raise SectorError(f"--sector {lo:g} {hi:g}: expected -180 <= MIN < MAX <= 180 degrees")
    return np.radians(lo), np.radians(hi)


def evaluate_bag_mot(
    run_dir: str | os.PathLike,
    bag_path: str | os.PathLike,
    *,
    protocol: str = "benchmark",
    sector_deg: tuple[float, float] | None = None,
    people: str = "mover",
    seen_only: bool = False,
    scan_topic: str | None = None,
    pose_source: str = "trajectory",
    gate_m: float = GATE_M,
    tolerance_s: float = 1e-3,
    annotations: str = "all",
    frames: str = "all",
) -> MOTResult:
    """CLEAR MOT of the run's people (``people``) against the bag's annotated
    people, in the laser frame of each scan, with the benchmark's or the
    earlier ``protocol`` (module docstring). With ``seen_only`` a track is one of
    the tracker's people only at scans that saw it (a snapshot of it in that
    scan), as the annotators marked only people with returns in the scan."""
    for name, value, allowed in (("pose_source", pose_source, POSE_SOURCES), ("protocol", protocol, PROTOCOLS),
                                 ("people", people, PEOPLE), ("annotations", annotations, ANNOTATIONS),
                                 ("frames", frames, FRAMES)):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    sector = _check_sector(sector_deg)
    tracks = read_tracks(run_file(run_dir, "tracks.jsonl"))
    if pose_source == "trajectory":
        pose_stamps, poses = read_tum(run_file(run_dir, "trajectory.tum"))
    else:
        pose_stamps, poses = tracks.stamps, tracks.poses
    with bag_file(bag_path) as path:
        a_stamp, a_id, a_xy = read_annotations(path)
        scan_stamps, scan_received, flipped = read_scan_stamps(path, scan_topic)
    if len(scan_stamps) == 0:
        raise BagEvalError(f"{bag_path}: the scan topic holds no message")
    extra: dict[str, float] = {}
    if protocol == "benchmark":
        a_scan = scan_before(scan_received, a_stamp)
        keep = a_scan >= 0
        extra["annotations before the first scan (left out)"] = int((~keep).sum())
        framed = np.arange(len(scan_stamps))
    else:
        period = float(np.median(np.diff(np.sort(scan_stamps)))) if len(scan_stamps) > 1 else np.inf
        a_scan, dt = nearest_stamps(a_stamp, scan_stamps)
        keep = dt <= period / 2
        extra["annotations between scans (left out)"] = int((~keep).sum())
    a_scan, a_id, a_xy = a_scan[keep], a_id[keep], a_xy[keep]
    if protocol == "objectmap":
        framed = np.unique(a_scan)  # in time order: scan stamps of a bag increase

    # Bag scan -> tracks.jsonl record and pose row, by stamp.
    scan_to_rec, scan_to_pose = (_rows_of(scan_stamps, stamps, tolerance_s) for stamps in (tracks.stamps, pose_stamps))
    if not ((scan_to_rec[framed] >= 0) & (scan_to_pose[framed] >= 0)).any():
        raise RunFileError(f"{run_dir}: no scan of the run lies within {tolerance_s} s of a scan of "
                           f"{bag_path} (is it a run of this bag?)")

    scored = np.ones(len(a_id), dtype=bool)
    if annotations == "walkers":
        walkers = _walkers(a_scan, a_id, a_xy, scan_to_pose, poses, flipped, gate_m)
        scored = np.isin(a_id, walkers)
        extra["walkers"] = len(walkers)
        extra["people who stand (don't-care)"] = len(np.setdiff1d(np.unique(a_id), walkers))
    if sector is not None:
        inside = in_sector(a_xy, sector)
        extra["annotations outside the sector"] = int((~inside).sum())
        a_scan, a_id, a_xy, scored = a_scan[inside], a_id[inside], a_xy[inside], scored[inside]
    if frames == "span":
        if not len(a_scan):
            raise BagEvalError(f"{bag_path}: no annotation{' inside the sector' if sector else ''}, so no annotated span")
        first, last = int(a_scan.min()), int(a_scan.max())
        framed = framed[(framed >= first) & (framed <= last)]
        extra["span first scan"], extra["span last scan"] = first, last

    candidates = tracks.people(people, f"{run_dir}/tracks.jsonl", seen_only=seen_only)
    mot_frames, not_in_run = _mot_frames(framed, (a_scan, a_id, a_xy, scored), tracks, candidates,
                                         (scan_to_rec, scan_to_pose, scan_stamps), poses, flipped, sector)
    extra["scans missing from the run" if protocol == "benchmark" else "annotated scans missing from the run"] = not_in_run
    return clear_mot(mot_frames, gate_m=gate_m, extra=extra, rules=protocol)


def _rows_of(scan_stamps: np.ndarray, stamps: np.ndarray, tolerance_s: float) -> np.ndarray:
    """Per bag scan, the row of ``stamps`` within ``tolerance_s`` of it (-1: none)."""
    ib, ir = associate(scan_stamps, stamps, tolerance_s)
    rows = np.full(len(scan_stamps), -1, dtype=np.int64)
    rows[ib] = ir
    return rows


def _mot_frames(framed, annotated, tracks, candidates, scans, poses, flipped: bool, sector):
    """One :class:`MOTFrame` per framed scan: its scored annotations, the
    run's candidate people taken into that scan's laser frame (mirrored
    where the laser is mounted upside down) and inside the sector, and the
    don't-care annotations; and how many framed scans the run lacks."""
    a_scan, a_id, a_xy, scored = annotated
    scan_to_rec, scan_to_pose, scan_stamps = scans
    row_scan = tracks.scan[candidates]
    order = np.argsort(a_scan, kind="stable")
    a_scan, a_id, a_xy, scored = a_scan[order], a_id[order], a_xy[order], scored[order]
    mot_frames = []
    not_in_run = 0
    for s in framed:
        lo, hi = np.searchsorted(a_scan, s, "left"), np.searchsorted(a_scan, s, "right")
        rec, pose_row = scan_to_rec[s], scan_to_pose[s]
        if rec < 0 or pose_row < 0:
            not_in_run += 1
            hyp_ids, hyp_xy = np.zeros(0, np.int64), np.zeros((0, 2))
        else:
            rows = candidates[np.searchsorted(row_scan, rec, "left"):np.searchsorted(row_scan, rec, "right")]
            hyp_ids = tracks.track_id[rows]
            hyp_xy = Pose.from_array(poses[pose_row]).inverse().transform(tracks.xy[rows])
            if flipped:
                hyp_xy[:, 1] *= -1.0
            inside = in_sector(hyp_xy, sector)
            hyp_ids, hyp_xy = hyp_ids[inside], hyp_xy[inside]
        here = scored[lo:hi]
        mot_frames.append(MOTFrame(a_id[lo:hi][here], a_xy[lo:hi][here], hyp_ids, hyp_xy, float(scan_stamps[s]),
                                   dc_xy=a_xy[lo:hi][~here]))
    return mot_frames, not_in_run


def _walkers(a_scan, a_id, a_xy, scan_to_pose, poses, flipped: bool, spread_m: float) -> np.ndarray:
    """Ids of the people whose annotations, in the map frame through the run's pose of their scan,
    lie more than ``spread_m`` from their first one somewhere (annotations of scans without a pose are
    left out of the spread)."""
    walkers = []
    for pid in np.unique(a_id):
        rows = np.flatnonzero((a_id == pid) & (scan_to_pose[a_scan] >= 0))
        if len(rows) < 2:
            continue
        rows = rows[np.argsort(a_scan[rows], kind="stable")]
        xy = a_xy[rows].copy()
        if flipped:
            xy[:, 1] *= -1.0  # laser frame -> the run's (mirrored) sensor frame
        world = np.array([Pose.from_array(poses[scan_to_pose[a_scan[r]]]).transform(p[None])[0]
                          for r, p in zip(rows, xy)])
        if np.hypot(*(world - world[0]).T).max() > spread_m:
            walkers.append(int(pid))
    return np.array(walkers, dtype=np.int64)
