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
import gc
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
import zipfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from objectmap import Pipeline, load_config, open_log
from objectmap.eval import (
    Relations,
    absolute_trajectory_error,
    perturb_scans,
    read_relations,
    relation_errors,
)
from objectmap.io import guess_format
from objectmap.io.atomic import write_json, write_text
from objectmap.run import peak_rss_mb
from objectmap.types import Scan

from bench import corrected_logs, live_latency, scaling, whole_runs
from bench.common import REPO, TESTS_DATA, data_root, log, read_scans

BENCHMARKS = ("slam", "corrected", "unseen", "flatness", "objects", "readers", "whole", "categories", "long_run", "movers", "area", "online")

# Published MIT CSAIL relation errors quoted next to ours (translation m, rotation deg; None = not quoted).
PUBLISHED_MIT = (
    ("Cartographer (Hess et al. 2016)", (0.0319, 0.0363), (0.369, 0.365)),
    ("GMapping (as reported by Hess et al. 2016)", (0.049, 0.049), None),
    ("Graph mapping (Kümmerle et al. 2009)", (0.004, 0.009), (0.05, 0.08)),
    ("Raw odometry (published)", (1.68, None), None),
)
CARTOGRAPHER_SPEED = "Cartographer processed MIT CSAIL at 12× real time on a 6-core Xeon (Hess et al. 2016)."

NO_OBJECTS = ("objects.enabled=false",)
NO_LOOPS = ("objects.enabled=false", "slam.loop_closure.enabled=false")


# ============================================================ sizes of a run
@dataclass(frozen=True)
class Plan:
    """How much of each log a run processes (the quick run is a smoke test)."""

    quick: bool
    mit_scans: int | None  # None = the whole log
    corrected_scans: dict[str, int | None]
    flatness_centres: tuple[int, ...]
    flatness_half_width: int
    objects_mit_scans: int
    objects_bag_scans: int | None
    moving_head_repeats: int
    full_moving_bag: bool
    reader_repeats: int
    seed: int

    @classmethod
    def make(cls, quick: bool, seed: int) -> Plan:
        if quick:
            return cls(
                quick=True,
                mit_scans=200,
                corrected_scans={"intel": 120, "aces": 120, "fr079": 120},
                flatness_centres=(50, 150),
                flatness_half_width=25,
                objects_mit_scans=120,
                objects_bag_scans=120,
                moving_head_repeats=1,
                full_moving_bag=False,
                reader_repeats=3,
                seed=seed,
            )
        return cls(
            quick=False,
            mit_scans=None,
            corrected_scans={"intel": None, "aces": None, "fr079": 1500},
            flatness_centres=(100, 1000, 1900),
            flatness_half_width=50,
            objects_mit_scans=600,
            objects_bag_scans=None,
            moving_head_repeats=3,
            full_moving_bag=True,
            reader_repeats=3,
            seed=seed,
        )


# ============================================================ result records
@dataclass(frozen=True)
class Latency:
    """Summary of per-scan times in milliseconds."""

    n: int
    median_ms: float
    p99_ms: float
    max_ms: float
    mean_ms: float

    @classmethod
    def of(cls, seconds: Sequence[float] | np.ndarray) -> Latency:
        ms = np.asarray(seconds, dtype=np.float64) * 1e3
        if ms.size == 0:
            raise ValueError("no per-scan times to summarise")
        return cls(int(ms.size), float(np.median(ms)), float(np.percentile(ms, 99)), float(ms.max()), float(ms.mean()))


@dataclass(frozen=True)
class RelationScore:
    label: str
    count: int
    unmatched: int
    trans_mean_m: float
    trans_std_m: float
    rot_mean_deg: float
    rot_std_deg: float
    trans_max_m: float
    rot_max_deg: float


@dataclass(frozen=True)
class SlamRun:
    """Speed and bookkeeping of one SLAM pass over a log."""

    label: str
    overrides: tuple[str, ...]
    scans: int
    duration_s: float
    wall_s: float
    cpu_s: float
    finish_s: float
    realtime_factor: float
    latency: Latency
    stage_ms_per_scan: dict[str, float]
    keyframes: int
    loop_closures: int
    matches_failed: int
    grid_recompositions: int
    latencies_s: tuple[float, ...] = field(repr=False)


