"""Do our poses explain the scans worse than the reference does? Scan consistency on the corrected logs.

    python -m bench.scan_consistency [--logs acapulco edmonton ...] [--seeds 1 2] [--jobs 2] [--json FILE]
    python -m bench.scan_consistency --control --logs edmonton acapulco

The corrected logs' reference poses are GMapping's, built with the robot's
real odometry; ours are built from the scans and odometry perturbed at the
strong strength (5 % scale, 3°/m heading bias; bench/corrected_logs.py). ATE
against that reference cannot tell an error of ours from one of the
reference's in a direction the scans do not pin. This asks the scans
instead. For a pair of scans (i, j) and a trajectory, scan j's endpoints are
moved into scan i's frame by the trajectory's relative pose, and the residual
is the RMS distance to the nearest endpoint of scan i, each distance capped
at 0.3 m (a return with no partner counts 0.3 m). Pairs: every consecutive
pair, and every revisit (poses within 2 m in either trajectory, more than 30
scans apart). For each log and seed: the mean residual under the reference
and under our poses, and how often ours is the lower one. A trajectory that
explains the scans as well as the reference yet sits far from it (ATE) is
off along what the scans leave free: there, only odometry can say which is
right, and ours is perturbed.

``--control`` checks that the revisit residual sees a distortion of that size
where there are revisits: the reference itself is bent by an extra heading
increment per scan (its relative motions re-integrated) and scored the same
way against the unbent one.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.common import data_root, read_scans
from objectmap import load_config
from objectmap.eval import perturb_scans
from objectmap.eval.trajectory import absolute_trajectory_error
from objectmap.pipeline import Pipeline
from objectmap.types import Pose

CAP_M = 0.3
REVISIT_M = 2.0
REVISIT_GAP = 30


class _Endpoints:
    """Every scan's endpoints (sensor frame) and their KD-trees."""

    def __init__(self, scans) -> None:
        self.points = [s.points() for s in scans]
        self.trees = [cKDTree(p) if len(p) else None for p in self.points]

    def residual(self, poses: np.ndarray, i: int, j: int) -> float:
        if self.trees[i] is None or not len(self.points[j]):
            return float("nan")
        rel = Pose.from_array(poses[i]).inverse().compose(Pose.from_array(poses[j]))
        d, _ = self.trees[i].query(rel.transform(self.points[j]), distance_upper_bound=CAP_M)
        return float(np.sqrt(np.mean(np.minimum(d, CAP_M) ** 2)))

    def compare(self, ref: np.ndarray, est: np.ndarray, pairs) -> dict:
        r = np.array([[self.residual(ref, i, j), self.residual(est, i, j)] for i, j in pairs]).reshape(-1, 2)
        r = r[np.isfinite(r).all(axis=1)]
        if not len(r):
            return {"pairs": 0, "rms_ref_m": None, "rms_ours_m": None, "ours_lower": None}
        return {"pairs": len(r), "rms_ref_m": round(float(r[:, 0].mean()), 4),
                "rms_ours_m": round(float(r[:, 1].mean()), 4), "ours_lower": round(float(np.mean(r[:, 1] < r[:, 0])), 3)}


def _revisits(*trajectories: np.ndarray) -> list[tuple[int, int]]:
    """Scan pairs within REVISIT_M in any of the trajectories, more than REVISIT_GAP scans apart."""
    pairs = set()
    for poses in trajectories:
        pairs |= {(i, j) for i, j in cKDTree(poses[:, :2]).query_pairs(REVISIT_M) if abs(i - j) > REVISIT_GAP}
    return sorted(pairs)


def _ate(ref: np.ndarray, est: np.ndarray) -> float:
    order = np.arange(len(ref), dtype=np.float64)  # paired by order: some logs' stamps are all 0
    return round(absolute_trajectory_error(order, ref, order, est).rmse_m, 3)


