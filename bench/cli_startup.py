#!/usr/bin/env python3
"""How fast the ``objectmap`` command starts, and how much memory ``info`` takes.

Each command runs as its own process (``python -m objectmap ...`` with the
source tree first on ``PYTHONPATH``), ``--repeats`` times; the table gives the
median wall time, the median user + system CPU time (steadier than wall on a
shared machine) and the median peak RSS of the process (``wait4`` rusage).
``--compare TREE`` measures a second source tree the same way, runs of the two
interleaved, e.g. the commit before a change::

    git archive HEAD~1 | tar -x -C /tmp/before
    .venv/bin/python bench/cli_startup.py --compare /tmp/before

Only the vendored excerpts in ``tests/data`` are used (the 7-scan FR079
excerpt, the 300-scan MIT CSAIL head, the 75-scan bag head). One run of each
command per tree is discarded first (it writes the bytecode cache). With
``PYTHONDONTWRITEBYTECODE`` set there is no cache, and every objectmap module
is compiled from source at every start (about 0.1-0.2 s of the CPU time).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = (
    ("--help",),
    ("run", "--help"),
    ("--version",),
    ("info", "tests/data/fr079-excerpt.clf"),
    ("info", "tests/data/mit-csail-head.clf.gz"),
    ("info", "tests/data/general_tracking_moving_head.bag"),
)


def measure(tree: Path, argv: tuple[str, ...], python: str) -> dict[str, float]:
    """One run: wall s, CPU s (user + system), peak RSS MB and exit status of the process."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    proc = subprocess.Popen([python, "-m", "objectmap", *argv], cwd=tree, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_mb": usage.ru_maxrss / 1024,
            "exit": proc.returncode}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compare", type=Path, metavar="TREE", help="another source tree to measure the same way")
    ap.add_argument("--python", default=sys.executable, help="the interpreter (default: this one)")
    ap.add_argument("--json", type=Path, metavar="FILE", help="also write the medians as JSON")
    args = ap.parse_args()
    trees = {"this tree": ROOT} | ({"compared": args.compare.resolve()} if args.compare else {})
    rows = []
    for argv in COMMANDS:
        runs: dict[str, list[dict]] = {name: [] for name in trees}
        for tree in trees.values():
            measure(tree, argv, args.python)  # warm-up: the bytecode cache, the page cache
        for _ in range(args.repeats):
            for name, tree in trees.items():
                runs[name].append(measure(tree, argv, args.python))
        for name in trees:
            rows.append({"command": " ".join(argv), "tree": name,
                         **{k: statistics.median(r[k] for r in runs[name]) for k in runs[name][0]}})
    print(f"| command | tree | wall s | CPU s | peak RSS MB | exit |  (median of {args.repeats})")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| objectmap {r['command']} | {r['tree']} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
              f"{r['peak_rss_mb']:.0f} | {r['exit']:g} |")
    if args.json:
        with tempfile.NamedTemporaryFile("w", dir=args.json.parent, suffix=".tmp", delete=False) as fh:
            json.dump({"repeats": args.repeats, "rows": rows}, fh, indent=1)
        os.replace(fh.name, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