@dataclass(frozen=True)
class SlamMit:
    log: str
    relations_file: str
    scans: int
    capped: bool
    scores: tuple[RelationScore, ...]
    runs: tuple[SlamRun, ...]


@dataclass(frozen=True)
class CorrectedRun:
    """ATE on one GMapping-corrected log driven by synthetic odometry."""

    log: str
    scans: int
    total_scans: int
    seed: int
    odometry_ate_rmse_m: float
    odometry_heading_rmse_deg: float
    slam_ate_rmse_m: float
    slam_ate_max_m: float
    slam_heading_rmse_deg: float
    run: SlamRun
    note: str = ""


@dataclass(frozen=True)
class FlatnessWindow:
    centre: int
    first: int
    last: int
    median_ms_loops_on: float
    median_ms_loops_off: float | None


@dataclass(frozen=True)
class Flatness:
    log: str
    windows: tuple[FlatnessWindow, ...]
    ratio_last_first_loops_on: float
    ratio_last_first_loops_off: float | None


@dataclass(frozen=True)
class ObjectsRun:
    """Per-scan cost of the object stages on one log (median over repeats)."""

    dataset: str
    scans: int
    beams: int
    has_odometry: bool
    repeats: int
    objects: Latency
    parts: dict[str, Latency]
    slam: Latency
    counts: dict[str, int]
    deterministic: bool | None


@dataclass(frozen=True)
class ObjectsResult:
    runs: tuple[ObjectsRun, ...]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class ReaderRun:
    file: str
    format: str
    scans: int
    megabytes: float
    repeats: int
    median_s: float
    scans_per_s: float
    megabytes_per_s: float


@dataclass(frozen=True)
class Outcome:
    """One benchmark's result, or why it did not run."""

    name: str
    status: str  # "ok" | "skipped" | "failed"
    seconds: float
    peak_rss_mb: float
    result: object | None = None
    notes: tuple[str, ...] = ()


# ============================================================ helpers

def relations_within(rel: Relations, first: float, last: float) -> Relations:
    """The relations whose both stamps fall inside the processed stretch of the log."""
    keep = (rel.t1 >= first) & (rel.t1 <= last) & (rel.t2 >= first) & (rel.t2 <= last)
    return Relations(rel.t1[keep], rel.t2[keep], rel.deltas[keep], source=f"{rel.source} [{int(keep.sum())} in window]")


def score(label: str, rel: Relations, stamps: np.ndarray, poses: np.ndarray) -> RelationScore:
    e = relation_errors(rel, stamps, poses)
    return RelationScore(
        label, e.count, e.unmatched, e.trans_mean_m, e.trans_std_m, e.rot_mean_deg, e.rot_std_deg, e.trans_max_m, e.rot_max_deg
    )


@dataclass
class _Drive:
    """What timing one pipeline over a list of scans produced."""

    pipe: Pipeline
    step_s: np.ndarray
    objects_s: np.ndarray | None
    parts_s: dict[str, np.ndarray]
    wall_s: float
    cpu_s: float
    finish_s: float


def drive(scans: Sequence[Scan], overrides: Iterable[str] = ()) -> _Drive:
    """Run a fresh pipeline over ``scans``, timing every step.

    The object stages' per-scan cost is the increase of their counters over
    the step (the pipeline times them around ``ObjectDiscovery.step``), so
    the harness adds nothing to the measured code path but a dict copy."""
    pipe = Pipeline(load_config(overrides=list(overrides)))
    n = len(scans)
    step_s = np.empty(n)
    objects_s = np.empty(n) if pipe.objects is not None else None
    parts: dict[str, list[float]] = {}
    gc.collect()
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    for i, scan in enumerate(scans):
        if pipe.objects is not None:
            before_obj = pipe.stage_seconds["objects"]
            before = dict(pipe.objects.times)
        t0 = time.perf_counter()
        pipe.step(scan)
        step_s[i] = time.perf_counter() - t0
        if pipe.objects is not None:
            objects_s[i] = pipe.stage_seconds["objects"] - before_obj
            for name, total in pipe.objects.times.items():
                parts.setdefault(name, [0.0] * i).append(total - before.get(name, 0.0))
            for seq in parts.values():  # a part that did not run this scan
                if len(seq) < i + 1:
                    seq.append(0.0)
    t0 = time.perf_counter()
    pipe.finish()
    finish_s = time.perf_counter() - t0
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    return _Drive(pipe, step_s, objects_s, {k: np.asarray(v) for k, v in parts.items()}, wall, cpu, finish_s)


