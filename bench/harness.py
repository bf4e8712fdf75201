"""What every benchmark of ``make bench`` is given and returns: the plan of a
run (how much of each log), the shared context, the timed drive of a
pipeline, a benchmark's outcome, and the heading of its report section."""

from __future__ import annotations

import gc
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.common import data_root, read_scans
from objectmap import Pipeline, load_config
from objectmap.types import Scan

__all__ = ["Context", "Drive", "Latency", "Outcome", "Plan", "Skip", "drive", "header"]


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
class Outcome:
    """One benchmark's result, or why it did not run."""

    name: str
    status: str  # "ok" | "skipped" | "failed"
    seconds: float
    peak_rss_mb: float
    result: object | None = None
    notes: tuple[str, ...] = ()


class Skip(Exception):
    """A benchmark's data is absent; the message says which."""


class Context:
    """What every benchmark is given: the plan, the data folder, the MIT CSAIL
    scans read once, and a cache (the MIT CSAIL runs feed flatness too)."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.data = data_root()
        self.cache: dict[str, object] = {}  # results one benchmark computes and another reuses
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



@dataclass
class Drive:
    """What timing one pipeline over a list of scans produced."""

    pipe: Pipeline
    step_s: np.ndarray
    objects_s: np.ndarray | None
    parts_s: dict[str, np.ndarray]
    wall_s: float
    cpu_s: float
    finish_s: float


def drive(scans: Sequence[Scan], overrides: Iterable[str] = ()) -> Drive:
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
    return Drive(pipe, step_s, objects_s, {k: np.asarray(v) for k, v in parts.items()}, wall, cpu, finish_s)


def header(o: Outcome, title: str) -> list[str]:
    L = [f"## {title}", ""]
    if o.status != "ok":
        L.append(f"**{o.status}**: " + "; ".join(o.notes))
        return L
    L.append(f"_{o.seconds:.0f} s, peak RSS so far {o.peak_rss_mb:.0f} MB._")
    L.append("")
    return L
