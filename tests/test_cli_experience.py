"""The command line a person expects: a fast start, --version, a progress bar
with a total, a summary of what a run found, zipped bags, and formats it does
not read named as such."""

import argparse
import importlib
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from objectmap.cli import build_parser, main, package_version

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
BAG = DATA / "general_tracking_moving_head.bag"
HEAVY = ("gtsam", "scipy", "numba", "matplotlib", "rosbags", "pydantic", "objectmap.pipeline", "objectmap.config")


def _subprocess(code: str) -> str:
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_help_and_info_import_no_heavy_stage(tmp_path):
    """--help and info start fast because they never load GTSAM, SciPy, numba, pydantic or matplotlib."""
    log = tmp_path / "seven.clf"
    log.write_text((DATA / "fr079-excerpt.clf").read_text())
    code = (
        "import contextlib, io, sys\n"
        "from objectmap.cli import main\n"
        f"heavy = {HEAVY!r}\n"
        f"for argv in (['--help'], ['run', '--help'], ['eval', '--help'], ['live', '--help'], ['info', {str(log)!r}]):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try:\n"
        "            status = main(argv)\n"
        "        except SystemExit as exc:\n"
        "            status = exc.code\n"
        "    print(argv[0], status, sorted(m for m in heavy if m in sys.modules))\n"
    )
    lines = _subprocess(code).splitlines()
    assert lines == ["--help 0 []", "run 0 []", "eval 0 []", "live 0 []", "info 0 []"]


def test_lazy_packages_serve_their_names():
    import objectmap.sim.simulate  # binds the submodule of the same name as the function
    from objectmap import eval as ev
    from objectmap import sim

    assert callable(sim.simulate) and sim.simulate is objectmap.sim.simulate
    from objectmap.sim import simulate

    assert simulate is sim.simulate and simulate.__module__ == "objectmap.sim.simulate"
    assert ev.evaluate_all.__module__ == "objectmap.eval.all"
    for package in ("objectmap.eval", "objectmap.sim", "objectmap.live", "objectmap.sweep", "objectmap.objects"):
        module = importlib.import_module(package)
        for name in module.__all__:
            assert not isinstance(getattr(module, name), type(module)), f"{package}.{name}"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        sim.nope  # noqa: B018


def test_version_comes_from_the_package_metadata(capsys):
    from importlib import metadata

    import objectmap

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    try:
        expected = metadata.version("objectmap")
    except metadata.PackageNotFoundError:
        expected = objectmap.__version__
    assert capsys.readouterr().out == f"objectmap {expected}\n" and package_version() == expected


def _help_texts(parser):
    yield parser.format_help()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _help_texts(sub)


def test_help_examples_point_at_no_machine_specific_path():
    texts = list(_help_texts(build_parser()))
    assert len(texts) > 15
    for text in texts:
        assert "shared/data" not in text and not re.search(r"/tmp/\S*\.bag", text), text


# ---------------------------------------------------------------- progress
def _carmen(tmp_path, name: str, lines: list[str]) -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _robotlaser(stamp: float) -> str:
    ranges = " ".join(["2.0"] * 5)
    return (f"ROBOTLASER1 0 -1.5708 3.1416 0.7854 80.0 0.01 0 5 {ranges} 0 0 0 0 0 0 0 0 0 0 0 0 "
            f"{stamp:.3f} host {stamp:.3f}")


def _rawlaser(stamp: float) -> str:
    ranges = " ".join(["2.0"] * 5)
    return f"RAWLASER1 0 -1.5708 3.1416 0.7854 80.0 0.01 0 5 {ranges} 0 {stamp:.3f} host {stamp:.3f}"


def test_scan_count_is_what_a_pass_yields(tmp_path):
    from objectmap.io import open_log

    both = _carmen(tmp_path, "both.clf", [l for k in range(6) for l in (_rawlaser(k * 0.1), _robotlaser(k * 0.1 + 0.01))]
                   + ["ODOM 0 0 0 0 0 0 1.0 host 1.0"])
    raw = _carmen(tmp_path, "raw.clf", [_rawlaser(k * 0.1) for k in range(4)] + ["ODOM 0 0 0 0 0 0 1.0 host 1.0"])
    for path in (DATA / "fr079-excerpt.clf", DATA / "mit-csail-head.clf.gz", DATA / "intel-head.log", both, raw, BAG,
                 DATA / "general_tracking_moving_head_ros2"):
        with open_log(path) as reader:
            assert reader.scan_count() == sum(1 for _ in reader) > 0, path


