"""``objectmap report`` and ``objectmap export``: a run folder as a web page or a bag."""

from __future__ import annotations

import argparse
import sys

_FORMATS = ("mcap", "ros2", "ros1")  # objectmap.viz.export.FORMATS, without importing rosbags for --help


def register(command) -> dict:
    p: argparse.ArgumentParser = command(
        "report",
        "write RUN_DIR/report.html: the paper's figures, configuration, counts, metrics and timings in one file",
        "objectmap report out/demo",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="output folder of `objectmap run`")
    p.add_argument("--truth", metavar="FILE", help="TUM file of true sensor poses for the SLAM error panel "
                                                   "(default: truth.tum in RUN_DIR or next to the input log)")
    p.add_argument("--out", metavar="FILE", help="where to write the page (default RUN_DIR/report.html)")
    p.add_argument("--figures", metavar="DIR", help="also keep the figures as PNG files in DIR")

    p = command(
        "export",
        "write a run as a bag for Foxglove or RViz: /scan, /tf, /map, /objects, /trajectory",
        "objectmap export out/demo --format mcap",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="output folder of `objectmap run`")
    p.add_argument("--format", required=True, choices=_FORMATS,
                   help="mcap: one .mcap file (ROS 2 messages); ros2: a ROS 2 bag folder (sqlite3); ros1: a .bag file")
    p.add_argument("--out", metavar="PATH", help="default RUN_DIR/export.mcap, RUN_DIR/export_ros2/ or RUN_DIR/export.bag")
    return {"report": report, "export": export}


def report(args) -> int:
    from objectmap.errors import check_output_file, check_output_folder, check_outputs_apart
    from objectmap.runfolder import OUTPUTS
    from objectmap.viz.report import write_report

    check_output_file(args.out or f"{args.run_dir}/report.html", "report")
    if args.figures is not None:
        check_output_folder(args.figures, "--figures folder")
    check_outputs_apart([("report", args.out or f"{args.run_dir}/report.html", "file"),
                         ("--figures folder", args.figures, "tree")],
                        [("run folder", args.run_dir, "run"), ("--truth file", args.truth, "file")], cleaned=OUTPUTS)
    path = write_report(args.run_dir, truth=args.truth, out=args.out, keep_figures=args.figures)
    print(path)
    return 0


def export(args) -> int:
    from objectmap.errors import check_output_file, check_output_folder, check_outputs_apart
    from objectmap.runfolder import OUTPUTS
    from objectmap.viz.export import export_run

    if args.out is not None:
        (check_output_folder if args.format == "ros2" else check_output_file)(args.out, "export")
        check_outputs_apart([("export", args.out, "tree" if args.format == "ros2" else "file")],
                            [("run folder", args.run_dir, "run")], cleaned=OUTPUTS)
    result = export_run(args.run_dir, args.format, args.out)
    for note in result.notes:
        print(f"objectmap: note: {note}", file=sys.stderr)
    print(result.path)
    return 0
