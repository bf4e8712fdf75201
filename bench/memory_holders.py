"""What holds a run's memory: traced allocations every N scans, and the
largest holders by source line at the end (issue 27's memory table,
docs/experiments/as-light-as-karto.md).

    python -m bench.memory_holders LOG [--every 100] [--top 15] [--set KEY=VALUE ...]

tracemalloc sees what Python and numpy allocate; the difference to the peak
RSS it also prints is the libraries' code and data (numba/llvmlite, gtsam,
scipy) and the allocator's slack. Tracing slows the run about twofold.
"""

from __future__ import annotations

import argparse
import resource
import tracemalloc
from pathlib import Path

from bench.common import log
from objectmap import open_log
from objectmap.config import load_config
from objectmap.pipeline import Pipeline


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # kB on Linux


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--every", type=int, default=100, help="scans between two lines of traced memory")
    ap.add_argument("--top", type=int, default=15, help="holders listed at the end")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config overrides, after objects.enabled=false (--set objects.enabled=true turns them on)")
    args = ap.parse_args(argv)
    pipe = Pipeline(load_config(None, ["objects.enabled=false", *args.set]))
    log(f"after imports and set-up: peak RSS {_rss_mb():.0f} MB")
    tracemalloc.start(3)
    n = 0
    with open_log(args.log) as reader:
        for scan in reader:
            pipe.step(scan)
            n += 1
            if n % args.every == 0:
                now, peak = tracemalloc.get_traced_memory()
                print(f"{n} scans: traced {now / 1e6:.0f} MB (peak {peak / 1e6:.0f}), peak RSS {_rss_mb():.0f} MB",
                      flush=True)
    for stat in tracemalloc.take_snapshot().statistics("lineno")[: args.top]:
        print(stat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
