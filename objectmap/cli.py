"""The ``objectmap`` command."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib import resources
from pathlib import Path

# Only the standard library at import time: the console script imports this
# module before main() can catch Ctrl-C, and ``objectmap --help`` stays fast.
from objectmap.errors import (
    EXIT_BAD_INPUT,
    EXIT_ENVIRONMENT,
    EXIT_INTERRUPTED,
    InputError,
    OutputError,
    check_output_file,
    check_outputs_apart,
    describe_os_error,
    tolerant_streams,
)

FORMATS = ("carmen", "rosbag")  # objectmap.io.FORMATS, without importing the readers for --help
PHYSICAL_MAX_RANGE_M = 250.0  # SensorConfig's default, without building the config models for `info`

_EXAMPLES = {
    "run": "objectmap run mit-csail.clf --out out/csail --set slam.loop_closure.enabled=false\n"
           "  objectmap run general_tracking_moving_1.bag.zip --out out/moving",
    "demo": "objectmap demo --out out/demo",
    "info": "objectmap info intel.log.gz",
    "config": "objectmap config show --set objects.tracking.delta_T_m=0.8",
}

# Each module has ``register(command) -> {name: handler}``: it adds its
# subcommands through ``command(name, help, example)`` and returns the
# functions that run them. Modules keep their heavy imports inside handlers,
# so ``objectmap --help`` stays fast.
_COMMAND_MODULES = ("objectmap.eval.cli", "objectmap.sweep.cli", "objectmap.sim.cli", "objectmap.viz.cli", "objectmap.live.cli")


def demo_log() -> Path:
    """The built-in default log: the first scans of the MIT CSAIL log (see objectmap/data/README.md)."""
    return Path(str(resources.files("objectmap") / "data" / "mit-csail-head.clf.gz"))


def add_config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="YAML configuration (default: the built-in defaults, as configs/default.yaml)")
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one parameter; repeatable (e.g. --set objects.individuation.delta_I_m=0.4)",
    )


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="CARMEN log (.clf/.log, optionally .gz) or ROS bag (.bag, .bag.zip, ROS 2 folder, .mcap)")
    p.add_argument("--format", choices=FORMATS, help="override the format guessed from the path")
    p.add_argument("--scan-topic", help="bags: the LaserScan topic when there are several")
    p.add_argument("--odom-topic", help="bags: the Odometry topic when there are several")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: created, or a previous run's folder (whose outputs are replaced); "
                        "any other non-empty folder is refused")
    add_config_options(p)
    p.add_argument("--skip-bad-lines", action="store_true", help="count malformed lines as warnings instead of stopping")
    p.add_argument("--categories", metavar="FILE", help="category library to load at start and save at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--profile", action="store_true", help="per-stage timings in run.json (always recorded) and printed")
    add_prior_options(p)


def add_prior_options(p: argparse.ArgumentParser) -> None:
    """--from, --localize, --initial-pose (docs/lifelong.md)."""
    p.add_argument("--from", dest="prior", metavar="PREV",
                   help="start from an earlier session: a run folder (its saved state; the new log continues its map "
                        "and graph, and its category library is loaded unless --categories is given), or, with "
                        "--localize, a ROS map_server map.yaml or a bag holding a /map. PREV is only read (docs/lifelong.md)")
    p.add_argument("--localize", action="store_true",
                   help="with --from: keep the map frozen and localize the robot in it (objects against its "
                        "ever-free memory); lost localization is recovered by a global search, see run.json")
    p.add_argument("--initial-pose", nargs=3, type=float, metavar=("X", "Y", "THETA"),
                   help="with --from: the first scan's sensor pose in the map: X, Y in metres, THETA in degrees "
                        "(default: continue where PREV's last scan was; with --localize, a global search over the whole map)")


def package_version() -> str:
    """The installed distribution's version (the package's own when run from a source tree)."""
    from importlib import metadata

    try:
        return metadata.version("objectmap")
    except metadata.PackageNotFoundError:
        import objectmap

        return objectmap.__version__


class _VersionAction(argparse.Action):
    """``--version``, reading the package metadata only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"objectmap {package_version()}")
        parser.exit()


