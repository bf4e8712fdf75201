"""What the people bench scripts share: an annotated leg_tracker bag and a run of it, in one frame.

Imported by :mod:`bench.people_ceiling` and :mod:`bench.people_shapes`. Annotations go to the scan received before them
(the benchmark's rule, :func:`objectmap.eval.bag.scan_before`); those before the
first scan are left out. Positions are in the laser frame of the annotations,
which is the run's sensor frame mirrored when the laser is mounted upside down.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.eval.bag import read_annotations, read_scan_stamps, bag_file, scan_before
from objectmap.io.tum import read_tum
from objectmap.runfolder.reader import run_file
from objectmap.types import Pose


def arguments(doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--sector", type=float, nargs=2, default=(-80.0, 12.0), metavar=("MIN", "MAX"))
    ap.add_argument("--walker-min-travel-m", type=float, default=1.0)
    return ap


@dataclass(frozen=True)
class AnnotatedRun:
    poses: np.ndarray  # (scans, 3) sensor poses of the run (trajectory.tum)
    flipped: bool
    a_scan: np.ndarray  # per annotation: its scan, person id, laser-frame position
    a_id: np.ndarray
    a_xy: np.ndarray

    @property
    def scans(self) -> int:
        return len(self.poses)

    def to_map(self, s: int, xy: np.ndarray) -> np.ndarray:
        return Pose.from_array(self.poses[s]).transform(self.to_sensor(xy)[None])[0]

    def to_laser(self, s: int, xy: np.ndarray) -> np.ndarray:
        return self.to_sensor(Pose.from_array(self.poses[s]).inverse().transform(xy[None])[0])

    def to_sensor(self, xy: np.ndarray) -> np.ndarray:
        """Laser frame <-> the run's sensor frame (its own inverse)."""
        return np.asarray(xy, dtype=np.float64) * (1.0, -1.0 if self.flipped else 1.0)

    def travel(self) -> dict[int, float]:
        """Per person, the farthest they got in the map from where they were first annotated."""
        start: dict[int, np.ndarray] = {}
        out: dict[int, float] = defaultdict(float)
        for s, i, xy in zip(self.a_scan, self.a_id, self.a_xy):
            p = self.to_map(int(s), xy)
            first = start.setdefault(int(i), p)
            out[int(i)] = max(out[int(i)], float(np.hypot(*(p - first))))
        return dict(out)


def load(run: Path, bag: Path) -> AnnotatedRun:
    _, poses = read_tum(run_file(run, "trajectory.tum"))
    with bag_file(bag) as path:
        a_stamp, a_id, a_xy = read_annotations(path)
        scan_stamps, received, flipped = read_scan_stamps(path, None)
    if len(poses) != len(scan_stamps):
        raise SystemExit(f"{run} has {len(poses)} poses, {bag} {len(scan_stamps)} scans: not a run of this bag")
    a_scan = scan_before(received, a_stamp)
    keep = a_scan >= 0
    return AnnotatedRun(poses, flipped, a_scan[keep], a_id[keep], np.asarray(a_xy[keep], dtype=np.float64))
