#!/usr/bin/env python3
"""Benchmarks of objectmap's SLAM and object stages (``make bench``).

What is measured, and why each figure is computed the way it is:

* **SLAM accuracy on MIT CSAIL** — the relation metric of Kümmerle et al.
  2009: for every hand-checked relation δ*_ij (pose at t_j in the frame at
  t_i) the error ε = δ*⁻¹ ∘ (x_i⁻¹ ∘ x_j) is split into ‖t(ε)‖ and |θ(ε)|,
  reported as mean ± std. Relative errors need no alignment, so raw odometry,
  objectmap without and with loop closure, and the published systems are
  directly comparable.
* **SLAM from synthetic odometry** — the GMapping-corrected logs carry
  near-ground-truth poses but no raw odometry. Their base poses are corrupted
  by :func:`objectmap.eval.perturb_odometry` (seeded random and systematic
  wheel errors), fed back as the scans' odometry, and the absolute trajectory
  error (RMSE after one SE(2) alignment) of the perturbed odometry and of
  objectmap's estimate is reported against the corrected poses.
* **Speed** — every ``Pipeline.step`` is timed with ``perf_counter``; p50 /
  p99 / max are per-scan latencies, the real-time factor is data duration /
  wall time (steps plus the final optimisation), and the per-stage ms/scan
  come from the stages' own counters. The log is read into memory first so
  parsing is not in the SLAM figures (it has its own benchmark).
* **Flatness** — median ms/scan in windows at the start, middle and end of
  the log; a pipeline whose per-scan work grows with the map would show a
  ratio last/first well above 1.
* **Object stages** — per-scan cost of ``ObjectDiscovery.step`` and its five
  parts, taken as the per-scan increase of the stage counters.
* **Readers** — scans/s of a full streaming pass.

Sub-second figures are medians over ≥ 3 repeats; everything stochastic is
seeded. Absolute times are from the machine described at the top of the
report, which may be shared: the 1-minute load average at the start and the
end and the CPU/wall ratio of each run are recorded so a reader can tell.

Usage::

    .venv/bin/python -m bench.run            # full run, writes BENCHMARKS.md and bench/results.json
    .venv/bin/python -m bench.run --quick    # < 2 min smoke run, writes under out/bench-quick/
    .venv/bin/python -m bench.run --only objects
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from bench import live_latency, scaling, whole_runs
from bench.common import REPO, TESTS_DATA, log
from bench.harness import Context, Outcome, Plan, Skip, header
from bench.objects import bench_objects, bench_readers, md_objects, md_readers
from bench.slam import (
    bench_corrected,
    bench_flatness,
    bench_slam,
    bench_unseen,
    md_corrected,
    md_flatness,
    md_slam,
    md_unseen,
)
from objectmap.io.atomic import write_json, write_text
from objectmap.run import peak_rss_mb

BENCHMARKS = ("slam", "corrected", "unseen", "flatness", "objects", "readers", "whole", "categories", "long_run", "movers", "area", "online")

# Published MIT CSAIL relation errors quoted next to ours (translation m, rotation deg; None = not quoted).


# ============================================================ machine and versions
def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem_gb = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    try:
        nproc = int(subprocess.run(["nproc"], capture_output=True, text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError, ValueError):
        nproc = len(os.sched_getaffinity(0))
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "nproc": nproc,
        "cpu_model": cpu,
        "memory_gb": mem_gb,
    }


def versions() -> dict:
    out = {}
    for dist in ("objectmap", "numpy", "scipy", "gtsam", "filterpy", "rosbags", "pydantic", "PyYAML"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "objectmap"], cwd=REPO, capture_output=True, text=True, check=False)
        return rev.stdout.strip() + (" (objectmap/ has uncommitted changes)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ============================================================ output
def jsonable(obj):
    """Dataclasses → dicts, numpy → Python, NaN/inf → None (the writer refuses NaN)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name != "latencies_s"}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def markdown(report: dict, outcomes: Sequence[Outcome]) -> str:
    m, v = report["machine"], report["versions"]
    L = [
        "# objectmap benchmarks",
        "",
        "_This file is written whole by `make bench` (`bench/run.py`); do not edit it by hand. "
        "Studies measured by hand are in [docs/experiments/](docs/experiments/)._",
        "",
        f"Generated by `{report['command']}` on {report['date']} (git {report['git']}), "
        f"total wall time {report['total_wall_s']:.0f} s. " + ("**Quick smoke run: logs are cut short.** " if report["quick"] else ""),
        "Regenerate with `make bench` (full, ~35 min on 2 cores) or `.venv/bin/python -m bench.run --quick`.",
        "",
        ("**All absolute times are from this machine**, which was not reserved for the benchmark: the load "
        f"average (1 min) was {report['load_start'][0]:.2f} at the start and {report['load_end'][0]:.2f} at the end, and the "
        "CPU/wall column shows how much of a core each run got (1.0 = a full core, single-threaded)."),
        "",
        "| machine | |",
        "| --- | --- |",
        f"| platform | {m['platform']} |",
        f"| CPU | {m['cpu_model']} |",
        f"| nproc | {m['nproc']} |",
        f"| memory | {m['memory_gb']} GB |",
        f"| Python | {m['python']} |",
        "| packages | " + ", ".join(f"{k} {val}" for k, val in v.items()) + " |",
        f"| peak RSS | {report['peak_rss_mb']:.0f} MB (whole run, `getrusage`) |",
        "",
    ]
    by = {o.name: o for o in outcomes}
    for name in BENCHMARKS:
        o = by.get(name)
        if o is None:
            continue
        L += SECTIONS[name][1](o)
        L.append("")
    return "\n".join(L).rstrip() + "\n"