def build_parser(handlers: dict | None = None) -> argparse.ArgumentParser:
    """The parser; ``handlers`` (when given) receives each command module's
    ``{name: function(args) -> exit status}``."""
    handlers = {} if handlers is None else handlers
    parser = argparse.ArgumentParser(
        prog="objectmap",
        description="Map a changing world with a 2D laser and discover the objects in it (Modayil & Kuipers).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (LOG files are your own, or the public datasets the README lists):\n"
               + "\n".join(f"  {v}" for v in _EXAMPLES.values()),
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help_text: str, example: str | None = None) -> argparse.ArgumentParser:
        example = example or _EXAMPLES[name]
        parser.epilog += f"\n  {example}" if example not in parser.epilog else ""
        return sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=f"example:\n  {example}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    p = command("run", "process a log: trajectory, map, graph, tracks and discovered objects")
    _add_run_options(p)
    p = command(
        "demo",
        "simulate the built-in lab (objects appear on floor seen empty, the robot circles each), process it, "
        "score every stage against the truth and write report.html; needs nothing outside the package",
    )
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (default out/demo; the simulation goes to DIR/sim)")
    p.add_argument("--scenario", default="lab", help="a built-in scenario (objectmap simulate --list) or a scenario file (default lab)")
    p.add_argument("--seed", type=int, help="simulation seed (default: the scenario's)")
    p.add_argument("--duration-s", type=float, help="simulate only this long (default: the scenario's whole duration)")
    p.add_argument("--real", action="store_true",
                   help="instead: the built-in excerpt of the real MIT CSAIL log (300 scans; no ground truth, so no scores)")
    add_config_options(p)
    p.add_argument("--quiet", action="store_true")
    p = command("info", "summarise a log: scans, duration, rate, beams, field of view, max range, odometry")
    p.add_argument("log")
    p.add_argument("--format", choices=FORMATS)
    p = command("config", "configuration tools")
    p.add_argument("action", choices=["show"], help="show: print the effective configuration as YAML")
    add_config_options(p)
    for module in _COMMAND_MODULES:
        handlers.update(importlib.import_module(module).register(command))
    return parser


