"""Per-scan latency of ``Pipeline.step`` on any log, default configuration.

    python -m bench.step_latency LOG [--set key=value ...] [--json FILE]

Prints p50, p99 and max in milliseconds, and the SLAM stages (and objects)
of the slowest scans: the figures behind "no single scan may stall".
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from objectmap import Pipeline, load_config, open_log


def measure(log: Path, overrides=()) -> dict:
    pipe = Pipeline(load_config(overrides=list(overrides)))
    lat, slowest, stages = [], [], []
    with open_log(log) as reader:
        for scan in reader:
            before = {**pipe.slam.times.as_dict(), "objects": pipe.stage_seconds["objects"]}
            t0 = time.perf_counter()
            pipe.step(scan)
            dt = time.perf_counter() - t0
            lat.append(dt)
            now = {**pipe.slam.times.as_dict(), "objects": pipe.stage_seconds["objects"]}
            stages.append([now[k] - before[k] for k in now])
            if len(slowest) < 3 or dt > slowest[-1][0]:
                after = {**pipe.slam.times.as_dict(), "objects": pipe.stage_seconds["objects"]}
                parts = {k: round(1e3 * (after[k] - before[k]), 1) for k in after if after[k] - before[k] > 1e-3}
                slowest = sorted(slowest + [(dt, len(lat) - 1, parts)], key=lambda t: -t[0])[:3]
    t0 = time.perf_counter()
    pipe.finish()
    a = np.asarray(lat)
    c = pipe.slam.counts
    names = list({**pipe.slam.times.as_dict(), "objects": 0.0})
    st = np.asarray(stages).reshape(len(a), len(names))
    tail = a >= np.percentile(a, 99)  # where the p99 comes from: each stage's mean over the slowest 1 %
    return {
        "log": log.name,
        "scans": len(a),
        "p50_ms": 1e3 * float(np.median(a)),
        "p99_ms": 1e3 * float(np.percentile(a, 99)),
        "max_ms": 1e3 * float(a.max()),
        "sum_s": float(a.sum()),
        "finish_s": time.perf_counter() - t0,
        "tail_1pct_stages_ms": {k: round(1e3 * float(st[tail, i].mean()), 1) for i, k in enumerate(names)},
        "median_stages_ms": {k: round(1e3 * float(np.median(st[:, i])), 1) for i, k in enumerate(names)},
        "slowest": [{"scan": i, "ms": round(1e3 * t, 1), "stages_ms": p} for t, i, p in slowest],
        "failed": c.matches_failed,
        "degenerate": c.matches_degenerate,
        "dynamic_fraction": c.readings_dynamic / max(1, c.readings_static + c.readings_dynamic + c.readings_unlabelled),
        "overrides": list(overrides),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    r = measure(a.log, a.overrides)
    print(json.dumps(r, indent=1))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