def slam_run(label: str, scans: Sequence[Scan], overrides: Sequence[str]) -> tuple[SlamRun, _Drive]:
    d = drive(scans, overrides)
    slam = d.pipe.slam
    n = len(scans)
    duration = float(scans[-1].stamp - scans[0].stamp)
    stages = {k: 1e3 * v / n for k, v in slam.times.as_dict().items()}
    run = SlamRun(
        label=label,
        overrides=tuple(overrides),
        scans=n,
        duration_s=duration,
        wall_s=d.wall_s,
        cpu_s=d.cpu_s,
        finish_s=d.finish_s,
        realtime_factor=duration / d.wall_s if d.wall_s > 0 else math.inf,
        latency=Latency.of(d.step_s),
        stage_ms_per_scan=stages,
        keyframes=slam.counts.keyframes,
        loop_closures=slam.counts.loop_closures,
        matches_failed=slam.counts.matches_failed,
        grid_recompositions=slam.counts.grid_recompositions,
        latencies_s=tuple(float(x) for x in d.step_s),
    )
    log(
        f"  {label}: {n} scans in {d.wall_s:.1f} s ({run.realtime_factor:.2f}× real time, "
        f"p50 {run.latency.median_ms:.1f} ms, {run.keyframes} keyframes, {run.loop_closures} closures)"
    )
    return run, d


# ============================================================ 1. SLAM on MIT CSAIL
class Context:
    """State shared between benchmarks (the MIT CSAIL runs feed flatness too)."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.data = data_root()
        self._mit: dict[str, tuple[SlamRun, _Drive]] = {}
        self._mit_scans: tuple[list[Scan], int] | None = None

    def carmen(self, name: str) -> Path | None:
        p = self.data / "carmen" / name
        return p if p.is_file() else None

    def mit_scans(self) -> tuple[list[Scan], int]:
        if self._mit_scans is None:
            path = self.carmen("mit-csail.clf")
            assert path is not None
            self._mit_scans = read_scans(path, self.plan.mit_scans)
        return self._mit_scans

    def mit_run(self, loops: bool) -> tuple[SlamRun, _Drive]:
        key = "loops" if loops else "no_loops"
        if key not in self._mit:
            scans, _ = self.mit_scans()
            label = "objectmap, loop closure on" if loops else "objectmap, loop closure off"
            self._mit[key] = slam_run(label, scans, NO_OBJECTS if loops else NO_LOOPS)
        return self._mit[key]


class Skip(Exception):
    """A benchmark's data is absent; the message says which."""


def bench_slam(ctx: Context) -> SlamMit:
    clf, rel_path = ctx.carmen("mit-csail.clf"), ctx.carmen("mit-csail.relations")
    if clf is None or rel_path is None:
        raise Skip(f"MIT CSAIL log or relations not found under {ctx.data / 'carmen'}")
    scans, total = ctx.mit_scans()
    rel = relations_within(read_relations(rel_path), scans[0].stamp, scans[-1].stamp)
    stamps = np.array([s.stamp for s in scans])
    odom = np.array([s.sensor_odometry().as_array() for s in scans])
    scores = [score("raw odometry", rel, stamps, odom)]
    runs = []
    for loops in (False, True):
        run, d = ctx.mit_run(loops)
        st, poses = d.pipe.slam.poses()
        scores.append(score(run.label, rel, st, poses))
        runs.append(run)
    for s in scores:
        log(f"  {s.label}: {s.trans_mean_m:.4f} ± {s.trans_std_m:.4f} m, {s.rot_mean_deg:.3f} ± {s.rot_std_deg:.3f}°")
    return SlamMit(clf.name, rel_path.name, len(scans), len(scans) < total, tuple(scores), tuple(runs))


