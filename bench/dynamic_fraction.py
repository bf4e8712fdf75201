"""Readings labelled dynamic per log, for one or more grid settings.

    python -m bench.dynamic_fraction [--logs NAME ...] [--set KEY=VALUE ...] [--compare KEY=VALUE ...] [--jobs 2]

Each log of $OBJECTMAP_DATA/carmen is run with the object stages off (the labels
do not depend on them) and the default configuration plus ``--set``; with
``--compare``, once more with those overrides added. The fraction is
``readings_dynamic`` over all valid readings, and over the labelled ones
(static + dynamic), from the run's ``run.json``. Walls should be static: on
these buildings, a high dynamic fraction is mostly walls turned transient.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from bench.common import data_root

DATA = data_root() / "carmen"


def fraction(log: Path, overrides: list[str], out: Path) -> tuple[float, float]:
    sets = [a for o in ["objects.enabled=false", "output.progress=false", *overrides] for a in ("--set", o)]
    subprocess.run([sys.executable, "-m", "objectmap", "run", str(log), "--out", str(out), *sets],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    c = json.loads((out / "run.json").read_text())["counts"]
    s, d, u = c["readings_static"], c["readings_dynamic"], c["readings_unlabelled"]
    return d / max(s + d + u, 1), d / max(s + d, 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", nargs="*", help="log file names in $OBJECTMAP_DATA/carmen (default: all)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--compare", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    logs = [DATA / n for n in a.logs] if a.logs else sorted(p for p in DATA.iterdir() if p.suffix in (".clf", ".gz"))
    variants = [a.sets] + ([a.sets + a.compare] if a.compare else [])
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(log, v, Path(tmp) / f"{i}-{j}") for i, log in enumerate(logs) for j, v in enumerate(variants)]
        with ThreadPoolExecutor(a.jobs) as pool:
            res = list(pool.map(lambda job: fraction(*job), jobs))
    head = ["log"] + [" ".join(f"`{o}`" for o in v) or "defaults" for v in variants]
    print("| " + " | ".join(head) + " |")
    print("| --- |" + " ---: |" * len(variants))
    for i, log in enumerate(logs):
        cells = [f"{100 * t:.1f} % ({100 * lab:.1f} %)" for t, lab in res[i * len(variants):(i + 1) * len(variants)]]
        print(f"| {log.name} | " + " | ".join(cells) + " |")
    print("\nEach cell: dynamic readings over all valid readings (over the labelled ones).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
