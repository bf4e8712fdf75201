"""How many movers a run found and how long each was tracked (from tracks.jsonl).

    python -m bench.movers_report RUN_DIR

For a bag without annotations (leg_tracker_demo_stationary.bag) this is what
can be said of "the movers match the people who walk through": their count,
their durations, and the time some mover was present.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from objectmap.eval.runfiles import read_tracks


def report(run_dir: Path) -> dict:
    t = read_tracks(run_dir / "tracks.jsonl")
    rows = t.people("mover", str(run_dir / "tracks.jsonl"))
    ids = t.track_id[rows]
    stamps = t.stamps[t.scan[rows]]
    spans = []
    for i in np.unique(ids):
        s = stamps[ids == i]
        spans.append(float(s.max() - s.min()))
    spans = np.array(spans)
    present = np.unique(t.scan[rows])
    period = float(np.median(np.diff(t.stamps))) if t.scans > 1 else 0.0
    return {
        "movers": int(len(spans)),
        "movers_1s_or_more": int((spans >= 1.0).sum()),
        "median_s": float(np.median(spans)) if len(spans) else 0.0,
        "longest_s": float(spans.max()) if len(spans) else 0.0,
        "scans_with_a_mover": int(len(present)),
        "time_with_a_mover_s": round(len(present) * period, 1),
        "log_s": round(float(t.stamps[-1] - t.stamps[0]), 1),
    }


if __name__ == "__main__":
    print(report(Path(sys.argv[1])))
