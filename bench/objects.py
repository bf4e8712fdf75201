"""``make bench`` sections 3 and 4: the object stages' cost per scan, and the
readers' throughput."""

from __future__ import annotations

import tempfile
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.common import TESTS_DATA, log, read_scans
from bench.harness import Context, Latency, Outcome, drive, header
from objectmap import open_log
from objectmap.io import guess_format
from objectmap.types import Scan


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


def md_objects(o: Outcome) -> list[str]:
    L = header(o, "3. Object stages: ms per scan")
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
    L = header(o, "4. Reader throughput")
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
