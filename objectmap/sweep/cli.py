"""``objectmap sweep``: run a sweep file; ``objectmap sweep report DIR``: plot one."""

from __future__ import annotations

import argparse
import sys


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {n}")
    return n


def register(command) -> dict:
    p: argparse.ArgumentParser = command(
        "sweep",
        "run a parameter sweep (configs × datasets × seeds) on local processes or Dask, resumable; "
        "`sweep report DIR` plots a sweep's metrics",
        "objectmap sweep configs/ablations/delta_I.yaml --out out/sweep-delta_I   (then: objectmap sweep report out/sweep-delta_I)",
    )
    p.add_argument("spec", metavar="SPEC|report", help="a sweep file (YAML), or the word 'report' followed by DIR "
                   "(a sweep file named 'report' is ./report)")
    p.add_argument("dir", nargs="?", metavar="DIR", help="with 'report': the sweep's output folder")
    p.add_argument("--out", metavar="DIR", help="output folder: runs/<id>/, results.csv, results.md (rerun to resume)")
    p.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="local: a process pool here (default); dask: Dask distributed (pip install 'objectmap[distributed]')")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask: an existing scheduler, e.g. tcp://host:8786 (default: a LocalCluster on 127.0.0.1)")
    p.add_argument("--workers", type=_positive, metavar="N", help="worker processes (local, or the LocalCluster; default: CPU count)")
    p.add_argument("--max-runs", type=_positive, metavar="N", help="start at most N runs now; the rest run next time")
    p.add_argument("--max-configurations", type=_positive, metavar="N", default=10_000,
                   help="refuse a sweep of more configurations than this (default 10000), before expanding it")
    p.add_argument("--dry-run", action="store_true", help="check the sweep file and list the runs without running any")
    p.add_argument("--quiet", action="store_true", help="no progress lines")

    def handler(args) -> int:
        return run(args, p)

    return {"sweep": handler}


def run(args, parser: argparse.ArgumentParser) -> int:
    if args.spec == "report":
        if args.dir is None:
            parser.error("report needs the sweep's output folder: objectmap sweep report DIR")
        for flag in ("out", "scheduler", "workers", "max_runs"):
            if getattr(args, flag) is not None:
                parser.error(f"--{flag.replace('_', '-')} is not used by 'sweep report'")
        return _report(args.dir)
    if args.dir is not None:
        parser.error(f"unexpected argument {args.dir!r} (the output folder is given with --out DIR)")
    if args.out is None and not args.dry_run:
        parser.error("--out DIR is required (where the runs and tables go)")
    if args.scheduler is not None and args.executor != "dask":
        parser.error("--scheduler needs --executor dask")
    from objectmap.sweep.runner import is_done, plan, run_sweep
    from objectmap.sweep.spec import load_sweep

    sweep = load_sweep(args.spec, allow_missing=args.dry_run, max_configurations=args.max_configurations)
    the_plan = plan(sweep, args.out or ".")
    if args.dry_run:
        return _dry_run(sweep, the_plan, args.out is not None, is_done)
    summary = run_sweep(
        the_plan,
        executor=args.executor,
        workers=args.workers,
        scheduler=args.scheduler,
        max_runs=args.max_runs,
        progress=not args.quiet,
    )
    print(
        f"{summary.total} runs: {summary.complete_before} already complete, {summary.executed} run now; "
        f"{summary.ok} ok, {summary.failed} failed, {summary.pending} pending ({summary.seconds:.1f} s)"
    )
    print(f"tables: {the_plan.out / 'results.csv'}, {the_plan.out / 'results.md'}")
    if summary.pending:
        print("rerun the same command to run the pending ones")
    return 1 if summary.failed else 0


def _dry_run(sweep, the_plan, have_out: bool, is_done) -> int:
    from objectmap.sweep.results import format_value

    available = [d for d in sweep.datasets if not d.missing]
    prepared = sum(1 for d in available if d.prepared)
    print(
        f"{sweep.path}: {len(sweep.points)} configuration(s) × {len(available)} of {len(sweep.datasets)} dataset(s) "
        f"available (seeds {list(sweep.seeds)} for the {prepared} made per seed) → {len(the_plan.runs)} runs; "
        "every configuration validated"
    )
    for message in the_plan.skipped_datasets:
        print(f"missing (its runs are left out): {message}", file=sys.stderr)
    head = ["run_id", "dataset", "seed", *sweep.parameters] + (["state"] if have_out else [])
    print("\t".join(head))
    for i in range(len(the_plan.runs)):  # a row at a time: no run's task is made
        rid, name, seed, values = the_plan.runs.brief(i)
        params = dict(values)
        row = [rid, name, "-" if seed is None else str(seed)]
        row += [format_value(params[p]) for p in sweep.parameters]
        if have_out:
            row.append("done" if is_done(the_plan.run_dir(rid)) else "to run")
        print("\t".join(row))
    return 0


def _report(folder: str) -> int:
    from objectmap.sweep.results import report

    rep = report(folder)
    print(f"summary: {rep.summary}")
    for p in rep.plots:
        print(f"plot:    {p}")
    for t in rep.tables:
        print(f"table:   {t}")
    return 0