# ============================================================ 1b. corrected logs
CORRECTED = (
    # key, file, reader options, why the options
    ("intel", "intel-corrected.log.gz", {"skip_bad_lines": True}, "4 backwards stamps skipped"),
    ("aces", "aces-corrected.log.gz", {"max_range": 50.0}, "max_range 50 m"),
    ("fr079", "freiburg-079-corrected.log.gz", {}, ""),
)


def bench_corrected(ctx: Context) -> tuple[CorrectedRun, ...]:
    results = []
    missing = []
    for i, (key, name, options, why) in enumerate(CORRECTED):
        path = ctx.carmen(name)
        if path is None:
            missing.append(name)
            continue
        cap = ctx.plan.corrected_scans[key]
        raw, total = read_scans(path, cap, **options)
        if any(s.logged_pose is None for s in raw):
            raise ValueError(f"{name}: a scan has no logged (corrected) pose to score against")
        seed = ctx.plan.seed + i
        scans, truth, odom = perturb_scans(raw, seed=seed)
        stamps = np.array([s.stamp for s in scans])
        run, d = slam_run(f"{key}", scans, NO_OBJECTS)
        st, est = d.pipe.slam.poses()
        ate_odom = absolute_trajectory_error(stamps, truth, stamps, odom)
        ate_slam = absolute_trajectory_error(stamps, truth, st, est)
        notes = [why] if why else []
        if len(scans) < total:
            notes.append(f"first {len(scans)} of {total} scans")
        log(f"  {key}: ATE odometry {ate_odom.rmse_m:.3f} m → objectmap {ate_slam.rmse_m:.3f} m")
        results.append(
            CorrectedRun(
                name, len(scans), total, seed, ate_odom.rmse_m, ate_odom.rot_rmse_deg,
                ate_slam.rmse_m, ate_slam.max_m, ate_slam.rot_rmse_deg, run, "; ".join(notes),
            )
        )
    if not results:
        raise Skip(f"no corrected logs under {ctx.data / 'carmen'}")
    return tuple(results)


# ============================================================ 2. flatness
def bench_flatness(ctx: Context) -> Flatness:
    if ctx.carmen("mit-csail.clf") is None:
        raise Skip(f"mit-csail.clf not found under {ctx.data / 'carmen'}")
    on, _ = ctx.mit_run(True)
    off, _ = ctx.mit_run(False)
    lat_on, lat_off = np.asarray(on.latencies_s), np.asarray(off.latencies_s)
    h = ctx.plan.flatness_half_width
    windows = []
    for c in ctx.plan.flatness_centres:
        lo, hi = max(0, c - h), min(len(lat_on), c + h)
        if hi - lo < h:
            continue  # the log is too short for this window
        windows.append(
            FlatnessWindow(c, lo, hi - 1, 1e3 * float(np.median(lat_on[lo:hi])), 1e3 * float(np.median(lat_off[lo:hi])))
        )
    if len(windows) < 2:
        raise ValueError(f"log too short for flatness windows around {ctx.plan.flatness_centres}")
    first, last = windows[0], windows[-1]
    return Flatness(
        "mit-csail.clf",
        tuple(windows),
        last.median_ms_loops_on / first.median_ms_loops_on,
        last.median_ms_loops_off / first.median_ms_loops_off,
    )


# ============================================================ 3. object stages
def objects_run(dataset: str, scans: Sequence[Scan], repeats: int) -> ObjectsRun:
    """Median over repeats of each per-scan statistic of the object stages."""
    objs, slams, parts, counts = [], [], {}, []
    for _ in range(repeats):
        d = drive(scans)
        assert d.objects_s is not None
        objs.append(Latency.of(d.objects_s))
        slams.append(Latency.of(d.step_s - d.objects_s))
        for name, sec in d.parts_s.items():
            parts.setdefault(name, []).append(Latency.of(sec))
        counts.append(d.pipe.objects.counts())
    med = median_latency
    result = ObjectsRun(
        dataset=dataset,
        scans=len(scans),
        beams=scans[0].num_beams,
        has_odometry=scans[0].odometry is not None,
        repeats=repeats,
        objects=med(objs),
        parts={k: med(v) for k, v in parts.items()},
        slam=med(slams),
        counts=counts[0],
        deterministic=all(c == counts[0] for c in counts) if repeats > 1 else None,
    )
    log(f"  {dataset}: objects p50 {result.objects.median_ms:.2f} ms, p99 {result.objects.p99_ms:.2f} ms per scan")
    return result