def one(args) -> dict:
    path, seed = args
    raw, _ = read_scans(Path(path), None)
    scans, ref, _ = perturb_scans(raw, seed=seed, scale_bias=0.05, yaw_bias_deg_per_m=3.0)
    pipe = Pipeline(load_config(overrides=["objects.enabled=false"]))
    for s in scans:
        pipe.step(s)
    pipe.finish()
    _, est = pipe.slam.poses()
    ends = _Endpoints(raw)
    return {
        "log": Path(path).name.replace("-corrected.log.gz", ""),
        "seed": seed,
        "scans": len(scans),
        "ate_m": _ate(ref, est),
        "closures": pipe.slam.counts.loop_closures,
        "consecutive": ends.compare(ref, est, [(k, k + 1) for k in range(len(raw) - 1)]),
        "revisits": ends.compare(ref, est, _revisits(ref, est)),
    }


def _bent(poses: np.ndarray, deg_per_scan: float) -> np.ndarray:
    out = [Pose.from_array(poses[0])]
    turn = Pose(0.0, 0.0, np.radians(deg_per_scan))
    for k in range(1, len(poses)):
        step = Pose.from_array(poses[k - 1]).inverse().compose(Pose.from_array(poses[k]))
        out.append(out[-1].compose(turn).compose(step))
    return np.array([p.as_array() for p in out])


def control(path: Path, bends=(0.002, 0.005, 0.01)) -> list[dict]:
    """The reference against itself bent by ``bends`` degrees per scan."""
    raw, _ = read_scans(path, None)
    ref = np.array([s.logged_pose.as_array() for s in raw])
    ends = _Endpoints(raw)
    revisits = _revisits(ref)
    rows = []
    for d in bends:
        bent = _bent(ref, d)
        rows.append({"log": path.name.replace("-corrected.log.gz", ""), "bend_deg_per_scan": d,
                     "ate_m": _ate(ref, bent), "revisits": ends.compare(ref, bent, revisits)})
    return rows


def markdown(rows: list[dict]) -> str:
    out = ["| log | seed | ATE vs reference | closures | consecutive pairs: RMS reference / ours, ours lower | "
           "revisits: pairs, RMS reference / ours, ours lower |", "| --- | ---: | ---: | ---: | --- | --- |"]
    for r in rows:
        c, v = r["consecutive"], r["revisits"]
        rev = "none" if not v["pairs"] else (f"{v['pairs']}, {v['rms_ref_m']:.4f} / {v['rms_ours_m']:.4f} m, "
                                             f"{100 * v['ours_lower']:.0f} %")
        out.append(f"| {r['log']} | {r['seed']} | {r['ate_m']:.3f} m | {r['closures']} | "
                   f"{c['rms_ref_m']:.4f} / {c['rms_ours_m']:.4f} m, {100 * c['ours_lower']:.0f} % | {rev} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_root() / "carmen")
    ap.add_argument("--logs", nargs="*", help="log names (e.g. acapulco edmonton); default all")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--control", action="store_true", help="score the reference bent against itself instead (no SLAM)")
    a = ap.parse_args(argv)
    logs = sorted(a.data.glob("*-corrected.log.gz"))
    if a.logs:
        logs = [p for p in logs if p.name.replace("-corrected.log.gz", "") in a.logs]
    if not logs:
        ap.error(f"no corrected logs under {a.data}")
    if a.control:
        print("| log | bend (°/scan) | ATE vs reference | revisits: RMS reference / bent, bent lower |")
        print("| --- | ---: | ---: | --- |")
        for p in logs:
            for r in control(p):
                v = r["revisits"]
                print(f"| {r['log']} | {r['bend_deg_per_scan']} | {r['ate_m']:.3f} m | "
                      f"{v['rms_ref_m']:.4f} / {v['rms_ours_m']:.4f} m, {100 * v['ours_lower']:.0f} % |")
        return 0
    tasks = [(str(p), s) for p in logs for s in a.seeds]
    with mp.get_context("spawn").Pool(a.jobs, maxtasksperchild=1) as pool:
        rows = sorted(pool.imap_unordered(one, tasks), key=lambda r: (r["log"], r["seed"]))
    print(markdown(rows), end="")
    if a.json:
        from objectmap.io.atomic import write_json

        a.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(a.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