# ============================================================ 5. whole runs
def bench_whole(ctx: Context) -> tuple[whole_runs.WholeRun, ...]:
    """``objectmap run`` end to end, default configuration, one process per run."""
    plan = ctx.plan
    runs = [whole_runs.whole_run("tests/data/mit-csail-head.clf.gz (300 scans)", TESTS_DATA / "mit-csail-head.clf.gz",
                                 repeats=3)]
    if plan.quick:
        return tuple(runs)
    # The corrected Intel log holds 4 scans out of time order; a user runs it with --skip-bad-lines.
    for name, options in (("mit-csail.clf", ()), ("intel-corrected.log.gz", ("--skip-bad-lines",))):
        path = ctx.carmen(name)
        if path is not None:
            runs.append(whole_runs.whole_run(name + (" (--skip-bad-lines)" if options else ""), path, options=options))
    archive = ctx.data / "rosbag" / "general_tracking_moving_1.bag.zip"
    if archive.is_file():
        with tempfile.TemporaryDirectory(prefix="objectmap-bench-bag-") as tmp:
            bag = whole_runs.unzip_bag(archive, Path(tmp))
            runs.append(whole_runs.whole_run("general_tracking_moving_1.bag", bag))
    from objectmap.sim import builtin_scenarios, simulate

    for name in sorted(builtin_scenarios()):
        with tempfile.TemporaryDirectory(prefix="objectmap-bench-sim-") as tmp:
            simulate(name, tmp, seed=plan.seed)
            runs.append(whole_runs.whole_run(f"simulated `{name}`", Path(tmp) / "log.clf", repeats=3))
    return tuple(runs)


def md_whole(o: Outcome) -> list[str]:
    L = header(o, "5. Whole runs: wall time, real-time factor and peak memory")
    return L + whole_runs.md_whole(o.result) if o.status == "ok" else L


# ============================================================ 6. categories
def bench_categories(ctx: Context) -> scaling.CategoryScaling:
    sizes = (10, 100) if ctx.plan.quick else (10, 100, 1000)
    return scaling.bench_categories(sizes=sizes, queries=10 if ctx.plan.quick else 30, seed=ctx.plan.seed)


def md_categories(o: Outcome) -> list[str]:
    L = header(o, "6. Scaling with the number of learned categories")
    return L + scaling.md_categories(o.result) if o.status == "ok" else L


# ============================================================ 7-9. simulated scaling
def bench_long_run(ctx: Context) -> scaling.LongRun:
    if ctx.plan.quick:
        return scaling.bench_long_run(scans=1000, centres=(100, 950), seed=ctx.plan.seed)
    return scaling.bench_long_run(scans=10_000, centres=(100, 1000, 9950), seed=ctx.plan.seed)


def md_long_run(o: Outcome) -> list[str]:
    L = header(o, "7. Flatness over a long simulated run")
    return L + scaling.md_long_run(o.result) if o.status == "ok" else L


def bench_movers(ctx: Context):
    if ctx.plan.quick:
        return scaling.bench_movers(counts=(1, 10), seed=ctx.plan.seed, duration_s=12.0)
    return scaling.bench_movers(counts=(1, 10, 100), seed=ctx.plan.seed)


def md_movers(o: Outcome) -> list[str]:
    L = header(o, "8. Scaling with the number of moving objects")
    return L + scaling.md_movers(o.result) if o.status == "ok" else L


def bench_area(ctx: Context):
    return scaling.bench_area(sides=(10.0, 30.0) if ctx.plan.quick else (10.0, 30.0, 90.0), seed=ctx.plan.seed)


def md_area(o: Outcome) -> list[str]:
    L = header(o, "9. Scaling with the map area")
    return L + scaling.md_area(o.result) if o.status == "ok" else L


# ============================================================ 10. online latency
def bench_online(ctx: Context) -> list[dict]:
    """End-to-end latency through the emulators and a pty (bench/live_latency.py)."""
    scans = 120 if ctx.plan.quick else 240
    results = []
    with tempfile.TemporaryDirectory(prefix="objectmap-bench-live-") as tmp:
        log = Path(tmp) / "log.clf"
        live_latency.write_carmen(log, live_latency.load_scans(live_latency.DEFAULT_LOG)[: scans + 5])
        for sensor in ("sick", "hokuyo"):
            for hz in (12.0, 40.0):
                results.append(live_latency.measure(sensor, hz, log, scans, Path(tmp)))
        # Issue 15's live goal: a true 40 Hz stream of 1081 beams (simulated, so its motion is 40 Hz motion).
        fast = live_latency.load_scans(live_latency.scenario_log("lab_utm30", Path(tmp)))
        n = 800 if ctx.plan.quick else len(fast) - 5
        live_latency.write_carmen(log, fast[: n + 5])
        (Path(tmp) / "utm30").mkdir()
        row = live_latency.measure("hokuyo", 40.0, log, n, Path(tmp) / "utm30")
        results.append({**row, "sensor": "hokuyo (lab_utm30, 1081 beams)"})
    return results