def _progress(quiet: bool, reader=None):
    """A bar on a terminal, with the reader's scan count as total (so an ETA)."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    total = None
    if reader is not None:
        try:
            total = reader.scan_count() if hasattr(reader, "scan_count") else None
        except (InputError, OSError):
            pass  # the run's own pass meets the same problem and reports it properly
    return tqdm(total=total, unit="scan", dynamic_ncols=True, smoothing=0.1)


def _reader_options(args) -> dict:
    opts = {}
    if getattr(args, "scan_topic", None):
        opts["scan_topic"] = args.scan_topic
    if getattr(args, "odom_topic", None):
        opts["odom_topic"] = args.odom_topic
    return opts


def _load_categories(path: Path, cfg):
    """The ``--categories`` library (empty if the file does not exist yet),
    after checking that the file can be written back at the end."""
    from objectmap.objects.categorization import CategoryLibrary, LibraryFileError

    check_output_file(path, "category library (--categories)")
    eps = cfg.objects.shape.epsilon_m
    if not path.exists():
        return CategoryLibrary(cfg.objects.categorization, epsilon_m=eps)
    try:
        return CategoryLibrary.load(path, cfg.objects.categorization, eps)
    except UnicodeDecodeError as exc:
        raise LibraryFileError(path, f"byte {exc.start}", "not a text file (expected the JSON a run writes)") from None


def _run(args, log_path: str, out: str, fmt: str | None, allow: tuple[str, ...] = ()) -> int:
    from objectmap.config import load_config
    from objectmap.io import open_log, sensor_options
    from objectmap.pipeline import Pipeline
    from objectmap.run import execute
    from objectmap.runfolder import prepare_out

    cfg = load_config(args.config, args.set)
    # Before the log is read, so a bad --out fails at once; the --from run is read whole, so --out may not lie in it.
    reads = (("log", log_path),) + ((("--from", args.prior),) if getattr(args, "prior", None) else ())
    prepare_out(out, allow=allow, check_only=True, reads=reads)
    prior = open_prior_option(args, out, cfg)
    categories = None
    if getattr(args, "categories", None):
        check_outputs_apart([("category library (--categories)", args.categories, "file")],
                            [("log", log_path, "tree" if Path(log_path).is_dir() else "file"),
                             ("--config file", args.config, "file")])
        categories = _load_categories(Path(args.categories), cfg)
    elif prior is not None:
        categories = prior_categories(prior, cfg)
    pipe = Pipeline(cfg, categories=categories, slam=None if prior is None else prior.slam,
                    known=prior_objects(prior, args))

    def save_categories() -> None:
        # inside the run, so that run.json says "error" if the library cannot be written
        if getattr(args, "categories", None) and pipe.objects is not None:
            pipe.objects.library.save(args.categories)

    reader = open_log(
        log_path,
        fmt,
        skip_bad_lines=getattr(args, "skip_bad_lines", False),
        **sensor_options(cfg.sensor),
        **_reader_options(args),
    )
    bar = None
    try:
        with reader:
            bar = _progress(args.quiet or not cfg.output.progress, reader)
            summary = execute(pipe, reader, out, input_path=log_path, progress=bar, reader=reader, allow=allow,
                              finish=save_categories, extra=None if prior is None else {"from": prior.info},
                              keep=(args.categories,) if getattr(args, "categories", None) else ())
            if bar is not None:
                bar.total = bar.n  # the count was an estimate (a skipped line, a scan without odometry)
                bar.refresh()
    finally:
        if bar is not None:
            bar.close()
    _warn_unknown_messages(reader, log_path)
    for w in summary.warnings:
        print(f"warning: {w}", file=sys.stderr)
    skipped = getattr(reader, "skipped", 0)
    if skipped:
        print(f"warning: skipped {skipped} bad line(s) in {log_path}; first: {reader.warnings[0]}", file=sys.stderr)
    print(_found(summary, pipe))
    if getattr(args, "profile", False):
        for k, v in sorted(summary.stage_seconds.items()):
            print(f"  {k:28s} {1000 * v / max(1, summary.scans):8.3f} ms/scan")
    print(f"outputs in {Path(out).resolve()}: " + ", ".join(summary.files + ["config.yaml", "run.json"]))
    return 0


def prior_categories(prior, cfg):
    """The category library saved with the --from state (None if it has none)."""
    if prior.categories is None:
        return None
    from objectmap.objects.categorization import CategoryLibrary

    return CategoryLibrary.from_json(prior.categories, prior.categories_source, cfg.objects.categorization,
                                     cfg.objects.shape.epsilon_m)


def prior_objects(prior, args):
    """The --from run's object library, whose categories are that run's: not with another --categories."""
    if prior is None or getattr(args, "categories", None):
        return None
    return prior.objects


def open_prior_option(args, out: str, cfg):
    """The earlier session --from names (None without it), after checking the options that go with it."""
    source = getattr(args, "prior", None)
    if source is None:
        if getattr(args, "localize", False) or getattr(args, "initial_pose", None) is not None:
            raise InputError("--localize and --initial-pose need --from PREV (the map to work in)")
        return None
    from objectmap.lifelong import PriorError, open_prior, parse_initial_pose, same_folder

    if same_folder(source, out):
        raise PriorError(f"{out}: --out is the --from folder; the earlier run is never modified: give a new --out")
    return open_prior(source, cfg, localize=args.localize, initial_pose=parse_initial_pose(args.initial_pose))


def _found(summary, pipe) -> str:
    """One line of what a run found."""
    counts = pipe.slam.counts
    line = (f"{summary.scans} scans in {summary.seconds:.1f} s ({summary.realtime_factor:.3g}x real time); "
            f"{counts.keyframes} keyframes, {counts.loop_closures} loop closures")
    if pipe.objects is not None:
        records = pipe.objects.history.records()
        movers = sum(r.kind == "mover" for r in records)
        categories = len(pipe.objects.library.categories)
        line += (f"; {len(records)} tracker{'s' * (len(records) != 1)} ({movers} mover{'s' * (movers != 1)}), "
                 f"{categories} categor{'ies' if categories != 1 else 'y'}")
    readings = counts.readings_static + counts.readings_dynamic + counts.readings_unlabelled
    if readings:
        line += f"; {100 * counts.readings_dynamic / readings:.2f} % of readings dynamic"
    return line


def _warn_unknown_messages(reader, log_path: str) -> None:
    unknown = getattr(reader, "unknown_messages", None) or {}
    if unknown:
        lines = sum(n for n, _ in unknown.values())
        first = ", ".join(f"{name} (line {line}, {n}x)" for name, (n, line) in list(unknown.items())[:3])
        more = f" and {len(unknown) - 3} more names" if len(unknown) > 3 else ""
        print(f"warning: ignored {lines} line(s) of {log_path} with an unknown message name: {first}{more}",
              file=sys.stderr)


def _demo(args) -> int:
    """Simulate → run → eval all → report, printing where each product is."""
    args.skip_bad_lines = False
    args.categories = None
    args.profile = False
    out = Path(args.out)
    if args.real:
        status = _run(args, str(demo_log()), str(out), "carmen")
    else:
        from objectmap.runfolder import prepare_out
        from objectmap.sim import simulate

        from objectmap.sim.cli import check_duration

        check_duration(args.duration_s, "--duration-s")
        prepare_out(out, allow=("sim",), check_only=True)
        sim = simulate(args.scenario, out / "sim", seed=args.seed, duration_s=args.duration_s)
        print(f"simulated {sim.scenario!r} (seed {sim.seed}): {sim.scans} scans, {sim.duration_s:.0f} s, "
              f"{sim.objects} objects, {sim.people} people -> {sim.out_dir.resolve()}")
        status = _run(args, str(out / "sim" / "log.clf"), str(out), "carmen", allow=("sim",))
        if status == 0:
            from objectmap.eval.all import evaluate_all

            print(evaluate_all(out, out / "sim").to_markdown(), end="")
            print(f"scores in {(out / 'eval.md').resolve()} (also eval.csv, eval.json)")
    if status == 0:
        from objectmap.viz.report import write_report

        print(f"report: {write_report(out).resolve()}")
    return status


def _seconds(value: float, digits: int = 3) -> str:
    """A duration for people: fixed-point when plausible, never 300 digits of a corrupt stamp."""
    if abs(value) < 1e9:
        return f"{value:.{digits}f} s"
    return f"{value:.4g} s (implausible: check the log's stamps)"


def _info(args) -> int:
    from objectmap.io import open_log

    with open_log(args.log, args.format) as reader:
        s = reader.summary()
        _warn_unknown_messages(reader, args.log)
        sentinels = reader.detect() if s.scans else ()
        cap = PHYSICAL_MAX_RANGE_M
    beams = ", ".join(str(b) for b in sorted(s.beams)) or "-"
    lines = [
        f"log:           {s.path}",
        f"format:        {s.format}",
        f"scans:         {s.scans}",
        f"duration:      {_seconds(s.duration_s)}",
        f"rate:          {s.rate_hz:.4g} Hz",
        f"beams:         {beams}",
        f"field of view: {'-' if s.field_of_view_deg is None else f'{s.field_of_view_deg:.1f}°'}",
        f"max range:     {'-' if s.max_range_m is None else f'{s.max_range_m:.2f} m'}",
        f"odometry:      {'yes' if s.has_odometry else 'no'}",
        f"no-return sentinels: {', '.join(f'{v:g} m' for v in sentinels) if sentinels else 'none'}"
        " (exact far values many beams repeat; read as no-returns)",
    ]
    if s.max_range_m is not None and s.max_range_m > cap:
        lines.append(f"note:          max range above sensor.physical_max_range_m = {cap:g} m; farther readings are "
                     "read as no-returns")
    if s.messages:
        lines.append("messages:")
        lines += [f"  {k}: {v}" for k, v in sorted(s.messages.items())]
    print("\n".join(lines))
    return 0


def _dispatch(args, handlers: dict) -> int:
    if args.command == "config":
        from objectmap.config import load_config

        print(load_config(args.config, args.set).to_yaml(), end="")
        return 0
    if args.command == "info":
        return _info(args)
    if args.command in handlers:
        return handlers[args.command](args)
    if args.command == "demo":
        return _demo(args)
    return _run(args, args.log, args.out, args.format)


def _error(text: str) -> None:
    print(f"objectmap: error: {text}", file=sys.stderr)


def _is_library_error(exc: Exception) -> bool:
    # LibraryFileError (objects/categorization.py) is not yet an InputError; it can
    # only have been raised if its module was imported, so --help need not import it.
    module = sys.modules.get("objectmap.objects.categorization")
    return module is not None and isinstance(exc, module.LibraryFileError)


def _main(argv: list[str] | None) -> int:
    handlers: dict = {}
    args = build_parser(handlers).parse_args(argv)
    try:
        return _dispatch(args, handlers)
    except InputError as exc:
        _error(_first_lines(str(exc)))
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # the reader of stdout went away (``| head``): nothing to say to it
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the exit flush from failing again
        return EXIT_ENVIRONMENT
    except OutputError as exc:
        _error(str(exc))
        return EXIT_ENVIRONMENT
    except OSError as exc:
        _error(describe_os_error(exc))
        return EXIT_ENVIRONMENT
    except MemoryError:
        _error("out of memory (a configuration or input that asks for more than this machine has)")
        return EXIT_ENVIRONMENT
    except Exception as exc:
        if not _is_library_error(exc):
            raise  # a bug: its traceback is what a report needs
        _error(_first_lines(str(exc)))
        return EXIT_BAD_INPUT


_MAX_MESSAGE_LINES = 30
_MAX_MESSAGE_CHARS = 4000


def _first_lines(text: str) -> str:
    """A message cut to a readable size: an error listing every field of a
    hostile file must not flood the terminal."""
    lines = text.splitlines() or [""]
    if len(lines) > _MAX_MESSAGE_LINES:
        lines = lines[:_MAX_MESSAGE_LINES] + [f"... and {len(lines) - _MAX_MESSAGE_LINES} more"]
    out = "\n".join(lines)
    return out if len(out) <= _MAX_MESSAGE_CHARS else out[:_MAX_MESSAGE_CHARS] + " ..."


def _terminate(signum, frame) -> None:
    # SIGTERM unwinds like Ctrl-C, so writers remove their temporary files
    # and run.json records the interruption.
    raise SystemExit(EXIT_TERMINATED)


EXIT_TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process killed by it


def main(argv: list[str] | None = None) -> int:
    """The ``objectmap`` command: 0 done, 1 the environment failed (permission,
    disk full, a file where a folder should be), 2 bad input, 130 interrupted
    (143 terminated)."""
    import signal
    import threading

    from objectmap.memory import return_large_blocks

    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)
    tolerant_streams()
    return_large_blocks()
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("objectmap: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
