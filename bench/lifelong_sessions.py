"""Lifelong sessions in the simulator (issue 25): how long each object of a second session takes
to be individuated and classified, counted in scans from the first scan whose beams hit it.

    objectmap simulate lab --out S1 && objectmap simulate lab_session2 --out S2
    objectmap run S1/log.clf --out R1
    objectmap run S2/log.clf --out R2                                       # without the first session
    objectmap run S2/log.clf --out R2F --from R1 --initial-pose 0 0 0       # continuing it
    objectmap run S2/log.clf --out R2L --from R1 --localize                 # localized in it
    python bench/lifelong_sessions.py S1 S2 R2 R2F R2L [--json FILE]

An object counts as individuated at the first scan (from its first hit on) with a track within
``--radius`` metres of its true position, and as classified at the first such scan where that
track has a category. Positions are compared in the map frame, the first scan's sensor frame of
the session the run's map started in (S1 for a run --from R1, else S2).

For a run --from R1 it also scores ``changes.json``: each object of S1 has a true fate (unchanged:
the same name in S2 within ``--radius`` of where it stood at the end of S1; moved: elsewhere;
gone: not in S2) and each S2 object not in S1 was added; the run's verdict for an S1 object is
that of the known object nearest it (within ``--radius``), and an added one is found when an
``added`` or ``moved`` entry lies within ``--radius`` of it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from objectmap.io.atomic import write_json
from objectmap.sim.truth import read_truth
from objectmap.types import Pose


def _tracks(run: Path) -> list[list[dict]]:
    with open(run / "tracks.jsonl") as fh:
        return [json.loads(line)["tracks"] for line in fh]


def delays(sim1: Path, sim2: Path, run: Path, radius: float) -> list[dict]:
    truth = read_truth(sim2)
    info = json.loads((run / "run.json").read_text())
    frame_truth = read_truth(sim1) if info.get("from") else truth
    frame = Pose.from_array(frame_truth.sensor_poses[0])
    rows = _tracks(run)
    if len(rows) != truth.scans:
        raise SystemExit(f"{run}: {len(rows)} scans in tracks.jsonl, {truth.scans} in {sim2}")
    hits = truth.beams_on()
    out = []
    for e in truth.entities:
        if e.kind != "object":
            continue
        seen = np.flatnonzero(hits[:, e.id - 1] > 0)
        first = int(seen[0]) if len(seen) else None
        found = classified = None
        if first is not None:
            for i in range(first, truth.scans):
                p = truth.entity_poses[i, e.id - 1]
                if not np.isfinite(p[0]):
                    continue
                x, y = frame.inverse().transform(p[None, :2])[0]
                near = [t for t in rows[i] if t["kind"] != "mover" and np.hypot(t["x"] - x, t["y"] - y) <= radius]
                if near and found is None:
                    found = i - first
                if any(t["category"] is not None for t in near):
                    classified = i - first
                    break
        out.append({"object": e.name, "class": e.cls, "first_hit_scan": first,
                    "individuated_after_scans": found, "classified_after_scans": classified})
    return out


def _objects_at_end(truth, frame: Pose) -> dict[str, np.ndarray]:
    """Each object's position in the map frame at the last scan it exists in."""
    out = {}
    for e in truth.entities:
        if e.kind != "object":
            continue
        poses = truth.entity_poses[:, e.id - 1, :2]
        ok = np.flatnonzero(np.isfinite(poses[:, 0]))
        if len(ok):
            out[e.name] = frame.inverse().transform(poses[ok[-1]][None])[0]
    return out


def fates(sim1: Path, sim2: Path, run: Path, radius: float) -> list[dict]:
    """The true fate of each object across the two sessions, and what the run's changes.json says."""
    t1 = read_truth(sim1)
    frame = Pose.from_array(t1.sensor_poses[0])
    before, after = _objects_at_end(t1, frame), _objects_at_end(read_truth(sim2), frame)
    changes = json.loads((run / "changes.json").read_text())
    known = [(np.array(e["known"]["position"]), e) for e in changes["known"]]
    new_places = [np.array(o["position"]) for o in changes["added"]]
    new_places += [np.array(e["now"]["position"]) for e in changes["known"] if e["status"] == "moved"]
    out = []
    for name, p in before.items():
        truth = "gone" if name not in after else ("unchanged" if np.hypot(*(after[name] - p)) <= radius else "moved")
        near = min(known, key=lambda k: np.hypot(*(k[0] - p)), default=None)
        got = near[1]["status"] if near is not None and np.hypot(*(near[0] - p)) <= radius else "not in the library"
        out.append({"object": name, "truth": truth, "reported": got})
    for name, p in after.items():
        if name not in before:
            found = any(np.hypot(*(q - p)) <= radius for q in new_places)
            out.append({"object": name, "truth": "added", "reported": "added" if found else "not reported"})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sim1", type=Path)
    ap.add_argument("sim2", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--radius", type=float, default=0.5, help="metres between a track and the object (default 0.5)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    results = {}
    print("| run | start | object | first hit (scan) | individuated after (scans) | classified after (scans) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        info = json.loads((run / "run.json").read_text())
        mode = info.get("from", {}).get("mode", "no --from")
        rows = delays(args.sim1, args.sim2, run, args.radius)
        results[str(run)] = {"mode": mode, "objects": rows}
        for r in rows:
            fmt = [("never" if v is None else str(v)) for v in
                   (r["first_hit_scan"], r["individuated_after_scans"], r["classified_after_scans"])]
            print(f"| {run.name} | {mode} | {r['object']} | " + " | ".join(fmt) + " |")
    changed = [r for r in args.runs if (r / "changes.json").is_file()]
    if changed:
        print()
        print("| run | object | truth | changes.json |")
        print("| --- | --- | --- | --- |")
    for run in changed:
        rows = fates(args.sim1, args.sim2, run, args.radius)
        results[str(run)]["changes"] = rows
        for r in rows:
            print(f"| {run.name} | {r['object']} | {r['truth']} | {r['reported']} |")
    if args.json:
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
