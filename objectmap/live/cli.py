"""``objectmap live`` (a serial laser through the pipeline) and ``objectmap
emulate`` (a log served as a serial laser on a pseudo-terminal)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path

SENSOR_CHOICES = ("sick", "hokuyo")


def register(command) -> dict:
    from objectmap.cli import add_config_options, add_prior_options

    p: argparse.ArgumentParser = command(
        "live",
        "map online from a serial laser (SICK LMS2xx/PLS or Hokuyo SCIP 2.0): record every scan, process it, "
        "write the outputs as it goes; Ctrl-C or SIGTERM finishes cleanly",
        "objectmap live --sensor sick --port /dev/ttyUSB0 --baud 38400 --out out/live",
    )
    p.add_argument("--sensor", choices=SENSOR_CHOICES, required=True, help="the laser's protocol")
    p.add_argument("--port", required=True, metavar="PATH",
                   help="serial device (/dev/ttyUSB0, /dev/ttyACM0), the path `objectmap emulate` printed, "
                        "or a pyserial URL (socket://HOST:PORT)")
    p.add_argument("--baud", type=int, metavar="N",
                   help="baud rate (sick: 9600, 19200, 38400 (default), 500000 — the sensor is switched to it; "
                        "hokuyo: 115200 default, ignored over USB)")
    p.add_argument("--out", default="out/live", metavar="DIR", help="output folder (default out/live)")
    add_config_options(p)
    p.add_argument("--max-scans", type=int, metavar="N", help="stop after recording N scans")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_prior_options(p)

    e: argparse.ArgumentParser = command(
        "emulate",
        "serve a log as an emulated SICK LMS2xx or Hokuyo (SCIP 2.0) on a pseudo-terminal, so `live` can be "
        "tried without hardware; prints the device path to open",
        "objectmap emulate --sensor sick mit-csail.clf --link /tmp/laser",
    )
    e.add_argument("--sensor", choices=SENSOR_CHOICES, required=True, help="the protocol to speak")
    e.add_argument("log", help="any log objectmap reads (CARMEN, ROS bag)")
    e.add_argument("--format", choices=("carmen", "rosbag"), help="override the format guessed from the path")
    e.add_argument("--rate", type=float, default=1.0, metavar="X",
                   help="replay speed: 1 = the log's own timing (default), 2 = twice as fast, 0 = as fast as the "
                        "reader takes the scans")
    e.add_argument("--hz", type=float, metavar="F", help="send F scans per second instead of the log's timing")
    e.add_argument("--faults", metavar="SPEC",
                   help="inject faults, e.g. garbage=0.05,corrupt=0.02,drop=0.02,stall=2@100,reopen=1@200,seed=7 "
                        "(probabilities per scan; stall/reopen = SECONDS@SCAN; reopen needs --link)")
    e.add_argument("--link", metavar="PATH", help="also serve at this stable symlink (re-pointed when the pty is recreated)")
    e.add_argument("--loop", action="store_true", help="start the log again when it ends")
    e.add_argument("--baud", type=int, default=9600, metavar="N",
                   help="sick: the baud rate the emulated sensor starts at (default 9600, as after power-up)")
    e.add_argument("--json", metavar="FILE", help="write what was sent and injected as JSON at exit")
    return {"live": run_live, "emulate": run_emulate}


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _check_live_args(args) -> None:
    from objectmap.errors import InputError

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"--duration {args.duration:g}: expected a number of seconds > 0")
    if args.max_scans is not None and args.max_scans < 1:
        raise InputError(f"--max-scans {args.max_scans}: expected at least 1")
    if args.baud is not None and args.baud <= 0:
        raise InputError(f"--baud {args.baud}: expected a positive baud rate")
    if not args.port:
        raise InputError("--port is empty; expected a serial device or a pyserial URL")


def run_live(args) -> int:
    from objectmap.config import load_config
    from objectmap.runfolder import locked, prepare_out

    _check_live_args(args)
    cfg = load_config(args.config, args.set)
    reads = (("--from", args.prior),) if getattr(args, "prior", None) else ()
    prepare_out(args.out, check_only=True, reads=reads)  # a foreign or impossible --out fails before the port is opened
    with locked(args.out, what="run"):  # before the port is opened: a second session must not disturb the first
        return _run_live(args, cfg)


def _run_live(args, cfg) -> int:
    from objectmap.io.sensors import SensorError, make_driver
    from objectmap.live.session import LiveSession
    from objectmap.pipeline import Pipeline
    from objectmap.runfolder import prepare_out

    from objectmap.cli import open_prior_option, prior_categories, prior_objects

    prior = open_prior_option(args, args.out, cfg)  # before the port is opened, too
    live = cfg.live
    driver = make_driver(
        args.sensor,
        args.port,
        args.baud,
        min_range=cfg.sensor.min_range_m,
        max_range=cfg.sensor.max_range_m,
        stamps=live.stamps,
        read_timeout=live.read_timeout_s,
        stall_s=live.stall_s,
        reconnect_max_s=live.reconnect_max_s,
    )
    try:
        driver.open()
    except ValueError as exc:  # pyserial: an unknown URL scheme or a malformed URL
        raise SensorError(args.port, f"not a port this machine can open: {exc}") from None
    out = prepare_out(args.out)  # the previous run's outputs go (a recording never does)
    _say(f"live: {driver.protocol} on {args.port} at {driver.baud} baud; recording to {out / 'recording.clf'}; "
         "Ctrl-C or SIGTERM to stop")
    pipe = Pipeline(cfg) if prior is None else Pipeline(cfg, categories=prior_categories(prior, cfg), slam=prior.slam,
                                                          known=prior_objects(prior, args))
    session = LiveSession(driver, pipe, out, config=live, max_scans=args.max_scans,
                          duration_s=args.duration, log=_say, extra=None if prior is None else {"from": prior.info})
    session.install_signal_handlers()
    summary = session.run()
    s = summary.stats
    lat = s.latency_ms()
    latency = "" if lat["p50"] is None else f"; latency p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms"
    print(f"{s.recorded} scans recorded, {s.processed} processed, {s.skipped_stale + s.skipped_overflow} skipped "
          f"(stale){latency}; link: {driver.stats.telegrams_bad} bad telegrams, {driver.stats.resyncs} resyncs, "
          f"{driver.stats.stalls} stalls, {driver.stats.reconnects} reconnects")
    print(f"outputs in {out.resolve()}: " + ", ".join(summary.files))
    return 0


def run_emulate(args) -> int:
    from objectmap.io.atomic import write_json
    from objectmap.io.sensors.emulate import FaultPlan, load_scans, make_emulator

    faults = FaultPlan.parse(args.faults)
    scans = load_scans(args.log, format=args.format)
    emulator = make_emulator(args.sensor, scans, speed=args.rate, hz=args.hz, faults=faults, link=args.link,
                             loop=args.loop, baud=args.baud, source=str(args.log))
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    emulator.start()
    try:
        print(emulator.path, flush=True)
        where = f" (now {emulator.device})" if args.link else ""
        _say(f"emulate: {emulator.describe()} on {emulator.path}{where}; "
             f"try: objectmap live --sensor {args.sensor} --port {emulator.path}")
        announced = False
        while not stop.wait(0.2):
            if emulator.error is not None:
                raise emulator.error
            if not announced and emulator.finished.is_set():
                announced = True
                _say(f"emulate: the log is finished ({emulator.counts.scans_sent} scans sent); still serving, "
                     "Ctrl-C to stop")
    finally:
        emulator.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        counts = emulator.counts.to_dict()
        _say("emulate: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
        if args.json:
            write_json(args.json, counts)
    return 0
