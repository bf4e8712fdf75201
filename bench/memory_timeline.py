"""When a run's resident memory rises: every scan that raised the peak by more than a step, then the
final optimisation and the outputs (issue 27, docs/experiments/as-light-as-karto.md).

    python -m bench.memory_timeline LOG [--step-mb 10] [--set KEY=VALUE ...]

The defaults (objects on), as ``objectmap run`` uses them; the outputs are written to a temporary
folder, as ``objectmap run`` writes them, and the allocator is set as ``objectmap`` commands set it
(:mod:`objectmap.memory`; ``--heap-threshold``: not). Linux only (it reads ``/proc/self/status``). Unlike
``bench.memory_holders`` nothing is traced, so the run goes at its own speed and the peak is the one
``/usr/bin/time -v`` reports.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from objectmap import open_log
from objectmap.config import load_config
from objectmap.memory import return_large_blocks
from objectmap.pipeline import Pipeline
from objectmap.runfolder.writer import write_outputs


def _status() -> dict[str, int]:
    """VmRSS and VmHWM (the peak so far) in MB."""
    out = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0]) // 1024
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--step-mb", type=int, default=10, help="print a scan when it raised the peak by more than this")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--heap-threshold", action="store_true",
                    help="leave glibc's mmap threshold rising as it does by itself (objectmap commands fix it)")
    args = ap.parse_args(argv)
    if not args.heap_threshold:
        return_large_blocks()
    pipe = Pipeline(load_config(None, args.set))
    st = _status()
    print(f"set-up: rss {st['VmRSS']} MB, peak {st['VmHWM']} MB")
    last = st["VmHWM"]
    with open_log(args.log) as reader:
        for i, _ in enumerate(pipe.run(reader)):
            st = _status()
            if st["VmHWM"] > last + args.step_mb:
                grid = pipe.slam.grid.stats()
                print(f"scan {i}: rss {st['VmRSS']} MB, peak {st['VmHWM']} MB, grid cells stored "
                      f"{grid.cells_stored / 1e6:.1f} M of {grid.shape[0] * grid.shape[1] / 1e6:.1f} M, record entries "
                      f"{grid.record_entries / 1e6:.1f} M")
                last = st["VmHWM"]
    pipe.finish()
    st = _status()
    print(f"after the final optimisation: rss {st['VmRSS']} MB, peak {st['VmHWM']} MB")
    with tempfile.TemporaryDirectory() as out:
        write_outputs(pipe, Path(out))
    st = _status()
    print(f"after the outputs: rss {st['VmRSS']} MB, peak {st['VmHWM']} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
