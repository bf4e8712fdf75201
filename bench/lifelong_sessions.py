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
    if args.json:
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