def median_latency(runs: Sequence[Latency]) -> Latency:
    def pick(attr: str) -> float:
        return float(np.median([getattr(r, attr) for r in runs]))

    return Latency(runs[0].n, pick("median_ms"), pick("p99_ms"), pick("max_ms"), pick("mean_ms"))


def bench_objects(ctx: Context) -> ObjectsResult:
    plan = ctx.plan
    results, notes = [], []
    clf = ctx.carmen("mit-csail.clf")
    if clf is not None:
        scans, _ = read_scans(clf, plan.objects_mit_scans)
        results.append(objects_run(f"mit-csail.clf, first {len(scans)} scans", scans, 1))
    else:
        notes.append("mit-csail.clf absent: MIT CSAIL object-stage figures skipped")
    head = TESTS_DATA / "general_tracking_moving_head.bag"
    scans, _ = read_scans(head)
    results.append(objects_run(f"{head.name} (vendored, {len(scans)} scans)", scans, plan.moving_head_repeats))
    archive = ctx.data / "rosbag" / "general_tracking_moving_1.bag.zip"
    if not plan.full_moving_bag:
        notes.append("quick run: the full general_tracking_moving_1.bag is not run")
    elif archive.is_file():
        with tempfile.TemporaryDirectory(prefix="objectmap-bench-") as tmp:
            with zipfile.ZipFile(archive) as zf:
                member = next(n for n in zf.namelist() if n.endswith(".bag"))
                bag = Path(zf.extract(member, tmp))
            scans, _ = read_scans(bag, plan.objects_bag_scans)
        results.append(objects_run(f"general_tracking_moving_1.bag ({len(scans)} scans)", scans, 1))
    else:
        notes.append(f"{archive} absent: full moving bag skipped")
    stationary = ctx.data / "rosbag" / "leg_tracker_demo_stationary.bag"
    if stationary.is_file():
        scans, total = read_scans(stationary, plan.objects_bag_scans)
        what = f"first {len(scans)} of {total}" if len(scans) < total else f"{len(scans)}"
        results.append(objects_run(f"leg_tracker_demo_stationary.bag ({what} scans, no odometry)", scans, 1))
    else:
        head = TESTS_DATA / "leg_tracker_stationary_head.bag"
        scans, _ = read_scans(head)
        notes.append(f"{stationary.name} absent: its vendored head {head.name} is used instead")
        results.append(objects_run(f"{head.name} (vendored, {len(scans)} scans, no odometry)", scans, 3))
    return ObjectsResult(tuple(results), tuple(notes))


# ============================================================ 4. readers
def reader_run(path: Path, repeats: int, **options) -> ReaderRun:
    size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size
    fmt = guess_format(path)
    times, n = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        with open_log(path, **options) as reader:
            n = sum(1 for _ in reader)
            if fmt == "rosbag":
                fmt = f"rosbag ({reader.format})"  # ROS 1, or ROS 2 sqlite3 / mcap
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    mb = size / 1e6
    return ReaderRun(path.name, str(fmt), n, mb, repeats, med, n / med, mb / med)


