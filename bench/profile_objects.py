#!/usr/bin/env python3
"""Per-scan cost of the object stages on one log, and where it goes.

Runs a fresh default pipeline (SLAM + objects) over the first ``--scans``
scans of a log, times every ``ObjectDiscovery.step`` from the stages' own
counters (as ``bench/run.py`` section 3 does) and prints p50 / p99 / mean per
stage. With ``--profile`` it also runs cProfile around the object stages only
(not SLAM) and prints the functions with the most own and cumulative time.
The numbers behind bench/PROFILE_objects.md come from this script::

    .venv/bin/python -m bench.profile_objects $OBJECTMAP_DATA/carmen/mit-csail.clf --scans 600 --profile
    .venv/bin/python -m bench.profile_objects out/sim/lab/log.clf --profile
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time
from pathlib import Path

import numpy as np

from objectmap import Pipeline, load_config, open_log


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--scans", type=int, default=None, help="first N scans only (default: all)")
    ap.add_argument("--profile", action="store_true", help="cProfile the object stages")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = ap.parse_args(argv)

    with open_log(args.log) as log:
        scans = []
        for scan in log:
            scans.append(scan)
            if args.scans is not None and len(scans) >= args.scans:
                break
    pipe = Pipeline(load_config(overrides=list(args.set)))
    objects = pipe.objects
    if objects is None:
        raise SystemExit("the object stages are disabled in this configuration")
    prof = cProfile.Profile() if args.profile else None
    if prof is not None:
        inner = objects.step

        def profiled(scan):
            prof.enable()
            try:
                return inner(scan)
            finally:
                prof.disable()

        objects.step = profiled
    total = np.empty(len(scans))
    parts: dict[str, np.ndarray] = {}
    t_start = time.perf_counter()
    for i, scan in enumerate(scans):
        before = dict(objects.times)
        b0 = pipe.stage_seconds["objects"]
        pipe.step(scan)
        total[i] = pipe.stage_seconds["objects"] - b0
        for name, value in objects.times.items():
            parts.setdefault(name, np.zeros(len(scans)))[i] = value - before.get(name, 0.0)
    pipe.finish()
    wall = time.perf_counter() - t_start
    data_s = scans[-1].stamp - scans[0].stamp if len(scans) > 1 else 0.0

    def row(name: str, x: np.ndarray) -> str:
        ms = 1e3 * x
        return f"| {name} | {np.median(ms):.2f} | {np.percentile(ms, 99):.2f} | {ms.mean():.2f} | {ms.max():.1f} |"

    print(f"{args.log} — {len(scans)} scans, {data_s:.0f} s of data, wall {wall:.1f} s"
          f"{' (profiled)' if prof else ''}")
    print("| stage | p50 ms | p99 ms | mean ms | max ms |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(row("objects (ObjectDiscovery.step)", total))
    for name in ("individuation", "tracking", "shape", "categorization", "scene"):
        if name in parts:
            print(row(name, parts[name]))
    print("counts:", objects.counts())
    if prof is not None:
        for key in ("tottime", "cumulative"):
            buf = io.StringIO()
            pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(args.top)
            text = buf.getvalue()
            start = text.find("   ncalls")
            print(f"\n-- top {args.top} by {key} --")
            print(text[start:].rstrip())


if __name__ == "__main__":
    main()
