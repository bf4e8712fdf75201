"""How often does a live session lose a good scan across a port drop on a loaded machine?

    python -m bench.port_drop_stress [--runs 30] [--busy 2]

Repeats the session of tests/test_live.py::test_faults_and_a_port_drop_lose_no_good_scan
(the MIT CSAIL head through the Hokuyo emulator with garbage, corrupted and
truncated telegrams and one port drop before scan 15) ``--runs`` times while
``--busy`` processes spin on the same cores, and counts the runs in which
fewer scans were recorded than the emulator sent intact, with the driver's
bytes lost at the disconnect for each.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
from pathlib import Path

from bench.common import REPO


def _spin() -> None:
    while True:
        pass


def one_session(scans, cfg) -> tuple[int, int, int]:
    """(scans recorded, scans sent intact, bytes the driver lost at the disconnect)."""
    from objectmap.io.sensors import make_driver
    from objectmap.io.sensors.emulate import FaultPlan, HokuyoEmulator
    from objectmap.live import LiveSession
    from objectmap.pipeline import Pipeline

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        faults = FaultPlan(garbage=0.2, corrupt=0.1, drop=0.1, reopens=((15, 0.5),), seed=5)
        with HokuyoEmulator(scans, speed=0, faults=faults, link=tmp / "laser") as emu:
            def stop(reading, result):
                if emu.finished.is_set() and session.stats.recorded == emu.counts.scans_clean:
                    session.request_stop("all sent")

            driver = make_driver("hokuyo", emu.path, min_range=0.05, reconnect_max_s=0.2)
            session = LiveSession(driver, Pipeline(cfg), tmp / "out", on_result=stop, duration_s=40,
                                  log=lambda text: None)
            summary = session.run()
            clean = emu.counts.scans_clean
        link = json.loads((tmp / "out" / "run.json").read_text())["sensor"]
    return summary.stats.recorded, clean, link["bytes_lost_on_disconnect"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--busy", type=int, default=2, help="spinning processes beside the sessions")
    a = ap.parse_args(argv)
    from objectmap.config import load_config
    from objectmap.io.sensors.emulate import load_scans

    scans = load_scans(REPO / "tests" / "data" / "mit-csail-head.clf.gz")[:30]
    cfg = load_config(overrides=["experimental.live.skip_stale=false", "live.snapshot_period_s=0.3", "slam.motion.model=stationary"])
    spinners = [mp.Process(target=_spin, daemon=True) for _ in range(a.busy)]
    for p in spinners:
        p.start()
    lost_runs = 0
    try:
        for k in range(a.runs):
            recorded, clean, lost_bytes = one_session(scans, cfg)
            if recorded != clean:
                lost_runs += 1
            print(f"run {k + 1}: {recorded} of {clean} good scans recorded, {lost_bytes} bytes lost at the disconnect",
                  flush=True)
    finally:
        for p in spinners:
            p.terminate()
    print(f"{lost_runs} of {a.runs} runs lost a good scan ({a.busy} busy processes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
