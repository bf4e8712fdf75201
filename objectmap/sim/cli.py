"""``objectmap simulate``: a scenario into a CARMEN log and its ground truth."""

from __future__ import annotations

import argparse
import math


def register(command) -> dict:
    p: argparse.ArgumentParser = command(
        "simulate",
        "simulate a 2D laser world: a CARMEN log (laser + drifting odometry) and its ground truth",
        "objectmap simulate lab --out out/sim/lab && objectmap run out/sim/lab/log.clf --out out/lab",
    )
    p.add_argument("scenario", nargs="?", help="a scenario YAML file or the name of a built-in one (see --list)")
    p.add_argument("--out", metavar="DIR", help="output folder: log.clf, truth.tum, truth.npz, truth.json")
    p.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    p.add_argument("--duration-s", type=float, metavar="S", help="simulated duration (default: the scenario's)")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    return {"simulate": run}


#: The longest simulation a scenario may ask for (sim/scenario.py, ``Scenario.duration_s``).
MAX_DURATION_S = 3600.0


def check_duration(value: float | None, what: str) -> None:
    """A duration given on the command line: finite, positive, at most :data:`MAX_DURATION_S`."""
    from objectmap.sim.scenario import ScenarioError

    if value is not None and not (math.isfinite(value) and 0.0 < value <= MAX_DURATION_S):
        raise ScenarioError(f"{what} {value:g}: expected a number of seconds > 0 and ≤ {MAX_DURATION_S:g}")


def run(args) -> int:
    from objectmap.sim.scenario import ScenarioError, builtin_scenarios, load_scenario

    if args.list:
        for name, path in builtin_scenarios().items():
            s = load_scenario(path)
            first = s.description.strip().splitlines()[0] if s.description.strip() else ""
            print(f"{name:12s} {s.duration_s:6.0f} s  {first}")
        return 0
    if args.scenario is None or args.out is None:
        raise ScenarioError("simulate: expected SCENARIO and --out DIR (or --list)")
    from objectmap.errors import check_output_folder

    check_duration(args.duration_s, "--duration-s")
    check_output_folder(args.out, "simulation folder (--out)")
    from objectmap.sim.simulate import simulate

    summary = simulate(args.scenario, args.out, seed=args.seed, duration_s=args.duration_s)
    people = f"{summary.people} {'person' if summary.people == 1 else 'people'}"
    print(
        f"simulated {summary.scenario} (seed {summary.seed}): {summary.scans} scans of {summary.beams} beams over "
        f"{summary.duration_s:.1f} s with {summary.objects} objects and {people}, in {summary.wall_s:.1f} s"
    )
    print(f"outputs in {summary.out_dir.resolve()}: " + ", ".join(summary.files))
    return 0
