"""SLAM on the corrected building logs under strong synthetic odometry drift.

Every ``*-corrected.log.gz`` under ``--data`` (default $OBJECTMAP_DATA/carmen) is
read with the default reader options; its GMapping-corrected poses are the
reference, and the odometry fed to SLAM is those poses perturbed by
:func:`objectmap.eval.perturb_odometry` at the given strength and seeds. One
row per (log, seed): ATE of odometry and of objectmap, failed and degenerate
matches, closures, latency. Objects are disabled (this measures SLAM).

    python -m bench.corrected_logs --seeds 1 2 3 --jobs 2 --json out/corrected.json --markdown out/corrected.md
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from bench.common import data_root, read_scans

STRENGTHS = {
    # name: perturb_odometry keyword arguments
    "default": {},
    "strong": {"scale_bias": 0.05, "yaw_bias_deg_per_m": 3.0},
}


def one(args):
    path, seed, strength, overrides, limit = args
    from objectmap import load_config
    from objectmap.eval.trajectory import absolute_trajectory_error
    from objectmap.pipeline import Pipeline
    from objectmap.run import peak_rss_mb
    from objectmap.eval import perturb_scans

    raw, total = read_scans(Path(path), limit)
    scans, truth, odom = perturb_scans(raw, seed=seed, **STRENGTHS[strength])
    pipe = Pipeline(load_config(overrides=["objects.enabled=false", *overrides]))
    lat = np.empty(len(scans))
    slowest: list[tuple[float, int, dict]] = []  # the slowest scans and where their time went
    t_all = time.perf_counter()
    for i, s in enumerate(scans):
        before = pipe.slam.times.as_dict()
        t0 = time.perf_counter()
        pipe.step(s)
        lat[i] = time.perf_counter() - t0
        if len(slowest) < 3 or lat[i] > slowest[-1][0]:
            after = pipe.slam.times.as_dict()
            parts = {k: round(1e3 * (after[k] - before[k]), 1) for k in after if after[k] - before[k] > 1e-3}
            slowest = sorted(slowest + [(float(lat[i]), i, parts)], key=lambda t: -t[0])[:3]
    pipe.finish()
    wall = time.perf_counter() - t_all
    # Scans are paired by their order, not their stamps: some of these logs
    # stamp every scan 0 (belgioioso, freiburg-campus) or go backwards.
    order = np.arange(len(scans), dtype=np.float64)
    _, est = pipe.slam.poses()
    a_odom = absolute_trajectory_error(order, truth, order, odom)
    a_slam = absolute_trajectory_error(order, truth, order, est)
    c = pipe.slam.counts
    return {
        "log": Path(path).name.replace("-corrected.log.gz", ""),
        "scans": len(scans),
        "seed": seed,
        "strength": strength,
        "odom_ate_m": a_odom.rmse_m,
        "ate_m": a_slam.rmse_m,
        "ate_max_m": a_slam.max_m,
        "failed": c.matches_failed,
        "degenerate": c.matches_degenerate,
        "keyframes": c.keyframes,
        "closures": c.loop_closures,
        "p50_ms": 1e3 * float(np.median(lat)),
        "p99_ms": 1e3 * float(np.percentile(lat, 99)),
        "max_ms": 1e3 * float(lat.max()),
        "wall_s": wall,
        "peak_rss_mb": peak_rss_mb(),  # this run's own process (maxtasksperchild=1)
        "times_ms_per_scan": {k: 1e3 * v / len(scans) for k, v in pipe.slam.times.as_dict().items()},
        "slowest_scans": [{"scan": i, "ms": round(1e3 * t, 1), "stages_ms": p} for t, i, p in slowest],
        "counts": dict(c.__dict__),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_root() / "carmen")
    ap.add_argument("--logs", nargs="*", help="log names (e.g. aces edmonton); default all")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--strength", choices=sorted(STRENGTHS), default="strong")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--limit", type=int, default=None, help="first N scans of each log")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path, help="write the tables of BENCHMARKS.md's corrected-logs section here")
    a = ap.parse_args(argv)
    logs = sorted(a.data.glob("*-corrected.log.gz"))
    if a.logs:
        logs = [p for p in logs if p.name.replace("-corrected.log.gz", "") in a.logs]
    rows = run_all(logs, a.seeds, a.strength, a.overrides, a.limit, a.jobs)
    by = {}
    for r in rows:
        by.setdefault(r["log"], []).append(r["ate_m"])
    print("\nlog: ATE mean ± std (max) over seeds")
    for k, v in by.items():
        print(f"  {k:>18}: {np.mean(v):.3f} ± {np.std(v):.3f} (max {max(v):.3f})")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(rows, indent=1))
    if a.markdown:
        a.markdown.parent.mkdir(parents=True, exist_ok=True)
        a.markdown.write_text(markdown(rows, a.strength, a.seeds, a.limit, a.overrides))
    return 0


def run_all(logs, seeds, strength="strong", overrides=(), limit=None, jobs=2) -> list[dict]:
    """One row per (log, seed), sorted; each run in a process of its own."""
    tasks = [(str(p), s, strength, tuple(overrides), limit) for p in logs for s in seeds]
    rows = []
    # maxtasksperchild=1: a fresh process per run, so its peak RSS is its own.
    with mp.get_context("spawn").Pool(jobs, maxtasksperchild=1) as pool:
        for r in pool.imap_unordered(one, tasks):
            rows.append(r)
            print(
                f"{r['log']:>18} seed {r['seed']}: odom {r['odom_ate_m']:.3f} m -> {r['ate_m']:.3f} m "
                f"(max {r['ate_max_m']:.2f}) failed {r['failed']} degen {r['degenerate']} closures {r['closures']} "
                f"p99 {r['p99_ms']:.0f} ms max {r['max_ms']:.0f} ms wall {r['wall_s']:.0f} s rss {r['peak_rss_mb']:.0f} MB; "
                f"slowest {r['slowest_scans'][0] if r['slowest_scans'] else '-'}",
                flush=True,
            )
    rows.sort(key=lambda r: (r["log"], r["seed"]))
    return rows


def markdown(rows: list[dict], strength: str, seeds, limit=None, overrides=()) -> str:
    """Two tables: ATE per log over seeds (odometry beside ours), then cost."""
    out = [
        f"Strength `{strength}` ({STRENGTHS[strength] or 'perturb_odometry defaults'}), seeds "
        f"{', '.join(map(str, seeds))}{f', at most {limit} scans per log' if limit else ''}"
        f"{', ' + ' '.join(overrides) if overrides else ''}; objects disabled. ATE: RMSE after one SE(2) "
        "alignment, scans paired by order (some logs stamp every scan 0).",
        "",
        "| log | scans | odometry ATE (m), mean | objectmap ATE (m), mean ± std | worst seed (m) | failed / degenerate matches | closures |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["log"], []).append(r)
    for log, rs in by.items():
        ate = np.array([r["ate_m"] for r in rs])
        out.append(
            f"| {log} | {rs[0]['scans']} | {np.mean([r['odom_ate_m'] for r in rs]):.3f} | {ate.mean():.3f} ± {ate.std():.3f} "
            f"| {ate.max():.3f} | {sum(r['failed'] for r in rs)} / {sum(r['degenerate'] for r in rs)} "
            f"| {sum(r['closures'] for r in rs)} |"
        )
    out += [
        "",
        "| log | p50 (ms) | p99 (ms), worst seed | max (ms), worst seed | peak RSS (MB), worst seed | slowest scan's stages (ms) |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for log, rs in by.items():
        worst = max(rs, key=lambda r: r["max_ms"])
        slow = worst["slowest_scans"][0]["stages_ms"] if worst["slowest_scans"] else {}
        out.append(
            f"| {log} | {np.median([r['p50_ms'] for r in rs]):.0f} | {max(r['p99_ms'] for r in rs):.0f} "
            f"| {worst['max_ms']:.0f} | {max(r.get('peak_rss_mb', float('nan')) for r in rs):.0f} | {', '.join(f'{k} {v:.0f}' for k, v in slow.items())} |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