def bench_readers(ctx: Context) -> tuple[ReaderRun, ...]:
    r = ctx.plan.reader_repeats
    items: list[tuple[Path, dict]] = [
        (TESTS_DATA / "mit-csail-head.clf.gz", {}),
        (TESTS_DATA / "intel-head.log", {"skip_bad_lines": True}),
        (TESTS_DATA / "general_tracking_moving_head.bag", {}),
        (TESTS_DATA / "general_tracking_moving_head_ros2", {}),
        (TESTS_DATA / "general_tracking_moving_head_mcap", {}),
    ]
    for rel, opts in (
        ("carmen/mit-csail.clf", {}),
        ("carmen/freiburg-079-corrected.log.gz", {}),
        ("rosbag/leg_tracker_demo_stationary.bag", {}),
    ):
        p = ctx.data / rel
        if p.is_file():
            items.append((p, opts))
    out = []
    for path, opts in items:
        run = reader_run(path, r, **opts)
        log(f"  {run.file}: {run.scans_per_s:.0f} scans/s")
        out.append(run)
    archive = ctx.data / "rosbag" / "general_tracking_moving_1.bag.zip"
    if archive.is_file() and not ctx.plan.quick:
        with tempfile.TemporaryDirectory(prefix="objectmap-bench-") as tmp:
            with zipfile.ZipFile(archive) as zf:
                member = next(n for n in zf.namelist() if n.endswith(".bag"))
                bag = Path(zf.extract(member, tmp))
            out.append(reader_run(bag, r))
            log(f"  {bag.name}: {out[-1].scans_per_s:.0f} scans/s")
    return tuple(out)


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


