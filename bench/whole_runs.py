"""Whole runs (issue 9): ``objectmap run`` as a user runs it, one process per run.

Each run is a fresh ``python -m objectmap run LOG --out DIR`` with the
default configuration (objects on), so its wall time includes reading,
every stage, the final optimisation and writing the outputs, and its peak
resident memory is that process's own (its ``VmHWM`` at exit; the parent's
peak would mix in every other benchmark). ``os.wait4`` gives its CPU time.
The per-stage split comes from the run's own ``run.json`` (the counters
``objectmap run --profile`` prints).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class WholeRun:
    dataset: str
    scans: int
    data_s: float
    wall_s: float  # median over repeats
    cpu_s: float
    peak_rss_mb: float  # the largest over repeats
    repeats: int
    stage_ms_per_scan: dict[str, float]
    counts: dict[str, int]

    @property
    def realtime_factor(self) -> float:
        return self.data_s / self.wall_s if self.wall_s > 0 else float("inf")


# The child reports its own peak (VmHWM, reset by exec) because Linux's
# ru_maxrss of a child starts from the parent's size at fork: the benchmark
# process itself would be counted in every run.
_WRAPPER = (
    "import sys\n"
    "from objectmap.cli import main\n"
    "status = main(sys.argv[2:])\n"
    "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')]\n"
    "open(sys.argv[1], 'w').write(hwm[0].split()[1] if hwm else '')\n"
    "sys.exit(status)\n"
)


def _one(log: Path, out: Path, overrides: Sequence[str], options: Sequence[str] = ()) -> tuple[float, float, float, dict]:
    hwm_file = out.parent / f"{out.name}.vmhwm"
    cmd = [sys.executable, "-c", _WRAPPER, str(hwm_file), "run", str(log), "--out", str(out), "--quiet", *options]
    for o in overrides:
        cmd += ["--set", o]
    # The run's own console output goes next to its folder: `objectmap run`
    # refuses an --out that holds files it did not write.
    stdout, stderr = out.parent / f"{out.name}.stdout.txt", out.parent / f"{out.name}.stderr.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(stdout, "wb") as so, open(stderr, "wb") as se:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=so, stderr=se)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        tail = stderr.read_text(errors="replace")[-500:]
        raise RuntimeError(f"objectmap run {log} exited {proc.returncode}: {tail}")
    info = json.loads((out / "run.json").read_text())
    text = hwm_file.read_text().strip() if hwm_file.is_file() else ""
    peak_mb = int(text) / 1024.0 if text else float("nan")  # VmHWM is in kB
    return wall, usage.ru_utime + usage.ru_stime, peak_mb, info


def whole_run(dataset: str, log: Path, repeats: int = 1, overrides: Sequence[str] = (),
              options: Sequence[str] = ()) -> WholeRun:
    walls, cpus, rss = [], [], []
    info: dict = {}
    with tempfile.TemporaryDirectory(prefix="objectmap-bench-") as tmp:
        for k in range(repeats):
            wall, cpu, peak, info = _one(log, Path(tmp) / f"run{k}", overrides, options)
            walls.append(wall)
            cpus.append(cpu)
            rss.append(peak)
    scans = int(info["counts"]["scans"])
    stages = {k: 1000.0 * v / max(1, scans) for k, v in info.get("stage_seconds", {}).items()}
    counts = {k: v for k, v in info["counts"].items() if isinstance(v, int)}
    return WholeRun(dataset, scans, float(info["seconds"]["data"]), float(np.median(walls)),
                    float(np.median(cpus)), float(max(rss)), repeats, stages, counts)


def unzip_bag(zip_path: Path, into: Path) -> Path:
    """The one ``.bag`` inside ``zip_path``, extracted under ``into``."""
    with zipfile.ZipFile(zip_path) as z:
        names = [n for n in z.namelist() if n.endswith(".bag") and not n.startswith(("/", "..")) and ".." not in n]
        if len(names) != 1:
            raise RuntimeError(f"{zip_path}: expected one .bag inside, found {names}")
        return Path(z.extract(names[0], into))


def md_whole(runs: Sequence[WholeRun]) -> list[str]:
    L = [
        "| dataset | scans | data (s) | wall (s) | real time | CPU/wall | peak RSS (MB) | slam ms/scan | objects ms/scan | keyframes | loop closures | tracks | repeats |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in runs:
        L.append(
            f"| {r.dataset} | {r.scans} | {r.data_s:.0f} | {r.wall_s:.1f} | {r.realtime_factor:.1f}× | "
            f"{r.cpu_s / r.wall_s:.2f} | {r.peak_rss_mb:.0f} | {r.stage_ms_per_scan.get('slam', float('nan')):.1f} | "
            f"{r.stage_ms_per_scan.get('objects', float('nan')):.1f} | {r.counts.get('keyframes', 0)} | "
            f"{r.counts.get('loop_closures', 0)} | {r.counts.get('tracks', r.counts.get('trackers', 0))} | {r.repeats} |"
        )
    L += ["", "Wall time is the whole `objectmap run` process (start-up, reading, every stage, final optimisation, outputs); "
          "peak RSS is that process's own (`VmHWM` at exit)."]
    return L
