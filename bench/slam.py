"""``make bench`` sections 1, 1b, 1c and 2: SLAM on MIT CSAIL against the
relations of Kümmerle et al. 2009, SLAM from synthetic odometry on the corrected
logs, the unseen buildings under strong drift, and the per-scan cost along a log."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from bench import corrected_logs
from bench.common import log, read_scans
from bench.harness import Context, Drive, Latency, Outcome, Skip, drive, header
from objectmap.eval import Relations, absolute_trajectory_error, perturb_scans, read_relations, relation_errors
from objectmap.types import Scan


PUBLISHED_MIT = (
    ("Cartographer (Hess et al. 2016)", (0.0319, 0.0363), (0.369, 0.365)),
    ("GMapping (as reported by Hess et al. 2016)", (0.049, 0.049), None),
    ("Graph mapping (Kümmerle et al. 2009)", (0.004, 0.009), (0.05, 0.08)),
    ("Raw odometry (published)", (1.68, None), None),
)


CARTOGRAPHER_SPEED = "Cartographer processed MIT CSAIL at 12× real time on a 6-core Xeon (Hess et al. 2016)."


NO_OBJECTS = ("objects.enabled=false",)


NO_LOOPS = ("objects.enabled=false", "slam.loop_closure.enabled=false")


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


def relations_within(rel: Relations, first: float, last: float) -> Relations:
    """The relations whose both stamps fall inside the processed stretch of the log."""
    keep = (rel.t1 >= first) & (rel.t1 <= last) & (rel.t2 >= first) & (rel.t2 <= last)
    return Relations(rel.t1[keep], rel.t2[keep], rel.deltas[keep], source=f"{rel.source} [{int(keep.sum())} in window]")


def score(label: str, rel: Relations, stamps: np.ndarray, poses: np.ndarray) -> RelationScore:
    e = relation_errors(rel, stamps, poses)
    return RelationScore(
        label, e.count, e.unmatched, e.trans_mean_m, e.trans_std_m, e.rot_mean_deg, e.rot_std_deg, e.trans_max_m, e.rot_max_deg
    )


def slam_run(label: str, scans: Sequence[Scan], overrides: Sequence[str]) -> tuple[SlamRun, Drive]:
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


def mit_run(ctx: Context, loops: bool) -> tuple[SlamRun, Drive]:
    """The MIT CSAIL SLAM run with or without loop closure, run once per context."""
    key = "mit loops" if loops else "mit no loops"
    if key not in ctx.cache:
        scans, _ = ctx.mit_scans()
        label = "objectmap, loop closure on" if loops else "objectmap, loop closure off"
        ctx.cache[key] = slam_run(label, scans, NO_OBJECTS if loops else NO_LOOPS)
    return ctx.cache[key]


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
        run, d = mit_run(ctx, loops)
        st, poses = d.pipe.slam.poses()
        scores.append(score(run.label, rel, st, poses))
        runs.append(run)
    for s in scores:
        log(f"  {s.label}: {s.trans_mean_m:.4f} ± {s.trans_std_m:.4f} m, {s.rot_mean_deg:.3f} ± {s.rot_std_deg:.3f}°")
    return SlamMit(clf.name, rel_path.name, len(scans), len(scans) < total, tuple(scores), tuple(runs))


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


def bench_flatness(ctx: Context) -> Flatness:
    if ctx.carmen("mit-csail.clf") is None:
        raise Skip(f"mit-csail.clf not found under {ctx.data / 'carmen'}")
    on, _ = mit_run(ctx, True)
    off, _ = mit_run(ctx, False)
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


def md_slam(o: Outcome) -> list[str]:
    L = header(o, "1. SLAM on MIT CSAIL: relation error and speed")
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
    L = header(o, "1b. SLAM from synthetic odometry on corrected logs: ATE")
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
    L = header(o, "2. Flatness: per-scan cost along the log")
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


def md_unseen(o: Outcome) -> list[str]:
    L = header(o, "1c. SLAM on unseen buildings: strong odometry drift, several seeds")
    if o.status != "ok":
        return L
    seeds = sorted({r["seed"] for r in o.result})
    limit = max(r["scans"] for r in o.result)
    return L + corrected_logs.markdown(o.result, "strong", seeds, limit).rstrip("\n").split("\n")
