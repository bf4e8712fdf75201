"""What reporting a mover's recent past would score: a run's tracks re-labelled after the fact, then scored.

    python -m bench.people_backfill RUN_DIR --bag BAG [--lags 0 2 4 8 16 all] [--sector -80 12]
    python -m bench.people_backfill RUN_DIR --truth SIM_DIR [--lags ...]

A tracker becomes a mover some scans after it is first seen; an offline pass could report it as a
mover on those earlier scans too. For each lag L, every row of a tracker on the L scans before its
first mover row, where a snapshot saw it (``missed`` 0), is re-labelled a mover (``all``: its whole
past). The re-labelled ``tracks.jsonl`` goes into a copy of the run folder (its manifest entry for the
file dropped), which ``objectmap eval mot`` then scores: with ``--bag`` over the walkers' span and with
the benchmark protocol, with ``--truth`` in the world frame. Nothing in the pipeline changes; this
measures an idea (docs/experiments/objects-on-a-real-robot.md).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def relabel(run: Path, out: Path, lag: int | None) -> int:
    """Copy ``run`` to ``out`` with the mover rows back-filled ``lag`` scans (None: all); the rows changed."""
    shutil.copytree(run, out, dirs_exist_ok=True)
    rows = [json.loads(line) for line in (run / "tracks.jsonl").read_text().splitlines() if line.strip()]
    first: dict[int, int] = {}
    for i, r in enumerate(rows):
        for t in r["tracks"]:
            if t["kind"] == "mover":
                first.setdefault(t["id"], i)
    changed = 0
    for i, r in enumerate(rows):
        for t in r["tracks"]:
            f = first.get(t["id"])
            if f is not None and i < f and (lag is None or i >= f - lag) and t["missed"] == 0:
                t["kind"] = "mover"
                changed += 1
    (out / "tracks.jsonl").write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows))
    record = json.loads((out / "run.json").read_text())
    record.get("files", {}).pop("tracks.jsonl", None)  # the copy's tracks are not the run's own
    (out / "run.json").write_text(json.dumps(record))
    return changed


def _mota(run: Path, *args: str) -> str:
    with tempfile.NamedTemporaryFile(suffix=".json") as fh:
        subprocess.run([sys.executable, "-m", "objectmap", "eval", "mot", str(run), *args, "--json", fh.name],
                       check=True, capture_output=True, text=True)
        m = json.loads(Path(fh.name).read_text())
    t = m.get("tracking", m)
    return f"{100 * t['mota']:.1f} % ({t['matches']} / {t['misses']} / {t['false_positives']})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", type=Path)
    src.add_argument("--truth", type=Path)
    ap.add_argument("--lags", nargs="+", default=["0", "2", "4", "8", "16", "all"])
    ap.add_argument("--sector", nargs=2, default=["-80", "12"])
    args = ap.parse_args(argv)
    if args.bag:
        print("| lag (scans) | rows re-labelled | walkers, span: MOTA (matches / misses / FP) | benchmark protocol |")
        print("| ---: | ---: | ---: | ---: |")
    else:
        print("| lag (scans) | rows re-labelled | world frame: MOTA (matches / misses / FP) |")
        print("| ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for lag in args.lags:
            out = Path(tmp) / f"lag-{lag}"
            n = relabel(args.run, out, None if lag == "all" else int(lag))
            if args.bag:
                sector = ("--bag", str(args.bag), "--sector", *args.sector)
                print(f"| {lag} | {n} | {_mota(out, *sector, '--annotations', 'walkers', '--frames', 'span')} | "
                      f"{_mota(out, *sector)} |")
            else:
                print(f"| {lag} | {n} | {_mota(out, '--truth', str(args.truth))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