def test_progress_bar_has_a_total_and_ends_full(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    out = tmp_path / "out"
    assert main(["run", str(DATA / "fr079-excerpt.clf"), "--out", str(out), "--set", "objects.enabled=false"]) == 0
    bar = capsys.readouterr().err
    assert "0/7 [" in bar and "100%" in bar and "7/7 [" in bar


def test_run_says_what_it_found(tmp_path, capsys):
    """The line agrees with run.json and objects.json: trackers, movers, categories, dynamic share."""
    from objectmap.sim import simulate

    simulate("follow", tmp_path / "sim", seed=1, duration_s=15)
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "sim" / "log.clf"), "--out", str(out), "--quiet"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    info = json.loads((out / "run.json").read_text())
    counts = info["counts"]
    kinds = [o["kind"] for o in json.loads((out / "objects.json").read_text())["objects"]]
    readings = counts["readings_static"] + counts["readings_dynamic"] + counts["readings_unlabelled"]
    found = re.search(r"^(\d+) scans in .* \(([\d.]+)x real time\); \d+ keyframes, \d+ loop closures; "
                      r"(\d+) trackers? \((\d+) movers?\), (\d+) categor(?:y|ies); ([\d.]+) % of readings dynamic$",
                      line)
    assert found, line
    scans, rtf, trackers, movers, categories, dynamic = found.groups()
    assert int(scans) == counts["scans"] and float(rtf) == pytest.approx(info["realtime_factor"], rel=0.01)
    assert int(trackers) == counts["trackers"] == len(kinds) and int(categories) == counts["categories"]
    assert int(movers) == kinds.count("mover") >= 1
    assert float(dynamic) == pytest.approx(100 * counts["readings_dynamic"] / readings, abs=0.005)


# ---------------------------------------------------------------- inputs
def test_a_zipped_bag_runs_as_it_is(tmp_path, capsys, monkeypatch):
    import tempfile

    from objectmap.io import open_log

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    zipped = tmp_path / "moving.bag.zip"
    with zipfile.ZipFile(zipped, "w") as zf:
        zf.write(BAG, "moving/general_tracking_moving_head.bag")
    with open_log(zipped) as a, open_log(BAG) as b:
        assert a.scan_count() == 75
        pairs = list(zip(a, b, strict=True))
    assert all(x.stamp == y.stamp and np.array_equal(x.ranges, y.ranges, equal_nan=True) and x.odometry == y.odometry
               for x, y in pairs)
    assert main(["info", str(zipped)]) == 0
    assert "scans:         75" in capsys.readouterr().out
    out = tmp_path / "out"
    assert main(["run", str(zipped), "--out", str(out), "--quiet", "--set", "objects.enabled=false"]) == 0
    assert capsys.readouterr().out.startswith("75 scans")
    assert json.loads((out / "run.json").read_text())["input"]["path"] == str(zipped.resolve())
    assert list(scratch.iterdir()) == []  # the extracted bag is gone


def test_a_zip_without_one_bag_is_refused_by_name(tmp_path, capsys):
    empty = tmp_path / "notes.zip"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "x")
    assert main(["info", str(empty)]) == 2
    assert f"{empty}: expected exactly one .bag member, found none" in capsys.readouterr().err


def test_an_unrecognised_format_is_named(tmp_path, capsys):
    """A DP-SLAM log is text of Odometry/Laser lines: say so, not just 'no usable laser messages'."""
    lines = []
    for k in range(5):
        lines += [f"Odometry {0.1 * k:.3f} 0.000 0.000", "Laser 5 " + " ".join(["2.0"] * 5)]
    log = _carmen(tmp_path, "dpslam.log", lines)
    for argv in (["info", str(log)], ["run", str(log), "--out", str(tmp_path / "out"), "--quiet"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert str(log) in err and "line kinds not recognised: Odometry (5 lines from line 1), Laser (5 lines from line 2)" in err


def test_a_bag_without_type_definitions_still_reads(tmp_path):
    """The default typestore is built only for a bag that carries no definitions (ROS 1 bags always do)."""
    import shutil
    import sqlite3

    from objectmap.io import open_log

    bare = tmp_path / "bare"
    shutil.copytree(DATA / "general_tracking_moving_head_ros2", bare)
    with sqlite3.connect(next(bare.glob("*.db3"))) as db:
        db.execute("DELETE FROM message_definitions")
    with open_log(bare) as a, open_log(DATA / "general_tracking_moving_head_ros2") as b:
        pairs = list(zip(a, b, strict=True))
    assert len(pairs) == 75
    assert all(x.stamp == y.stamp and np.array_equal(x.ranges, y.ranges, equal_nan=True) and x.odometry == y.odometry
               for x, y in pairs)


def test_the_command_line_copies_of_library_constants_agree():
    """cli keeps two constants of its own so that --help and info need not import their modules."""
    from objectmap import cli, io
    from objectmap.config import SensorConfig

    assert cli.PHYSICAL_MAX_RANGE_M == SensorConfig().physical_max_range_m
    assert cli.FORMATS == io.FORMATS
