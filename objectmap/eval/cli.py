"""``objectmap eval``: score a run against a reference.

``relations`` and ``ate`` score a trajectory file; ``all``, ``labels`` and
``mot`` score a whole run folder against a simulation's truth folder, and
``mot --bag`` against a leg_tracker benchmark bag's annotated people. Each
prints a markdown table; ``--csv``/``--json`` also write the numbers.
"""

from __future__ import annotations

import argparse
import sys

EXIT_BAD_INPUT = 2


def _add_outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--csv", metavar="FILE", help="also write the metrics as CSV (metric,value)")
    p.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")


def register(command) -> dict:
    p: argparse.ArgumentParser = command(
        "eval",
        "score a run: trajectory (relations, ate), or every stage against ground truth (all, labels, mot)",
        "objectmap eval relations out/csail/trajectory.tum mit-csail.relations\n"
        "  objectmap eval all out/lab sim/lab\n"
        "  objectmap eval mot out/moving --bag general_tracking_moving_1.bag.zip",
    )
    sub = p.add_subparsers(dest="metric", required=True, metavar="METRIC")
    for name, text, ref in (
        ("relations", "TRAJ vs a .relations file (Kümmerle et al. 2009)", "a .relations file"),
        ("ate", "TRAJ vs a reference TUM trajectory: ATE (aligned) and RPE over 1 m", "a reference TUM file"),
    ):
        q = sub.add_parser(name, help=text, description=text)
        q.add_argument("trajectory", help="estimated trajectory (TUM), e.g. a run's trajectory.tum")
        q.add_argument("reference", help=ref)
        q.add_argument("--tolerance-s", type=float, default=1e-3, help="stamp association tolerance (default 1 ms)")
        q.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    q = sub.add_parser("all", help="every stage of RUN_DIR against a simulation's TRUTH_DIR; writes RUN_DIR/eval.{md,csv,json}",
                       description="SLAM ATE/RPE, individuation P/R, tracking CLEAR MOT, shape/category metrics; "
                                   "also written to RUN_DIR/eval.md, eval.csv and eval.json")
    q.add_argument("run_dir", help="output folder of `objectmap run` on the simulation's log.clf")
    q.add_argument("truth_dir", help="output folder of `objectmap simulate` (truth.npz, truth.json, truth.tum)")
    _add_outputs(q)
    q = sub.add_parser("labels", help="precision/recall of the dynamic label per reading against the beam truth")
    q.add_argument("run_dir")
    q.add_argument("truth_dir")
    _add_outputs(q)
    q = sub.add_parser("mot", help="CLEAR MOT of the tracked people against a simulation (--truth) or an annotated bag (--bag)",
                       description="CLEAR MOT. With --bag the default --protocol benchmark is exactly the "
                                   "leg_tracker benchmark's clear_mot.py (every scan a frame, annotations on the "
                                   "scan before them), the protocol of the published numbers (Leigh et al. 2015, "
                                   "Table III); general_tracking_* bags are scored there with --sector -80 12.")
    q.add_argument("run_dir")
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", metavar="BAG", help="leg_tracker benchmark bag with /ground_truth_people_tracks (.bag or .bag.zip)")
    src.add_argument("--truth", metavar="DIR", help="simulation truth folder")
    q.add_argument("--scan-topic", help="--bag: the LaserScan topic when there are several")
    q.add_argument("--pose", choices=["trajectory", "online"], default="trajectory",
                   help="--bag: sensor pose used to bring tracks into the laser frame: the final optimized one "
                        "(trajectory.tum, default) or the one recorded with the tracks (tracks.jsonl)")
    q.add_argument("--protocol", choices=["benchmark", "objectmap"], default="benchmark",
                   help="--bag: 'benchmark' (default) scores as the benchmark's clear_mot.py and matches the "
                        "paper's numbers; 'objectmap' is this project's earlier protocol (annotated scans only, "
                        "annotations on the nearest scan stamp), kept for comparison")
    q.add_argument("--sector", nargs=2, type=float, metavar=("MIN", "MAX"),
                   help="--bag: keep only annotations and tracks whose bearing in the laser frame lies within "
                        "[MIN, MAX] degrees (the benchmark's general_tracking_* launch files: -80 12)")
    q.add_argument("--people", choices=["mover", "moving", "all"],
                   help="--bag: which tracks are the tracker's people: kind 'mover' (default with --protocol "
                        "benchmark), moving at that scan (default with --protocol objectmap), or all")
    q.add_argument("--seen-only", action="store_true",
                   help="a track is one of the people only at scans that saw it (tracks.jsonl \"missed\": 0), not "
                        "while it coasts through scans without a snapshot of it; the benchmark's annotators marked "
                        "only people with returns in the scan, as a simulation's truth counts a mover only while "
                        "3 beams hit it")
    q.add_argument("--annotations", choices=["all", "walkers"], default="all",
                   help="which annotated people are scored: all (default, the benchmark's rule) or walkers, the "
                        "people whose positions in the map frame spread more than 0.75 m from their first one; the "
                        "others stand and are don't-care (an estimate within 0.75 m of one is neither a match nor a "
                        "false positive)")
    q.add_argument("--frame", choices=["world", "sensor"], default="world",
                   help="--truth: compare in the world frame (default: the run's map aligned to the world through "
                        "its whole trajectory) or in each scan's sensor frame (truth through the true pose, tracks "
                        "through the run's own pose of that scan, as a bag is scored: a drifting map does not count)")
    q.add_argument("--frames", choices=["all", "span"], default="all",
                   help="which scans are frames: all (default, the benchmark's rule) or span, from the first "
                        "annotated scan to the last (with --sector, annotations inside it)")
    _add_outputs(q)
    return {"eval": run}


