#!/usr/bin/env python3
"""End-to-end latency of ``objectmap live``, per scan, through the emulator and a pty.

What is measured: for every processed scan, the time from the moment the
driver's read returned the telegram's last byte (``Reading.host_monotonic``)
to the moment ``Pipeline.step`` has returned the updated pose and tracks and
the tracks line is written — reader thread, queue, SLAM and the object
stages included. The budget is one scan period: a pipeline that needs more
falls behind, and ``live`` then skips stale scans (reported here too).

The sensor is an ``objectmap emulate`` *subprocess* (as a real laser is
another device, its work does not share this process's interpreter),
sending scans of the log at a fixed rate (``--hz``). The session runs
in-process with the default live configuration (stale scans skipped after
1 s). Rates: 12 Hz (the paper's SICK) and 40 Hz (a Hokuyo UTM-30LX; a SICK
LMS2xx streams 75 Hz only over RS-422 at 500 kBd, and at most ~5 Hz of 361
values at 38.4 kBd). The pty has no baud-rate limit, so transmission time is
not in these figures — it is not in the definition either (from the *last*
byte).

The default log is the MIT CSAIL excerpt (recorded at 4.7 Hz), so at 40 Hz
each scan moves as far as at 4.7 Hz: matching is harder than for a true
40 Hz stream. Each row also gives the pipeline step alone (latency minus
step is what the reader thread and the queue add) and the jitter of the
host receive stamps around the send period.

A true 40 Hz stream from a 1081-beam laser is the simulated ``lab_utm30``
scenario (the lab seen by a Hokuyo UTM-30LX-class scanner, 4161 scans over
104 s; ``--scenario`` simulates it first and replays it at its own rate, the
whole log by default). The SICK emulator cannot send 1081 beams, so it is
Hokuyo only.

Usage::

    .venv/bin/python -m bench.live_latency                       # both sensors, 12 and 40 Hz
    .venv/bin/python -m bench.live_latency --scans 120 --json out/bench/live_latency.json
    .venv/bin/python -m bench.live_latency --scenario lab_utm30 --sensors hokuyo --rates 40
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import REPO
from objectmap.config import load_config
from objectmap.io.atomic import write_json
from objectmap.io.carmen import write_carmen
from objectmap.io.sensors import make_driver
from objectmap.io.sensors.emulate import load_scans
from objectmap.live import LiveSession
from objectmap.pipeline import Pipeline

DEFAULT_LOG = REPO / "tests" / "data" / "mit-csail-head.clf.gz"


class TimedPipeline(Pipeline):
    """The pipeline, with each step's own duration kept: latency minus step
    time is what the reader thread and the queue add."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.step_seconds: list[float] = []

    def step(self, scan):
        t = time.perf_counter()
        result = super().step(scan)
        self.step_seconds.append(time.perf_counter() - t)
        return result


