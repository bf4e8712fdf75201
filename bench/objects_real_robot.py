"""People on real robots: every row of the issue "Objects on a real robot", measured with the defaults.

    python -m bench.objects_real_robot [--bag $OBJECTMAP_DATA/rosbag/general_tracking_moving_1.bag.zip]
                                       [--jobs 2] [--set KEY=VALUE ...] [--markdown FILE]

Each row is one ``objectmap simulate`` (built-in scenario, its own seed) or the annotated bag, one
``objectmap run`` with the defaults plus ``--set``, and ``objectmap eval mot``:

- the bag under the benchmark's protocol (``--sector -80 12``), and walkers only over the annotated
  span (``--annotations walkers --frames span``);
- every simulation scored as ``eval all`` scores it (world frame), and, for the scenarios whose robot
  has no odometry or a narrow laser (``follow``, ``outdoor``), also in the sensor frame
  (``--frame sensor``: a drifting map does not count against tracking);
- the first-sight delay (first annotated scan with >= 3 beams on a person to its first match as a
  mover): median and p90 in scans, over the people who walk (``--annotations walkers``).

Real-time factors are whole ``objectmap run`` processes on this machine (it may be shared: compare
ratios, not seconds).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from bench.common import data_root

DATA = data_root()
SCENARIOS = ("lab", "hallway", "long_loop", "crowd", "follow", "outdoor")
SENSOR_FRAME = ("follow", "outdoor")


def _objectmap(*args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "objectmap", *args], check=True, capture_output=True, text=True)
    return out.stdout


def _mot(run: Path, *args: str) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json") as fh:
        _objectmap("eval", "mot", str(run), *args, "--json", fh.name)
        return json.loads(Path(fh.name).read_text())["tracking"]


def _realtime(log: str) -> float:
    m = re.search(r"\(([\d.]+)x real time\)", log)
    return float(m.group(1)) if m else float("nan")


def _run(log: Path, out: Path, sets: list[str]) -> float:
    args = [a for s in ["output.progress=false", *sets] for a in ("--set", s)]
    return _realtime(_objectmap("run", str(log), "--out", str(out), *args))


def scenario(name: str, tmp: Path, sets: list[str]) -> dict:
    sim = tmp / f"sim-{name}"
    _objectmap("simulate", name, "--out", str(sim))
    run = tmp / f"run-{name}"
    row = {"name": name, "realtime": _run(sim / "log.clf", run, sets)}
    counts = json.loads((run / "run.json").read_text())["counts"]
    row["scans_local_grid"] = counts.get("scans_labelled_by_local_grid", 0)
    row["scans"] = counts["scans"]
    row["world"] = _mot(run, "--truth", str(sim))
    row["walkers"] = _mot(run, "--truth", str(sim), "--annotations", "walkers")
    if name in SENSOR_FRAME:
        row["sensor"] = _mot(run, "--truth", str(sim), "--frame", "sensor")
    return row


def bag(path: Path, tmp: Path, sets: list[str]) -> dict:
    from objectmap.eval.bag import bag_file  # a .bag.zip, as the benchmark ships it, is run extracted

    run = tmp / "run-bag"
    with bag_file(path) as plain:
        row = {"name": path.name, "realtime": _run(plain, run, sets)}
    sector = ("--bag", str(path), "--sector", "-80", "12")
    row["benchmark"] = _mot(run, *sector)
    row["walkers_span"] = _mot(run, *sector, "--annotations", "walkers", "--frames", "span")
    row["walkers_span_seen"] = _mot(run, *sector, "--annotations", "walkers", "--frames", "span", "--seen-only")
    return row


def _pct(m: dict) -> str:
    v = m.get("mota")
    return "–" if v is None else f"{100 * v:.1f} %"


def _counts(m: dict) -> str:
    return f"{m['matches']} / {m['misses']} / {m['false_positives']}"


def _delay(m: dict) -> str:
    fs = m["first_sight"]
    show = lambda v: "never" if v is None else f"{v:g}"  # noqa: E731
    return f"{show(fs['median_frames'])} / {show(fs['p90_frames'])} ({fs['never_found']} of {fs['people']} never)"


def markdown(rows: list[dict], bag_row: dict | None) -> str:
    lines = ["| data | scored | MOTA | matches / misses / FP | first sight → mover, median / p90 scans | real time |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    if bag_row is not None:
        for key, label in (("benchmark", "benchmark protocol"), ("walkers_span", "walkers, span"),
                           ("walkers_span_seen", "walkers, span, --seen-only")):
            m = bag_row[key]
            lines.append(f"| {bag_row['name']} | {label} | {_pct(m)} | {_counts(m)} | {_delay(m)} | "
                         f"{bag_row['realtime']:.1f}× |")
    for r in rows:
        local = f", local grid on {r['scans_local_grid']} of {r['scans']} scans" if r["scans_local_grid"] else ""
        lines.append(f"| {r['name']} | world frame{local} | {_pct(r['world'])} | {_counts(r['world'])} | "
                     f"{_delay(r['walkers'])} | {r['realtime']:.1f}× |")
        if "sensor" in r:
            lines.append(f"| {r['name']} | sensor frame | {_pct(r['sensor'])} | {_counts(r['sensor'])} | | |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=DATA / "rosbag" / "general_tracking_moving_1.bag.zip")
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="objectmap-people-") as tmp_name:
        tmp = Path(tmp_name)
        with ThreadPoolExecutor(a.jobs) as pool:
            rows = list(pool.map(lambda n: scenario(n, tmp, a.sets), a.scenarios))
            bag_row = None
            if a.bag.exists():
                bag_row = bag(a.bag, tmp, a.sets)
            else:
                print(f"{a.bag}: not found, the bag rows are skipped", file=sys.stderr)
    text = markdown(rows, bag_row)
    print(text, end="")
    if a.markdown:
        a.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