def _pm(mean: float, std: float | None, digits: int) -> str:
    return f"{mean:.{digits}f}" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _slam_speed_rows(runs: Iterable[SlamRun]) -> list[str]:
    rows = [
        "| run | scans | data (s) | wall (s) | CPU/wall | CPU ms/scan | real time | p50 (ms) | p99 (ms) | max (ms) | keyframes | loop closures | failed matches |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in runs:
        rows.append(
            f"| {r.label} | {r.scans} | {r.duration_s:.0f} | {r.wall_s:.1f} | {r.cpu_s / r.wall_s:.2f} | {1e3 * r.cpu_s / r.scans:.1f} | "
            f"{r.realtime_factor:.2f}× | {r.latency.median_ms:.1f} | {r.latency.p99_ms:.1f} | {r.latency.max_ms:.1f} | "
            f"{r.keyframes} | {r.loop_closures} | {r.matches_failed} |"
        )
    return rows


def _stage_rows(runs: Iterable[SlamRun]) -> list[str]:
    runs = list(runs)
    stages = list(runs[0].stage_ms_per_scan)
    rows = [
        "| run | " + " | ".join(stages) + " | sum |",
        "| --- |" + " ---: |" * (len(stages) + 1),
    ]
    for r in runs:
        vals = [r.stage_ms_per_scan[s] for s in stages]
        rows.append(f"| {r.label} | " + " | ".join(f"{v:.2f}" for v in vals) + f" | {sum(vals):.2f} |")
    return rows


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


def _header(o: Outcome, title: str) -> list[str]:
    L = [f"## {title}", ""]
    if o.status != "ok":
        L.append(f"**{o.status}**: " + "; ".join(o.notes))
        return L
    L.append(f"_{o.seconds:.0f} s, peak RSS so far {o.peak_rss_mb:.0f} MB._")
    L.append("")
    return L


def md_slam(o: Outcome) -> list[str]:
    L = _header(o, "1. SLAM on MIT CSAIL: relation error and speed")
    if o.status != "ok":
        return L
    r: SlamMit = o.result
    s0 = r.scores[0]
    L += [
        (f"`{r.log}` ({r.scans} scans{', **cut short**' if r.capped else ', the whole log'}) against `{r.relations_file}` "
        f"(Kümmerle et al. 2009; {s0.count} relations used, {s0.unmatched} unmatched). Default configuration, objects disabled."),
        "",
        "| trajectory | translation (m), mean ± std | rotation (°), mean ± std | max (m / °) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for s in r.scores:
        L.append(
            f"| {s.label} | {_pm(s.trans_mean_m, s.trans_std_m, 4)} | {_pm(s.rot_mean_deg, s.rot_std_deg, 3)} | "
            f"{s.trans_max_m:.3f} / {s.rot_max_deg:.2f} |"
        )
    for label, t, rot in PUBLISHED_MIT:
        L.append(f"| *{label}* | {_pm(t[0], t[1], 4)} | {'—' if rot is None else _pm(rot[0], rot[1], 3)} | |")
    L += ["", "Speed (scans held in memory; wall time includes the final batch optimisation):", ""]
    L += _slam_speed_rows(r.runs)
    L += ["", CARTOGRAPHER_SPEED, "", "Per-stage cost, ms per scan (from `slam.times`):", ""]
    L += _stage_rows(r.runs)
    return L


def md_corrected(o: Outcome) -> list[str]:
    L = _header(o, "1b. SLAM from synthetic odometry on corrected logs: ATE")
    if o.status != "ok":
        return L
    runs: tuple[CorrectedRun, ...] = o.result
    L += [
        ("The GMapping-corrected poses are the reference; the odometry fed to SLAM is those poses perturbed by "
        "`perturb_odometry` (defaults: 5 % translation noise per metre, 0.05 rad/rad and 0.5°/m heading noise, "
        "1 % scale bias, 0.2°/m yaw bias; seed shown). ATE is the position RMSE after one SE(2) alignment."),
        "",
        "| log | scans | seed | odometry ATE (m) | objectmap ATE (m) | objectmap max (m) | heading RMSE odom → ours (°) | note |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for c in runs:
        L.append(
            f"| {c.log} | {c.scans} | {c.seed} | {c.odometry_ate_rmse_m:.3f} | {c.slam_ate_rmse_m:.3f} | {c.slam_ate_max_m:.3f} | "
            f"{c.odometry_heading_rmse_deg:.2f} → {c.slam_heading_rmse_deg:.2f} | {c.note} |"
        )
    L += ["", "Speed:", ""]
    L += _slam_speed_rows(c.run for c in runs)
    L += ["", "Per-stage cost, ms per scan:", ""]
    L += _stage_rows(c.run for c in runs)
    return L


def md_flatness(o: Outcome) -> list[str]:
    L = _header(o, "2. Flatness: per-scan cost along the log")
    if o.status != "ok":
        return L
    f: Flatness = o.result
    L += [
        (f"Median `Pipeline.step` time in windows of `{f.log}` (the runs of section 1). Keyframe scans, loop-closure "
        "searches and grid re-compositions are in these numbers; a cost that grew with the map would show here."),
        "",
        "| window (scans) | median ms/scan, loop closure on | loop closure off |",
        "| --- | ---: | ---: |",
    ]
    for w in f.windows:
        L.append(f"| {w.first}–{w.last} (around {w.centre}) | {w.median_ms_loops_on:.1f} | {w.median_ms_loops_off:.1f} |")
    L.append(f"| **ratio last / first** | **{f.ratio_last_first_loops_on:.2f}** | **{f.ratio_last_first_loops_off:.2f}** |")
    return L


def md_objects(o: Outcome) -> list[str]:
    L = _header(o, "3. Object stages: ms per scan")
    if o.status != "ok":
        return L
    runs, notes = o.result.runs, o.result.notes
    parts = sorted({p for r in runs for p in r.parts}, key=["individuation", "tracking", "shape", "categorization", "scene"].index)
    L += [
        ("`ObjectDiscovery.step` per scan, median / p99 (median over the repeats of each statistic), SLAM for scale. "
        "Default configuration."),
        "",
        "| dataset | beams | repeats | objects p50 / p99 | " + " | ".join(parts) + " | SLAM p50 / p99 | snapshots | trackers |",
        "| --- | ---: | ---: | ---: |" + " ---: |" * len(parts) + " ---: | ---: | ---: |",
    ]
    for r in runs:
        cells = [f"{r.parts[p].median_ms:.2f} / {r.parts[p].p99_ms:.2f}" if p in r.parts else "—" for p in parts]
        det = "" if r.deterministic is None else (" (identical)" if r.deterministic else " (**differ**)")
        L.append(
            f"| {r.dataset} | {r.beams} | {r.repeats}{det} | {r.objects.median_ms:.2f} / {r.objects.p99_ms:.2f} | "
            + " | ".join(cells)
            + f" | {r.slam.median_ms:.1f} / {r.slam.p99_ms:.1f} | {r.counts.get('snapshots', 0)} | {r.counts.get('trackers', 0)} |"
        )
    if notes:
        L += [""] + [f"- {n}" for n in notes]
    return L


def md_readers(o: Outcome) -> list[str]:
    L = _header(o, "4. Reader throughput")
    if o.status != "ok":
        return L
    L += [
        "A full streaming pass (`open_log`, every scan built), median over the repeats.",
        "",
        "| file | reader | scans | MB on disk | median pass (s) | scans/s | MB/s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in o.result:
        L.append(
            f"| {r.file} | {r.format} | {r.scans} | {r.megabytes:.2f} | {r.median_s:.3f} | {r.scans_per_s:.0f} | {r.megabytes_per_s:.1f} |"
        )
    return L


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
    L = _header(o, "5. Whole runs: wall time, real-time factor and peak memory")
    return L + whole_runs.md_whole(o.result) if o.status == "ok" else L


# ============================================================ 6. categories
def bench_categories(ctx: Context) -> scaling.CategoryScaling:
    sizes = (10, 100) if ctx.plan.quick else (10, 100, 1000)
    return scaling.bench_categories(sizes=sizes, queries=10 if ctx.plan.quick else 30, seed=ctx.plan.seed)


def md_categories(o: Outcome) -> list[str]:
    L = _header(o, "6. Scaling with the number of learned categories")
    return L + scaling.md_categories(o.result) if o.status == "ok" else L


# ============================================================ 7-9. simulated scaling
def bench_long_run(ctx: Context) -> scaling.LongRun:
    if ctx.plan.quick:
        return scaling.bench_long_run(scans=1000, centres=(100, 950), seed=ctx.plan.seed)
    return scaling.bench_long_run(scans=10_000, centres=(100, 1000, 9950), seed=ctx.plan.seed)


def md_long_run(o: Outcome) -> list[str]:
    L = _header(o, "7. Flatness over a long simulated run")
    return L + scaling.md_long_run(o.result) if o.status == "ok" else L


def bench_movers(ctx: Context):
    if ctx.plan.quick:
        return scaling.bench_movers(counts=(1, 10), seed=ctx.plan.seed, duration_s=12.0)
    return scaling.bench_movers(counts=(1, 10, 100), seed=ctx.plan.seed)


def md_movers(o: Outcome) -> list[str]:
    L = _header(o, "8. Scaling with the number of moving objects")
    return L + scaling.md_movers(o.result) if o.status == "ok" else L


def bench_area(ctx: Context):
    return scaling.bench_area(sides=(10.0, 30.0) if ctx.plan.quick else (10.0, 30.0, 90.0), seed=ctx.plan.seed)


def md_area(o: Outcome) -> list[str]:
    L = _header(o, "9. Scaling with the map area")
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
    L = _header(o, "10. Online: end-to-end latency per scan against the scan period")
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


# ============================================================ 1c. unseen buildings
UNSEEN_SEEDS = (1, 2, 3, 4, 5)  # the issue asks for the spread over at least five seeds per log
UNSEEN_MAX_SCANS = 2100  # freiburg-079 has 4791; every other log runs whole


def bench_unseen(ctx: Context) -> list[dict]:
    """Every corrected log under strong drift, several seeds (bench/corrected_logs.py)."""

    logs = sorted((ctx.data / "carmen").glob("*-corrected.log.gz"))
    if not logs:
        raise Skip(f"no corrected logs under {ctx.data / 'carmen'}")
    if ctx.plan.quick:
        return corrected_logs.run_all(logs[:3], (1,), "strong", (), 120, jobs=2)
    return corrected_logs.run_all(logs, UNSEEN_SEEDS, "strong", (), UNSEEN_MAX_SCANS, jobs=2)


def md_unseen(o: Outcome) -> list[str]:

    L = _header(o, "1c. SLAM on unseen buildings: strong odometry drift, several seeds")
    if o.status != "ok":
        return L
    seeds = sorted({r["seed"] for r in o.result})
    limit = max(r["scans"] for r in o.result)
    return L + corrected_logs.markdown(o.result, "strong", seeds, limit).rstrip("\n").split("\n")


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