def _trajectory(args) -> int:
    from objectmap.io.atomic import write_json

    if args.metric == "relations":
        from objectmap.eval import evaluate_relations

        try:
            result = evaluate_relations(args.reference, args.trajectory, tolerance_s=args.tolerance_s)
        except ValueError as exc:  # e.g. no relation matches any trajectory stamp
            print(f"objectmap: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        text, data = result.to_markdown(), result.to_dict()
    else:
        from objectmap.eval import absolute_trajectory_error, relative_pose_error
        from objectmap.io.tum import read_tum

        from objectmap.errors import InputError

        est = read_tum(args.trajectory)
        ref = read_tum(args.reference)
        try:
            ate = absolute_trajectory_error(*ref, *est, tolerance_s=args.tolerance_s)
            rpe = relative_pose_error(*ref, *est, delta_m=1.0, tolerance_s=args.tolerance_s)
        except ValueError as exc:  # no common stamps, or a trajectory shorter than the 1 m RPE step
            raise InputError(f"{args.trajectory} vs {args.reference}: {exc}") from None
        text = ate.to_markdown() + "\n" + rpe.to_markdown()
        data = {"ate": ate.to_dict(), "rpe_1m": rpe.to_dict()}
    print(text, end="" if text.endswith("\n") else "\n")
    if args.json:
        write_json(args.json, data)
    return 0


def _check_outputs(args) -> None:
    """--csv and --json are checked before any scoring, so a typo does not cost the whole evaluation."""
    from pathlib import Path

    from objectmap.errors import check_output_file, check_outputs_apart
    from objectmap.runfolder import OUTPUTS, is_run_folder

    outputs = []
    for flag in ("csv", "json"):
        if getattr(args, flag, None) is not None:
            check_output_file(getattr(args, flag), f"--{flag} file")
            outputs.append((f"--{flag} file", getattr(args, flag), "file"))
    if args.metric == "all":
        # eval all also writes eval.md, eval.csv and eval.json into the run folder
        outputs += [(name, Path(args.run_dir) / name, "file") for name in ("eval.md", "eval.csv", "eval.json")]
    inputs = [(what, getattr(args, name, None), kind) for name, what, kind in (
        ("trajectory", "trajectory", "file"), ("reference", "reference", "file"), ("run_dir", "run folder", "run"),
        ("truth_dir", "truth folder", "tree"), ("truth", "truth folder", "tree"), ("bag", "bag", "tree"))]
    # a trajectory in a run folder: the run's other files are as much its record as the trajectory
    inputs += [("run folder", Path(p).parent, "run") for what, p, _ in inputs[:2]
               if p is not None and is_run_folder(Path(p).parent)]
    check_outputs_apart(outputs, inputs, cleaned=OUTPUTS)


def _protocol_note(protocol: str, sector, people: str, annotations: str = "all", frames: str = "all") -> str:
    sector_text = "no sector" if sector is None else f"sector {sector[0]:g}…{sector[1]:g}°"
    if annotations != "all" or frames != "all":
        scored = "walkers only, people who stand don't-care" if annotations == "walkers" else "every annotated person"
        span = "scans of the annotated span" if frames == "span" else "every scan"
        return (f"protocol: {protocol} rules ({sector_text}, people = {people}) on {span}, {scored}; "
                f"the published numbers use --annotations all --frames all")
    if protocol == "objectmap":
        return (f"protocol: objectmap (annotated scans only, annotations on the nearest scan stamp, {sector_text}, "
                f"people = {people}); this does NOT match the paper's numbers: --protocol benchmark does")
    note = (f"protocol: benchmark (clear_mot.py of leg_tracker_benchmarks: every scan a frame, annotations on the "
            f"scan before them, {sector_text}, people = {people}); this is the protocol of the published numbers "
            f"(Leigh et al. 2015, Table III: Joint Leg tracker 10.2 % MOTA on the moving robot)")
    if sector is None:
        note += "; general_tracking_* bags are scored there with --sector -80 12"
    return note


def run(args) -> int:
    _check_outputs(args)
    if args.metric in ("relations", "ate"):
        return _trajectory(args)
    from objectmap.eval.all import write_metrics

    if args.metric == "all":
        from objectmap.eval.all import evaluate_all

        ev = evaluate_all(args.run_dir, args.truth_dir)
        text, metrics, details = ev.to_markdown(), ev.metrics, ev.to_dict()
    elif args.metric == "labels":
        from objectmap.eval.all import check_truth_dir
        from objectmap.eval.labels import evaluate_labels
        from objectmap.sim.truth import read_truth

        result = evaluate_labels(args.run_dir, read_truth(check_truth_dir(args.truth_dir)))
        text, metrics, details = result.to_markdown(), result.metrics(), {"individuation": result.to_dict()}
    else:
        if args.bag and args.frame != "world":
            print("objectmap: error: --frame: only with --truth (a bag is always scored in the laser frame)",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        if args.bag:
            from objectmap.eval.bag import evaluate_bag_mot

            people = args.people or ("mover" if args.protocol == "benchmark" else "moving")
            result = evaluate_bag_mot(args.run_dir, args.bag, scan_topic=args.scan_topic, pose_source=args.pose,
                                      protocol=args.protocol, sector_deg=args.sector, people=people,
                                      seen_only=args.seen_only, annotations=args.annotations, frames=args.frames)
        else:
            from objectmap.eval.all import evaluate_tracking, pair_run_with_truth

            bag_only = [f for f, v in (("--sector", args.sector), ("--people", args.people),
                                       ("--scan-topic", args.scan_topic)) if v]
            if bag_only:
                print(f"objectmap: error: {', '.join(bag_only)}: only for an annotated bag (--bag BAG), not with "
                      "--truth", file=sys.stderr)
                return EXIT_BAD_INPUT
            result = evaluate_tracking(pair_run_with_truth(args.run_dir, args.truth), seen_only=args.seen_only,
                                       annotations=args.annotations, frames=args.frames, frame=args.frame)
        text, metrics, details = result.to_markdown(), result.metrics(), {"tracking": result.to_dict()}
    print(text, end="" if text.endswith("\n") else "\n")
    if args.metric == "mot" and args.bag:
        print(_protocol_note(args.protocol, args.sector, people + (" seen in the scan" if args.seen_only else ""),
                             args.annotations, args.frames))
        details["tracking"].update(protocol=args.protocol, people=people, seen_only=args.seen_only,
                                   sector_deg=None if args.sector is None else list(args.sector))
    if args.metric == "mot":
        details["tracking"].update(scored_annotations=args.annotations, scored_frames=args.frames,
                                   **({} if args.bag else {"compared_in": f"{args.frame} frame"}))
    write_metrics(metrics, csv_path=args.csv, json_path=args.json, details=details)
    return 0
