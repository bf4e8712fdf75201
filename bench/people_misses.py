"""Where a run's people score goes on an annotated leg_tracker bag: per person, per false positive.

    python -m bench.people_misses RUN_DIR BAG [--sector -80 12]

For every in-sector annotation (benchmark protocol: on the scan received
before it), the nearest track of the run at that scan within the benchmark's
0.75 m gate, and its kind (mover / unknown / object) or "none". Per annotated
person: the scans, how far they moved in the map while annotated, their range,
and those counts. Then every mover row in the sector with no annotation within
the gate (the false positives, by track). Last, every tracker that is never a
mover and is seen on at least ``--still-min-rows`` scans in the sector: how
many of those rows lie on an annotated person, its median radius (from
``tracks.jsonl``) and how far it travelled, which is what a verdict on
standing people would have to tell apart. These are the figures behind the
README's "why the goal is missed" (people on real lasers).
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from objectmap.eval.bag import read_annotations, in_sector, read_scan_stamps, bag_file, scan_before
from objectmap.eval.mot import GATE_M
from objectmap.eval.runfiles import read_tracks
from objectmap.types import Pose


def _laser_xy(tracks, rows, scan, flipped: bool) -> np.ndarray:
    xy = Pose.from_array(tracks.poses[scan]).inverse().transform(tracks.xy[rows])
    if flipped:
        xy[:, 1] *= -1.0
    return xy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--sector", type=float, nargs=2, default=(-80.0, 12.0), metavar=("MIN", "MAX"))
    ap.add_argument("--still-min-rows", type=int, default=10)
    a = ap.parse_args(argv)
    tracks = read_tracks(a.run / "tracks.jsonl")
    with bag_file(a.bag) as path:
        a_stamp, a_id, a_xy = read_annotations(path)
        _, received, flipped = read_scan_stamps(path, None)
    if tracks.scans != len(received):
        raise SystemExit(f"{a.run} has {tracks.scans} scans, {a.bag} {len(received)}: not a run of this bag")
    a_scan = scan_before(received, a_stamp)
    sector = tuple(np.radians(a.sector))
    keep = (a_scan >= 0) & in_sector(a_xy, sector)
    a_scan, a_id, a_xy = a_scan[keep], a_id[keep], a_xy[keep]

    nearest = []
    for s, xy in zip(a_scan, a_xy):
        rows = np.flatnonzero(tracks.scan == s)
        kind = "none"
        if len(rows):
            d = np.hypot(*(_laser_xy(tracks, rows, s, flipped) - xy).T)
            if d.min() <= GATE_M:
                kind = str(tracks.kind[rows[np.argmin(d)]])
        nearest.append(kind)
    nearest = np.array(nearest)
    print(f"{len(a_scan)} annotations in the sector; nearest track: {dict(collections.Counter(nearest.tolist()))}")
    for i in np.unique(a_id):
        m = a_id == i
        world = np.array([Pose.from_array(tracks.poses[s]).transform(xy[None])[0] for s, xy in zip(a_scan[m], a_xy[m])])
        rng = np.hypot(*a_xy[m].T)
        print(f"person {i}: scans {a_scan[m].min()}-{a_scan[m].max()}, {m.sum()} annotations, moved "
              f"{np.hypot(*(world - world[0]).T).max():.2f} m, range {rng.min():.1f}-{rng.max():.1f} m: "
              f"{dict(collections.Counter(nearest[m].tolist()))}")

    fp = collections.defaultdict(list)
    for k in tracks.people("mover", str(a.run / "tracks.jsonl")):
        s = tracks.scan[k]
        h = _laser_xy(tracks, np.array([k]), s, flipped)
        if not in_sector(h, sector)[0]:
            continue
        here = a_scan == s
        if not here.any() or np.hypot(*(a_xy[here] - h).T).min() > GATE_M:
            fp[int(tracks.track_id[k])].append((int(s), float(np.hypot(*h[0])), bool(here.any())))
    print(f"false positives: {sum(map(len, fp.values()))} mover rows in the sector with no annotation within {GATE_M} m")
    for tid, v in sorted(fp.items()):
        scans = [x[0] for x in v]
        print(f"  track {tid}: {len(v)} rows, scans {min(scans)}-{max(scans)}, range {min(x[1] for x in v):.1f}-"
              f"{max(x[1] for x in v):.1f} m, {sum(x[2] for x in v)} of them on annotated scans")

    # tracks.jsonl rows in file order, as read_tracks keeps them; a radius is null for an empty snapshot.
    with open(a.run / "tracks.jsonl", encoding="utf-8") as f:
        radius = np.array([np.nan if t["radius"] is None else t["radius"]
                           for line in f for t in json.loads(line)["tracks"]], dtype=np.float64)
    ever_mover = set(tracks.track_id[tracks.kind == "mover"].tolist())
    still = collections.defaultdict(list)
    for k in np.flatnonzero(tracks.missed == 0):
        tid = int(tracks.track_id[k])
        if tid in ever_mover:
            continue
        s = int(tracks.scan[k])
        h = _laser_xy(tracks, np.array([k]), s, flipped)
        if not in_sector(h, sector)[0]:
            continue
        here = a_scan == s
        on_person = bool(here.any() and np.hypot(*(a_xy[here] - h).T).min() <= GATE_M)
        still[tid].append((s, on_person, radius[k], tracks.xy[k]))
    rows = {tid: v for tid, v in still.items() if len(v) >= a.still_min_rows}
    print(f"trackers never a mover, seen in the sector on at least {a.still_min_rows} scans: {len(rows)}")
    for tid, v in sorted(rows.items()):
        xy = np.array([x[3] for x in v])
        print(f"  track {tid}: scans {v[0][0]}-{v[-1][0]}, {len(v)} rows, {sum(x[1] for x in v)} on annotated "
              f"people, median radius {np.nanmedian([x[2] for x in v]):.2f} m, travelled "
              f"{np.hypot(*(xy - xy[0]).T).max():.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