def md_online(o: Outcome) -> list[str]:
    L = header(o, "10. Online: end-to-end latency per scan against the scan period")
    if o.status != "ok":
        return L
    return L + [
        "From the last byte of a telegram received (emulated SICK LMS / Hokuyo on a pseudo-terminal, replaying the "
        "MIT CSAIL excerpt at a fixed rate) to the updated pose and tracks, through `objectmap live`'s reader thread, "
        "queue and the same pipeline as `run` (default configuration). The budget is one scan period; stale scans "
        "(lag > 1 s) are skipped, never unrecorded. The excerpt was logged at 4.7 Hz, so each scan moves as far as "
        "at 4.7 Hz whatever the send rate: matching is harder than for a true 40 Hz stream. The last row is that "
        "stream: the simulated `lab_utm30` (the lab seen by a 1081-beam, 270°, 40 Hz laser, 104 s), whole.",
        "",
        *live_latency.markdown(o.result).rstrip("\n").split("\n"),
    ]


SECTIONS: dict[str, tuple[Callable[[Context], object], Callable[[Outcome], list[str]]]] = {
    "slam": (bench_slam, md_slam),
    "corrected": (bench_corrected, md_corrected),
    "unseen": (bench_unseen, md_unseen),
    "flatness": (bench_flatness, md_flatness),
    "objects": (bench_objects, md_objects),
    "readers": (bench_readers, md_readers),
    "whole": (bench_whole, md_whole),
    "categories": (bench_categories, md_categories),
    "long_run": (bench_long_run, md_long_run),
    "movers": (bench_movers, md_movers),
    "area": (bench_area, md_area),
    "online": (bench_online, md_online),
}


# ============================================================ main
def readable(path: Path) -> None:
    """Give a report the usual file mode: the atomic writer's temporary file is
    created 0600 (mkstemp), and the rename keeps that mode."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def run_one(name: str, ctx: Context) -> Outcome:
    log(f"{name} …")
    t0 = time.perf_counter()
    try:
        result = SECTIONS[name][0](ctx)
        status, notes = "ok", ()
    except Skip as exc:
        result, status, notes = None, "skipped", (str(exc),)
    except Exception as exc:  # noqa: BLE001 - one failing benchmark must not hide the others' figures
        traceback.print_exc()
        result, status, notes = None, "failed", (f"{type(exc).__name__}: {exc}",)
    seconds = time.perf_counter() - t0
    log(f"{name}: {status} in {seconds:.1f} s")
    return Outcome(name, status, seconds, peak_rss_mb(), result, notes)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short smoke run (< 2 min): logs cut short, fewer repeats")
    ap.add_argument("--only", choices=BENCHMARKS, action="append", help="run only this benchmark (repeatable)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the synthetic odometry (log k uses seed + k)")
    ap.add_argument("--md", type=Path, help="markdown report (default BENCHMARKS.md; out/bench-quick/ for --quick/--only)")
    ap.add_argument("--json", type=Path, help="JSON results (default bench/results.json; out/bench-quick/ for --quick/--only)")
    args = ap.parse_args(argv)
    partial = args.quick or bool(args.only)
    # A smoke or partial run must not overwrite the committed full report.
    args.md = args.md or (REPO / "out" / "bench-quick" / "BENCHMARKS.md" if partial else REPO / "BENCHMARKS.md")
    args.json = args.json or (REPO / "out" / "bench-quick" / "results.json" if partial else REPO / "bench" / "results.json")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    plan = Plan.make(args.quick, args.seed)
    ctx = Context(plan)
    names = [n for n in BENCHMARKS if not args.only or n in args.only]
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    log(f"data: {ctx.data} ({'present' if ctx.data.is_dir() else 'absent'}); benchmarks: {', '.join(names)}")
    outcomes = [run_one(n, ctx) for n in names]
    report = {
        "command": " ".join(["python -m bench.run", *(argv if argv is not None else sys.argv[1:])]),
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "git": git_revision(),
        "quick": plan.quick,
        "data_root": str(ctx.data),
        "machine": machine(),
        "versions": versions(),
        "load_start": list(load_start),
        "load_end": list(os.getloadavg()),
        "total_wall_s": time.perf_counter() - t0,
        "peak_rss_mb": peak_rss_mb(),
        "plan": plan,
    }
    write_text(args.md, markdown(report, outcomes))
    write_json(args.json, jsonable({**report, "benchmarks": {o.name: o for o in outcomes}}))
    for path in (args.md, args.json):
        readable(path)
    log(f"wrote {args.md} and {args.json} in {report['total_wall_s']:.0f} s total")
    return 1 if any(o.status == "failed" for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
