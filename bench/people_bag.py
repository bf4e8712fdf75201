"""People on the annotated leg_tracker bag, scored as the benchmark scores it, per switch.

    python -m bench.people_bag [--bag $OBJECTMAP_DATA/rosbag/general_tracking_moving_1.bag.zip] [--jobs 2] [--markdown FILE]

Each row is one `objectmap run` of the bag with the row's `--set` overrides,
then `eval mot --bag --sector -80 12` (benchmark protocol, movers unless the
row says otherwise; `--seen-only` where it says so). The rows are the table of the README's "People on real
lasers": the paper's reading, each switch added to it alone, and the defaults.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

PAPER = [
    "experimental.objects.individuation.pose_aware=false",
    "experimental.objects.tracking.displaced_both_ways=false",
    "experimental.objects.tracking.mover_min_moving_frames=1",
    "experimental.objects.tracking.mover_missing_frames_tolerated=null",
    "experimental.objects.tracking.movers_survive_merges=false",
    "experimental.objects.tracking.mover_filter=false",
]
STRAIGHT = "experimental.objects.tracking.moving_min_straightness=0.6"
NOMF = "experimental.objects.tracking.mover_filter=false"
# (label, overrides, people, protocol[, seen only])
ROWS = [
    ("the paper: " + " ".join(f"`{o}`" for o in PAPER), PAPER, "mover", "benchmark"),
    ("… scoring moving tracks instead (`--people moving`)", PAPER, "moving", "benchmark"),
    ("… `--protocol objectmap` (earlier protocol, moving tracks)", PAPER, "moving", "objectmap"),
    ("paper + `experimental.objects.individuation.pose_aware=true`", [*PAPER, "experimental.objects.individuation.pose_aware=true"], "mover", "benchmark"),
    ("paper + `experimental.objects.tracking.displaced_both_ways=true`", [*PAPER, "experimental.objects.tracking.displaced_both_ways=true"], "mover", "benchmark"),
    ("paper + `experimental.grid.rim_rule=ever_free`", [*PAPER, "experimental.grid.rim_rule=ever_free"], "mover", "benchmark"),
    ("paper + `experimental.grid.rim_rule=permanent_only`", [*PAPER, "experimental.grid.rim_rule=permanent_only"], "mover", "benchmark"),
    ("paper + `experimental.objects.tracking.mover_min_travel_m=0.5`", [*PAPER, "experimental.objects.tracking.mover_min_travel_m=0.5"], "mover", "benchmark"),
    (
        "paper + `experimental.objects.tracking.mover_missing_frames_tolerated=3 experimental.objects.tracking.movers_survive_merges=true`",
        [*PAPER, "experimental.objects.tracking.mover_missing_frames_tolerated=3", "experimental.objects.tracking.movers_survive_merges=true"],
        "mover",
        "benchmark",
    ),
    ("paper + `experimental.objects.tracking.mover_filter=true`", [*PAPER, "experimental.objects.tracking.mover_filter=true"], "mover", "benchmark"),
    ("paper + `experimental.objects.tracking.moving_min_straightness=0.6`", [*PAPER, "experimental.objects.tracking.moving_min_straightness=0.6"],
     "mover", "benchmark"),
    ("defaults without the learned mover filter (`experimental.objects.tracking.mover_filter=false`)", [NOMF], "mover", "benchmark"),
    ("… + `experimental.objects.tracking.moving_min_straightness=0.6`", [NOMF, STRAIGHT], "mover", "benchmark"),
    ("… + `experimental.objects.tracking.moving_min_straightness=0.5`", [NOMF, STRAIGHT[:-1] + "5"], "mover", "benchmark"),
    ("… + `experimental.objects.tracking.moving_min_straightness=0.8`", [NOMF, STRAIGHT[:-1] + "8"], "mover", "benchmark"),
    ("… + `experimental.objects.tracking.moving_min_straightness=0.6`, scored `--seen-only`", [NOMF, STRAIGHT], "mover",
     "benchmark", True),
    ("… scored `--seen-only`", [NOMF], "mover", "benchmark", True),
    (
        "defaults without `mover_missing_frames_tolerated=3 movers_survive_merges=true`",
        ["experimental.objects.tracking.mover_missing_frames_tolerated=null", "experimental.objects.tracking.movers_survive_merges=false"],
        "mover",
        "benchmark",
    ),
    ("defaults + `slam.use_odometry=false`", ["slam.use_odometry=false"], "mover", "benchmark"),
    ("defaults + `experimental.grid.grazing_margin_max_m=0` (the plain free margin, as before)",
     ["experimental.grid.grazing_margin_max_m=0"], "mover", "benchmark"),
    ("… scored `--seen-only`", ["experimental.grid.grazing_margin_max_m=0"], "mover", "benchmark", True),
    ("defaults + `experimental.grid.grazing_one_sided=false` (the grazing margin from centred triples only, as before)",
     ["experimental.grid.grazing_one_sided=false"], "mover", "benchmark"),
    ("… scored `--seen-only`", ["experimental.grid.grazing_one_sided=false"], "mover", "benchmark", True),
    ("defaults + `experimental.objects.tracking.moving_min_straightness=0.6`", [STRAIGHT], "mover", "benchmark"),
    ("defaults + `experimental.objects.tracking.mover_filter_sigma=2.5`", ["experimental.objects.tracking.mover_filter_sigma=2.5"], "mover",
     "benchmark"),
    ("defaults + `experimental.objects.tracking.mover_filter_sigma=3.5`", ["experimental.objects.tracking.mover_filter_sigma=3.5"], "mover",
     "benchmark"),
    ("defaults + `experimental.objects.tracking.mover_min_moving_frames=1`, scored `--seen-only`",
     ["experimental.objects.tracking.mover_min_moving_frames=1"], "mover", "benchmark", True),
    ("defaults, scored `--seen-only`", [], "mover", "benchmark", True),
    ("**defaults**", [], "mover", "benchmark"),
]


def run_row(bag: Path, out: Path, i: int, overrides: list[str], people: str, protocol: str, seen_only: bool = False) -> dict:
    d = out / f"row{i:02d}"
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "objectmap", "run", str(bag), "--out", str(d), "--set", "output.progress=false", *sets]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    js = out / f"row{i:02d}.mot.json"  # beside the run folder: a run folder holds only what a run writes
    subprocess.run(
        [sys.executable, "-m", "objectmap", "eval", "mot", str(d), "--bag", str(bag), "--sector", "-80", "12",
         "--people", people, "--protocol", protocol, "--json", str(js), *(["--seen-only"] if seen_only else [])],
        check=True, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    run = json.loads((d / "run.json").read_text())
    return {"mot": json.loads(js.read_text())["tracking"], "realtime_factor": run.get("realtime_factor")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    from bench.common import REPO as root
    from bench.common import data_root

    ap.add_argument("--bag", type=Path, default=data_root() / "rosbag/general_tracking_moving_1.bag.zip")
    ap.add_argument("--out", type=Path, default=root / "out/people_bag")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--rows", type=int, nargs="*", help="row numbers to run (default all)")
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bag = a.bag
        if bag.suffix == ".zip":
            with zipfile.ZipFile(bag) as z:
                name = next(n for n in z.namelist() if n.endswith(".bag"))
                z.extract(name, tmp)
            bag = Path(tmp) / name
        picked = [(i, r) for i, r in enumerate(ROWS) if not a.rows or i in a.rows]
        with ThreadPoolExecutor(a.jobs) as pool:
            results = list(pool.map(lambda ir: run_row(bag, a.out, ir[0], *ir[1][1:]), picked))
    lines = [
        "| configuration (`--set`) | MOTA | MOTP | matches | misses | FP | switches |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for (i, (label, *_)), r in zip(picked, results):
        m = r["mot"]
        motp = "–" if m["motp_m"] is None else f"{m['motp_m']:.3f} m"
        lines.append(
            f"| {label} | {100 * m['mota']:.1f} % | {motp} | {m['matches']} | {m['misses']} "
            f"| {m['false_positives']} | {m['id_switches']} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if a.markdown:
        a.markdown.parent.mkdir(parents=True, exist_ok=True)
        a.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