def measure(sensor: str, hz: float, log: Path, scans: int, workdir: Path, overrides=()) -> dict:
    link = workdir / f"{sensor}-{hz:g}"
    emulate = subprocess.Popen(
        [sys.executable, "-m", "objectmap", "emulate", "--sensor", sensor, str(log), "--hz", str(hz), "--link", str(link)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        if emulate.stdout.readline().strip() != str(link):
            raise RuntimeError("objectmap emulate did not print its device path")
        cfg = load_config(overrides=list(overrides))
        driver = make_driver(sensor, str(link), min_range=cfg.sensor.min_range_m)
        pipe = TimedPipeline(cfg)
        session = LiveSession(driver, pipe, workdir / f"out-{sensor}-{hz:g}", max_scans=scans,
                              log=lambda text: None)
        t0 = time.monotonic()
        summary = session.run()
        wall = time.monotonic() - t0
    finally:
        emulate.send_signal(signal.SIGTERM)
        try:
            emulate.wait(timeout=20)
        except subprocess.TimeoutExpired:
            emulate.kill()
            emulate.wait(timeout=10)
        emulate.stdout.close()
    s = summary.stats
    from objectmap.io import open_log

    with open_log(workdir / f"out-{sensor}-{hz:g}" / "recording.clf") as rec:
        stamps = np.array([scan.stamp for scan in rec])
    # Host receive stamps carry the emulator's send jitter and the reader
    # thread's wake-up delay (it competes with the pipeline for the GIL).
    jitter = np.abs(np.diff(stamps) - 1.0 / hz) * 1000.0
    lat = np.asarray(s.latencies_s) * 1000.0
    step = np.asarray(pipe.step_seconds) * 1000.0
    budget = 1000.0 / hz
    return {
        "sensor": sensor,
        "rate_hz": hz,
        "budget_ms": round(budget, 2),
        "scans": s.recorded,
        "processed": s.processed,
        "skipped": s.skipped_stale + s.skipped_overflow,
        "p50_ms": round(float(np.percentile(lat, 50)), 2) if len(lat) else None,
        "p99_ms": round(float(np.percentile(lat, 99)), 2) if len(lat) else None,
        "max_ms": round(float(lat.max()), 2) if len(lat) else None,
        "within_budget": round(float(np.mean(lat <= budget)), 4) if len(lat) else None,
        "step_p50_ms": round(float(np.percentile(step, 50)), 2) if len(step) else None,
        "step_p99_ms": round(float(np.percentile(step, 99)), 2) if len(step) else None,
        "step_max_ms": round(float(step.max()), 2) if len(step) else None,
        "stamp_jitter_p50_ms": round(float(np.percentile(jitter, 50)), 2) if len(jitter) else None,
        "stamp_jitter_p99_ms": round(float(np.percentile(jitter, 99)), 2) if len(jitter) else None,
        "stamp_jitter_max_ms": round(float(jitter.max()), 2) if len(jitter) else None,
        "max_lag_s": round(s.max_lag_s, 3),
        "wall_s": round(wall, 2),
        "link": {k: v for k, v in driver.stats.to_dict().items() if k in ("telegrams_ok", "telegrams_bad", "stalls")},
    }


def markdown(results: list[dict]) -> str:
    rows = [
        ("| sensor | rate | budget | scans | processed | skipped | p50 | p99 | max | within budget | step p50 / p99 "
         "| stamp jitter p99 |"),
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in results:
        if "error" in r:
            rows.append(f"| {r['sensor']} | {r['rate_hz']:g} Hz | failed: {r['error']} |" + " |" * 9)
            continue

        def ms(v):
            return "–" if v is None else f"{v:.1f} ms"

        within = "–" if r["within_budget"] is None else f"{100 * r['within_budget']:.0f} %"
        rows.append(
            f"| {r['sensor']} | {r['rate_hz']:g} Hz | {r['budget_ms']:.1f} ms | {r['scans']} | {r['processed']} | "
            f"{r['skipped']} | {ms(r['p50_ms'])} | {ms(r['p99_ms'])} | {ms(r['max_ms'])} | {within} | "
            f"{ms(r['step_p50_ms'])} / {ms(r['step_p99_ms'])} | {ms(r['stamp_jitter_p99_ms'])} |"
        )
    return "\n".join(rows) + "\n"


def scenario_log(name: str, workdir: Path) -> Path:
    """Simulate a built-in scenario (or a scenario file) into ``workdir``; its log."""
    from objectmap.sim.simulate import simulate

    simulate(name, workdir / "sim")
    return workdir / "sim" / "log.clf"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", type=Path, default=DEFAULT_LOG, help="log to replay (default: the MIT CSAIL head excerpt)")
    ap.add_argument("--scenario", help="simulate this scenario (e.g. lab_utm30) and replay its log instead of --log")
    ap.add_argument("--scans", type=int, help="scans per measurement (default 240; with --scenario its whole log)")
    ap.add_argument("--rates", default="12,40", help="scan rates in Hz (default 12,40)")
    ap.add_argument("--sensors", default="sick,hokuyo", help="emulated sensors (default sick,hokuyo)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="configuration override, as for `objectmap run` (default: the built-in configuration)")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    rates = [float(x) for x in args.rates.split(",")]
    sensors = [x.strip() for x in args.sensors.split(",")]
    results = []
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="objectmap-live-bench-") as tmp:
        work = Path(tmp)
        log = work / "log.clf"
        source = scenario_log(args.scenario, work) if args.scenario else args.log
        scans = load_scans(source)
        n = args.scans or (len(scans) - 5 if args.scenario else 240)
        write_carmen(log, scans[: n + 5])  # the emulator reads this whole
        for sensor in sensors:
            for hz in rates:
                try:
                    results.append(measure(sensor, hz, log, n, work, args.set))
                except Exception as exc:  # noqa: BLE001 - one failed measurement is reported, the others still run
                    results.append({"sensor": sensor, "rate_hz": hz, "error": f"{type(exc).__name__}: {exc}"})
                    print(f"{sensor} at {hz:g} Hz failed: {exc}", file=sys.stderr, flush=True)
                    continue
                print(f"{sensor} at {hz:g} Hz: p50 {results[-1]['p50_ms']} ms, p99 {results[-1]['p99_ms']} ms",
                      file=sys.stderr, flush=True)
    print(markdown(results), end="")
    if args.json:
        write_json(args.json, {
            "what": "live latency per scan: last byte received -> pose and tracks updated (objectmap live, emulator on a pty)",
            "log": args.scenario or str(args.log),
            "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
                        "load_1min_start": round(load, 2), "load_1min_end": round(os.getloadavg()[0], 2)},
            "results": results,
        })
    return 0


if __name__ == "__main__":
    sys.exit(main())
