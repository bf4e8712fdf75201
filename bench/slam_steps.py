"""The SLAM front end's scan-to-scan step error against a reference, by match quality.

    python -m bench.slam_steps corrected LOG_NAME [--seed 1] [--drift strong|none] [--limit 500] [--set k=v ...]
    python -m bench.slam_steps sim SIM_DIR [--limit 400] [--set k=v ...]

Loop closing is off, so each step is what matching alone made of it. For a
corrected log (``$OBJECTMAP_DATA/carmen/NAME-corrected.log.gz``) the reference
is its GMapping poses and the odometry is them perturbed (``--drift strong``:
5 % scale, 3°/m heading bias; ``none``: the reference itself); for a simulator
folder (``objectmap simulate … --out SIM_DIR``) the reference is ``truth.npz``
and the odometry the log's own. Per pose quality (constrained, degenerate,
failed): how many, the median and 90th percentile of the step's position (m)
and heading (°) error, and the heading error summed over the log (the drift
that bends a map without loops); the odometry's step error for comparison.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from bench.common import data_root, read_scans
from objectmap import Pipeline, load_config, open_log
from objectmap.eval import perturb_scans
from objectmap.types import Pose

DATA = data_root() / "carmen"


def _scans(a) -> tuple[list, np.ndarray]:
    if a.mode == "corrected":
        raw, _ = read_scans(DATA / f"{a.source}-corrected.log.gz", a.limit)
        strength = (
            {"scale_bias": 0.05, "yaw_bias_deg_per_m": 3.0}
            if a.drift == "strong"
            else {"trans_sigma_per_m": 0, "rot_sigma_per_rad": 0, "rot_sigma_per_m_deg": 0, "scale_bias": 0, "yaw_bias_deg_per_m": 0}
        )
        scans, truth, _ = perturb_scans(raw, seed=a.seed, **strength)
        return scans, truth
    folder = Path(a.source)
    truth = np.load(folder / "truth.npz")["sensor_poses"]
    with open_log(folder / "log.clf") as reader:
        scans = [s for _, s in zip(range(a.limit), reader)]
    return scans, truth[: len(scans)]


def _error(truth_step: Pose, step: Pose) -> tuple[float, float]:
    d = truth_step.between(step)
    return math.hypot(d.x, d.y), math.degrees(d.theta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("corrected", "sim"))
    ap.add_argument("source", help="corrected: log name (e.g. edmonton); sim: a simulator output folder")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--drift", choices=("strong", "none"), default="strong")
    ap.add_argument("--limit", type=int, default=500)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args(argv)
    scans, truth = _scans(a)
    pipe = Pipeline(load_config(overrides=["objects.enabled=false", "slam.loop_closure.enabled=false", *a.overrides]))
    by: dict[str, list[tuple[float, float]]] = defaultdict(list)
    odom_err: list[tuple[float, float]] = []
    prev = prev_odom = None
    for i, scan in enumerate(scans):
        pose = pipe.step(scan).localized
        odom = scan.sensor_odometry()
        if i:
            ref = Pose.from_array(truth[i - 1]).between(Pose.from_array(truth[i]))
            by[pose.pose_quality.name.lower()].append(_error(ref, prev.between(pose.pose)))
            if odom is not None and prev_odom is not None:
                odom_err.append(_error(ref, prev_odom.between(odom)))
        prev, prev_odom = pose.pose, odom
    total = 0.0
    print(f"{a.mode} {a.source}: {len(scans)} scans, steps by pose quality (position m / heading °)")
    for quality, rows in sorted(by.items()):
        e = np.array(rows)
        total += e[:, 1].sum()
        print(f"  {quality:>11}: {len(e):4d}  median {np.median(e[:, 0]):.3f} / {np.median(np.abs(e[:, 1])):.2f}  "
              f"p90 {np.percentile(e[:, 0], 90):.3f} / {np.percentile(np.abs(e[:, 1]), 90):.2f}  heading sum {e[:, 1].sum():+.2f}")
    print(f"  heading drift over the log: {total:+.2f}°")
    if odom_err:
        o = np.array(odom_err)
        print(f"  odometry: median {np.median(o[:, 0]):.3f} / {np.median(np.abs(o[:, 1])):.2f}  "
              f"p90 {np.percentile(o[:, 0], 90):.3f} / {np.percentile(np.abs(o[:, 1]), 90):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
