"""How the readings on annotated people are labelled, on an annotated leg_tracker bag.

    python -m bench.people_labels BAG [--set KEY=VALUE ...] [--compare KEY=VALUE ...]

SLAM runs over the bag (objects off: labels do not depend on them) with the
default configuration plus ``--set``, and, with ``--compare``, once more with
those overrides added. On every scan with annotations (each on the scan
received before it, as the benchmark assigns them), the readings within 0.3 m
of an annotated person are "on people", those farther than 1 m from all of
them "elsewhere". Printed: the share of each labelled dynamic, static and
unlabelled. Dynamic on people is what individuation can start a tracker from;
dynamic elsewhere is mostly walls and clutter, plus people nobody annotated.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

from objectmap import Pipeline
from objectmap.config import load_config
from objectmap.eval.bag import read_annotations, read_scan_stamps, bag_file, scan_before
from objectmap.io import open_log
from objectmap.types import ReadingLabel

NEAR_M, FAR_M = 0.3, 1.0


def shares(bag: Path, overrides: list[str]) -> tuple[collections.Counter, collections.Counter]:
    a_stamp, _, a_xy = read_annotations(bag)
    _, received, flipped = read_scan_stamps(bag, None)
    a_scan = scan_before(received, a_stamp)
    by_scan: dict[int, list[np.ndarray]] = collections.defaultdict(list)
    for s, xy in zip(a_scan, a_xy):
        if s >= 0:
            by_scan[int(s)].append(np.array([xy[0], -xy[1] if flipped else xy[1]]))
    cfg = load_config(None, ["objects.enabled=false", *overrides])
    pipe = Pipeline(cfg)
    near: collections.Counter = collections.Counter()
    far: collections.Counter = collections.Counter()
    with open_log(bag) as log:
        for k, scan in enumerate(log):
            loc = pipe.step(scan).localized
            if k not in by_scan or not len(loc.endpoints):
                continue
            people = loc.pose.transform(np.array(by_scan[k]))
            d = np.hypot(loc.endpoints[:, None, 0] - people[None, :, 0], loc.endpoints[:, None, 1] - people[None, :, 1]).min(1)
            near.update(loc.labels[d < NEAR_M].tolist())
            far.update(loc.labels[d > FAR_M].tolist())
    return near, far


def _row(name: str, c: collections.Counter) -> str:
    n = max(sum(c.values()), 1)
    pct = [100 * c[int(lab)] / n for lab in (ReadingLabel.DYNAMIC, ReadingLabel.STATIC, ReadingLabel.UNLABELLED)]
    return f"{name} | " + " | ".join(f"{p:.1f} %" for p in pct) + f" | {sum(c.values())}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--compare", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    variants = [a.sets] + ([a.sets + a.compare] if a.compare else [])
    print("| configuration | readings | dynamic | static | unlabelled | n |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    with bag_file(a.bag) as path:
        for v in variants:
            near, far = shares(path, v)
            name = " ".join(f"`{o}`" for o in v) or "defaults"
            print(f"| {name} | " + _row(f"on people (< {NEAR_M} m)", near) + " |")
            print(f"| {name} | " + _row(f"elsewhere (> {FAR_M} m)", far) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
