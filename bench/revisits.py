"""How much a corrected log offers to close loops against: revisits in its reference poses.

    python -m bench.revisits [LOG_NAME ...] [--limit 500] [--gap 30]

For each ``$OBJECTMAP_DATA/carmen/NAME-corrected.log.gz`` (default: all), over
its first ``--limit`` scans: the path length, the median step, and how many
scans have an earlier pose at least ``--gap`` scans back (loop closing's
``min_keyframe_gap`` when every scan is a keyframe, as on these sparse logs)
within 2 m and within 5 m, and of those within 2 m how many face the other
way (|Δθ| > 90°: a 180° laser then shares only the side walls with the first
pass). The reference poses are GMapping's; no SLAM runs.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from bench.common import data_root, read_scans
from objectmap.types import wrap_angle

DATA = data_root() / "carmen"


def revisits(poses: np.ndarray, gap: int) -> dict:
    xy = poses[:, :2]
    tree = cKDTree(xy)
    near2 = near5 = opposite = 0
    for j in range(len(xy)):
        old5 = [i for i in tree.query_ball_point(xy[j], 5.0) if j - i >= gap]
        if not old5:
            continue
        near5 += 1
        d = np.hypot(*(xy[old5] - xy[j]).T)
        if d.min() <= 2.0:
            near2 += 1
            i = old5[int(np.argmin(d))]
            opposite += abs(wrap_angle(poses[j, 2] - poses[i, 2])) > np.pi / 2
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(1)
    return {"scans": len(xy), "path_m": float(steps.sum()), "median_step_m": float(np.median(steps)),
            "within_2m": near2, "within_5m": near5, "opposite_within_2m": int(opposite)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*")
    ap.add_argument("--limit", type=int, default=500)
    ap.add_argument("--gap", type=int, default=30)
    a = ap.parse_args(argv)
    names = a.logs or sorted(p.name.replace("-corrected.log.gz", "") for p in DATA.glob("*-corrected.log.gz"))
    print("| log | scans | path (m) | median step (m) | scans with an old pose ≤ 2 m | ≤ 5 m | ≤ 2 m facing the other way |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in names:
        scans, _ = read_scans(DATA / f"{name}-corrected.log.gz", a.limit)
        poses = np.array([s.logged_pose.as_array() for s in scans])  # the sensor poses (GMapping)
        r = revisits(poses, a.gap)
        print(f"| {name} | {r['scans']} | {r['path_m']:.0f} | {r['median_step_m']:.2f} | {r['within_2m']} | {r['within_5m']} | {r['opposite_within_2m']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
