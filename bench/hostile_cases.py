"""The cases of bench.hostile_inputs: tiny bad inputs generated under a work
folder, one folder per case, and the command each is given to. None repeats a
case issue 28 names; several repeat one of issue 16 (the first round) on
purpose, as regressions."""

from __future__ import annotations

import gzip
import html
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bench.common import REPO, TESTS_DATA

__all__ = ["Case", "build_cases"]


@dataclass
class Case:
    name: str
    folder: Path  # the case's own inputs; the command runs here
    args: list[str]
    names: tuple[str, ...] = ()  # a failure's message must mention one of these
    out: Path | None = None  # where the command writes: searched for temporary files and loose JSON
    written: Path | None = field(default=None)  # excluded from the "input changed" check (default: out)
    inputs_are_out: bool = False  # the command is pointed at writing over its inputs: check them all
    codes: tuple[int, ...] = (0, 1, 2)
    sigint_after: float | None = None
    as_nobody: bool = False  # run as uid 65534, for permissions root would ignore
    check: Callable[[], list[str]] | None = None
    note: Callable[[], str] | None = None  # what a clean exit 0 did with the bad input, measured afterwards

    def written_path(self) -> Path | None:
        if self.inputs_are_out:
            return None
        return self.written or self.out


class _Cases:
    """Collects the cases, each with a fresh folder under the work folder."""

    def __init__(self, work: Path, small: Path, run_dir: Path):
        self.work, self.small, self.run_dir, self.cases = work, small, run_dir, []

    def folder(self, name: str) -> Path:
        d = self.work / name
        d.mkdir(parents=True)
        return d

    def add(self, name: str, args: list[str], names: tuple[str, ...] = (), **kw) -> None:
        self.cases.append(Case(name, self.work / name, [str(a) for a in args], names, **kw))

    def run(self, name: str, log: Path, *extra, names: tuple[str, ...] = (), **kw) -> None:
        """``objectmap run LOG --out FOLDER/out --quiet ...``; the folder must exist."""
        out = self.work / name / "out"
        self.add(name, ["run", log, "--out", out, "--quiet", *extra], names or (log.name,), out=out, **kw)

    def run_copy(self, name: str) -> Path:
        """A copy of the base run's folder in a new case folder."""
        dst = self.folder(name) / "run"
        shutil.copytree(self.run_dir, dst)
        return dst


def _flaser(small: Path) -> tuple[list[str], list[list[str]]]:
    """small.clf as its comment lines and its FLASER lines split into fields."""
    lines = small.read_text().splitlines()
    return [ln for ln in lines if ln.startswith("#")], [ln.split() for ln in lines if ln.startswith("FLASER")]


def _write_log(path: Path, comments: list[str], rows: list[list[str]]) -> Path:
    path.write_text("\n".join(comments + [" ".join(r) for r in rows]) + "\n")
    return path


def _carmen(c: _Cases) -> None:
    comments, rows = _flaser(c.small)
    n = int(rows[0][1])  # beams; then x y θ, odometry x y θ, stamp, host, logger stamp

    def edited(name: str, edit: Callable[[int, list[str]], list[str]]) -> Path:
        return _write_log(c.folder(name) / f"{name}.clf", comments, [edit(i, list(r)) for i, r in enumerate(rows)])

    def ranges(value: str) -> Callable[[int, list[str]], list[str]]:
        return lambda i, r: r[:2] + [value] * n + r[2 + n:] if 10 <= i < 20 else r

    gz = gzip.compress(c.small.read_bytes())
    (c.folder("gzip_truncated") / "t.clf.gz").write_bytes(gz[: len(gz) * 6 // 10])
    c.run("gzip_truncated", c.work / "gzip_truncated" / "t.clf.gz")
    (c.folder("gzip_trailing_garbage") / "g.clf.gz").write_bytes(gz + b"\x00garbage after the stream\n" * 4)
    c.run("gzip_trailing_garbage", c.work / "gzip_trailing_garbage" / "g.clf.gz")
    (c.folder("gzip_named_clf") / "z.clf").write_bytes(gz)
    c.run("gzip_named_clf", c.work / "gzip_named_clf" / "z.clf")
    big = ["FLASER", "1000000"] + ["5.00"] * 1_000_000 + rows[0][2 + n:]
    _write_log(c.folder("beams_1e6") / "b.clf", comments, [big, big])
    c.run("beams_1e6", c.work / "beams_1e6" / "b.clf")
    for name, value in (("ranges_negative", "-3.5"), ("ranges_nan", "nan"), ("ranges_inf", "inf")):
        c.run(name, edited(name, ranges(value)))

    def jump(i: int, r: list[str]) -> list[str]:
        if i >= 20:
            for k in (2 + n, 3 + n, 5 + n, 6 + n):
                r[k] = f"{float(r[k]) + 1000.0:.6f}"
        return r
    c.run("odometry_jump_1km", edited("odometry_jump_1km", jump))
    c.run("stamps_backwards", _write_log(c.folder("stamps_backwards") / "s.clf", comments, rows[::-1]))
    c.run("stamps_all_equal", edited("stamps_all_equal",
                                     lambda i, r: r[:8 + n] + [rows[0][8 + n], r[9 + n], rows[0][10 + n]]))
    (c.folder("crlf_line_ends") / "w.clf").write_bytes(c.small.read_bytes().replace(b"\n", b"\r\n"))
    c.run("crlf_line_ends", c.work / "crlf_line_ends" / "w.clf")
    (c.folder("utf8_bom") / "bom.clf").write_bytes(b"\xef\xbb\xbf" + c.small.read_bytes())
    c.run("utf8_bom", c.work / "utf8_bom" / "bom.clf")
    (c.folder("empty_log") / "empty.clf").write_bytes(b"")
    c.run("empty_log", c.work / "empty_log" / "empty.clf")
    (c.folder("comments_only") / "c.clf").write_text("\n".join(comments) + "\n")
    c.run("comments_only", c.work / "comments_only" / "c.clf")
    (c.folder("directory_as_log") / "logdir.clf").mkdir()
    c.run("directory_as_log", c.work / "directory_as_log" / "logdir.clf")
    c.folder("format_rosbag_on_carmen")
    c.run("format_rosbag_on_carmen", c.small, "--format", "rosbag", names=(c.small.name, "rosbag"))


def _bags(c: _Cases) -> None:
    bag = TESTS_DATA / "general_tracking_moving_head.bag"
    c.folder("bag_wrong_scan_topic")
    c.run("bag_wrong_scan_topic", bag, "--scan-topic", "/nope", names=("/nope",))
    c.folder("bag_wrong_odom_topic")
    c.run("bag_wrong_odom_topic", bag, "--odom-topic", "/nope", names=("/nope",))
    data = bag.read_bytes()
    (c.folder("bag_truncated") / "cut.bag").write_bytes(data[: len(data) // 2])
    c.run("bag_truncated", c.work / "bag_truncated" / "cut.bag")
    c.folder("info_bag_as_carmen")
    c.add("info_bag_as_carmen", ["info", bag, "--format", "carmen"], (bag.name,))


def _settings(c: _Cases) -> None:
    sets = {
        "set_unknown_key": ("grid.no_such_key=1", "grid.no_such_key"),
        "set_wrong_type": ("grid.resolution_m=abc", "grid.resolution_m"),
        "set_list_for_number": ("grid.resolution_m=[0.05, 0.1]", "grid.resolution_m"),
        "set_overflowing_float": ("slam.matcher.search_xy_m=1.0e+400", "slam.matcher.search_xy_m"),
        "set_huge_integer": ("objects.tracking.missing_frames_tolerated=" + "9" * 40,
                             "objects.tracking.missing_frames_tolerated"),
        "set_negative_resolution": ("grid.resolution_m=-0.05", "grid.resolution_m"),
        "set_without_equals": ("grid.resolution_m", "grid.resolution_m"),
        "set_section_to_scalar": ("grid=1", "grid"),
        "set_mapping_for_number": ("grid.resolution_m={a: 1}", "grid.resolution_m"),
    }
    for name, (value, field_name) in sets.items():
        c.folder(name)
        c.add(name, ["config", "show", "--set", value], (field_name, "--set"))
    base = (REPO / "configs" / "default.yaml").read_text()
    files = {
        "config_tab_indent": base.replace("  resolution_m:", "\tresolution_m:").encode(),
        "config_yaml_anchors": b"grid: &g\n  resolution_m: 0.1\nexperimental:\n  <<: *g\n",
        "config_not_utf8": base.encode().replace(b"sensor:", b"# caf\xe9\nsensor:", 1),
        "config_10_mb": (base + "# " + "x" * 10_000_000 + "\n").encode(),
        # just under objectmap.userfile.MAX_BYTES (16 MiB), the bound every file a user hands in is read to
        "config_16_mb_under_bound": (base + "# " + "x" * ((16 << 20) - len(base.encode()) - 4) + "\n").encode(),
        "config_empty": b"",
        "config_a_list": b"- grid\n- sensor\n",
    }
    for name, data in files.items():
        path = c.folder(name) / "c.yaml"
        path.write_bytes(data)
        c.add(name, ["config", "show", "--config", path], ("c.yaml",))
    c.folder("config_is_directory")
    c.add("config_is_directory", ["config", "show", "--config", c.work / "config_is_directory"],
          ("config_is_directory",))


def _outs(c: _Cases) -> None:
    f = c.folder("out_is_a_file") / "afile"
    f.write_text("keep me\n")
    c.add("out_is_a_file", ["run", c.small, "--out", f, "--quiet"], ("afile",), out=f, inputs_are_out=True)
    c.folder("out_under_proc")
    c.add("out_under_proc", ["run", c.small, "--out", "/proc/objectmap-out", "--quiet"], ("/proc/objectmap-out",))
    ro = c.folder("out_read_only") / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    c.add("out_read_only", ["simulate", "lab", "--duration-s", "2", "--out", ro / "sim"], ("ro/sim", "ro"),
          out=ro, as_nobody=True)
    d = c.folder("out_is_input_folder")
    shutil.copy(c.small, d / "small.clf")
    c.add("out_is_input_folder", ["run", d / "small.clf", "--out", d, "--quiet"], ("out_is_input_folder",),
          out=d, inputs_are_out=True)
    prev = c.run_copy("out_is_from_folder")
    c.add("out_is_from_folder", ["run", c.small, "--from", prev, "--out", prev, "--quiet"], ("run",),
          out=prev, inputs_are_out=True)
    prev = c.run_copy("report_out_is_run_json")
    c.add("report_out_is_run_json", ["report", prev, "--out", prev / "run.json"], ("run.json",),
          out=prev, inputs_are_out=True)
    prev = c.run_copy("export_out_is_trajectory")
    c.add("export_out_is_trajectory", ["export", prev, "--format", "mcap", "--out", prev / "trajectory.tum"],
          ("trajectory.tum",), out=prev, inputs_are_out=True)


def _run_folders(c: _Cases) -> None:
    empty = c.folder("report_empty_folder")
    c.add("report_empty_folder", ["report", empty], ("report_empty_folder",), out=empty)
    d = c.folder("eval_all_empty_folders")
    (d / "run").mkdir()
    (d / "truth").mkdir()
    c.add("eval_all_empty_folders", ["eval", "all", d / "run", d / "truth"], ("run", "truth"), out=d / "run")
    run = c.run_copy("report_truncated_tracks")
    data = (run / "tracks.jsonl").read_bytes()
    (run / "tracks.jsonl").write_bytes(data[: len(data) // 2])
    c.add("report_truncated_tracks", ["report", run], ("tracks.jsonl",), out=run)
    run = c.run_copy("export_truncated_tracks")
    (run / "tracks.jsonl").write_bytes((run / "tracks.jsonl").read_bytes()[:1000])
    c.add("export_truncated_tracks", ["export", run, "--format", "mcap", "--out", run.parent / "x.mcap"],
          ("tracks.jsonl",), out=run.parent)
    run = c.run_copy("report_run_json_nan")
    text = (run / "run.json").read_text()
    (run / "run.json").write_text(text.replace('"wall": ', '"wall": NaN, "_was": ', 1))
    c.add("report_run_json_nan", ["report", run], ("run.json",), out=run)
    # the edits below keep each file's size and time, so the run's file record passes and the reader's own checks are tried
    run = c.run_copy("report_map_yaml_outside")
    shutil.copy(run / "map.pgm", run.parent / "m.pgm")
    _same_size(run / "map.yaml", lambda b: b.replace(b"image: map.pgm", b"image: ../m.pgm")
               .replace(b"free_thresh: 0.196", b"free_thresh: .196"))
    c.add("report_map_yaml_outside", ["report", run], ("map.yaml", "m.pgm"), out=run,
          note=_page_names(run, "m.pgm"))
    run = c.run_copy("report_map_pgm_wrong_size")
    _same_size(run / "map.pgm", lambda b: b.replace(b"\n206 346\n", b"\n207 346\n", 1))
    c.add("report_map_pgm_wrong_size", ["report", run], ("map.pgm",), out=run, note=_page_names(run, "map.pgm"))
    run = c.run_copy("report_tracks_garbled_line")
    _same_size(run / "tracks.jsonl", lambda b: b"\n".join(
        ln if i != 10 else b"x" * len(ln) for i, ln in enumerate(b.split(b"\n"))))
    c.add("report_tracks_garbled_line", ["report", run], ("tracks.jsonl",), out=run,
          note=_page_names(run, "tracks.jsonl:"))
    run = c.run_copy("eval_labels_truth_is_run")
    c.add("eval_labels_truth_is_run", ["eval", "labels", run, run], ("truth", "run"))


def _page_names(run: Path, needle: str) -> Callable[[], str]:
    """Whether the report page mentions the damaged file, since the terminal may not."""
    def note() -> str:
        page = run / "report.html"
        if not page.exists():
            return ""
        text = html.unescape(page.read_text(errors="replace"))
        at = text.find(needle)
        return f"report.html says: {text[at:at + 90]!r}" if at >= 0 else f"report.html never mentions {needle}"
    return note


def _same_size(path: Path, edit: Callable[[bytes], bytes]) -> None:
    """Edit ``path`` keeping its size (padded with a YAML/PGM-safe comment) and its modification time."""
    st, data = path.stat(), path.read_bytes()
    new = edit(data)
    if new == data or len(new) > len(data):
        raise RuntimeError(f"{path}: the edit changed nothing or grew the file")
    if len(new) < len(data):  # only map.yaml is shortened: a trailing comment pads it back
        new = new.rstrip(b"\n") + b"\n#" + b"-" * (len(data) - len(new) - 3) + b"\n"
    path.write_bytes(new)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def _tum(path: Path, rows: list[tuple]) -> Path:
    path.write_text("".join(" ".join(str(v) for v in r) + "\n" for r in rows))
    return path


def _trajectories(c: _Cases) -> None:
    rows = [tuple(ln.split()) for ln in (c.run_dir / "trajectory.tum").read_text().splitlines()]
    d = c.folder("ate_one_row")
    c.add("ate_one_row", ["eval", "ate", _tum(d / "a.tum", rows[:1]), _tum(d / "b.tum", rows[:1])], ("a.tum", "b.tum"))
    d = c.folder("ate_unequal_stamps")
    shifted = [(f"{float(r[0]) + 0.1:.6f}",) + r[1:] for r in rows]
    c.add("ate_unequal_stamps", ["eval", "ate", _tum(d / "a.tum", rows), _tum(d / "b.tum", shifted)],
          ("a.tum", "b.tum", "stamp"))
    d = c.folder("ate_text_in_numbers")
    bad = rows[:5] + [(rows[5][0], "x1.0") + rows[5][2:]] + rows[6:]
    c.add("ate_text_in_numbers", ["eval", "ate", _tum(d / "a.tum", bad), _tum(d / "b.tum", rows)], ("a.tum",))
    d = c.folder("ate_tolerance_nan")
    c.add("ate_tolerance_nan", ["eval", "ate", _tum(d / "a.tum", rows), _tum(d / "b.tum", rows),
                                "--tolerance-s", "nan"], ("--tolerance-s", "tolerance"))
    d = c.folder("relations_no_overlap")
    far = [(f"{float(r[0]) + 1e5:.6f}",) + r[1:] for r in rows]
    c.add("relations_no_overlap", ["eval", "relations", _tum(d / "a.tum", far), TESTS_DATA / "mit-csail-head.relations"],
          ("a.tum", "mit-csail-head.relations"))
    d = c.folder("relations_three_columns")
    (d / "r.relations").write_text("1134864629.895182 1134864630.105179 0.1\n")
    c.add("relations_three_columns", ["eval", "relations", c.run_dir / "trajectory.tum", d / "r.relations"],
          ("r.relations",))


def _simulate_and_state(c: _Cases) -> None:
    for name, extra, names in (("simulate_unknown_scenario", ["no_such_world"], ("no_such_world",)),
                               ("simulate_seed_negative", ["lab", "--seed", "-1"], ("--seed", "seed")),
                               ("simulate_seed_2_to_70", ["lab", "--seed", str(2 ** 70)], ("--seed", "seed")),
                               ("simulate_duration_zero", ["lab", "--duration-s", "0"], ("--duration-s", "duration"))):
        out = c.folder(name) / "sim"
        c.add(name, ["simulate", *extra, "--out", out], names, out=out)
    scen = c.folder("simulate_scenario_empty_file") / "s.yaml"
    scen.write_text("")
    c.add("simulate_scenario_empty_file", ["simulate", scen, "--out", scen.parent / "sim"], ("s.yaml",),
          out=scen.parent / "sim")
    (c.folder("from_folder_without_state") / "prev").mkdir()
    c.run("from_folder_without_state", c.small, "--from", c.work / "from_folder_without_state" / "prev",
          names=("prev",))
    prev = c.run_copy("from_state_other_version")
    state = json.loads((prev / "state.json").read_text())
    state["version"] = 99
    (prev / "state.json").write_text(json.dumps(state))
    c.run("from_state_other_version", c.small, "--from", prev, names=("state.json", "version"))
    prev = c.run_copy("from_state_npz_truncated")
    npz = (prev / "state.npz").read_bytes()
    (prev / "state.npz").write_bytes(npz[: len(npz) // 2])
    c.run("from_state_npz_truncated", c.small, "--from", prev, names=("state.npz",))
    prev = c.run_copy("from_initial_pose_nan")
    c.run("from_initial_pose_nan", c.small, "--from", prev, "--initial-pose", "nan", "0", "0",
          names=("--initial-pose", "initial"))


def _libraries_and_sweeps(c: _Cases) -> None:
    for name, text in (("categories_empty_file", ""), ("categories_json_list", "[1, 2, 3]\n"),
                       ("categories_nan", '{"epsilon_m": NaN, "delta_C": 0.33, "categories": []}\n')):
        lib = c.folder(name) / "lib.json"
        lib.write_text(text)
        c.run(name, c.small, "--categories", lib, names=("lib.json",), written=c.work / name / "out")
    dataset = f"  - {{name: s, log: {c.small}}}\n"
    specs = {
        "sweep_zero_datasets": "datasets: []\n",
        "sweep_grid_empty_list": "datasets:\n" + dataset + "grid:\n  grid.resolution_m: []\n",
        "sweep_base_is_itself": "base:\n  config: spec.yaml\ndatasets:\n" + dataset,
        "sweep_zip_unequal": "datasets:\n" + dataset + "zip:\n  grid.resolution_m: [0.05, 0.1]\n"
                             "  objects.tracking.delta_T_m: [1.0]\n",
    }
    for name, text in specs.items():
        spec = c.folder(name) / "spec.yaml"
        spec.write_text(text)
        c.add(name, ["sweep", spec, "--out", spec.parent / "out", "--dry-run", "--quiet"], ("spec.yaml",),
              out=spec.parent / "out")


def _devices_and_signals(c: _Cases) -> None:
    out = c.folder("live_port_missing") / "out"
    c.add("live_port_missing", ["live", "--sensor", "sick", "--port", "/dev/ttyNOPE0", "--out", out,
                                "--max-scans", "5"], ("/dev/ttyNOPE0",), out=out)
    port = c.folder("live_port_regular_file") / "port"
    port.write_text("not a tty\n")
    c.add("live_port_regular_file", ["live", "--sensor", "hokuyo", "--port", port, "--out", port.parent / "out",
                                     "--max-scans", "5", "--duration", "10"], ("port",), out=port.parent / "out")
    c.folder("emulate_fault_probability_2")
    c.add("emulate_fault_probability_2", ["emulate", "--sensor", "sick", c.small, "--rate", "0",
                                          "--faults", "garbage=2"], ("--faults", "garbage"))
    log = TESTS_DATA / "mit-csail-head.clf.gz"
    for name, after in (("sigint_run_at_2s", 2.0), ("sigint_run_at_8s", 8.0)):
        out = c.folder(name) / "out"
        c.add(name, ["run", log, "--out", out, "--quiet"], (), out=out, codes=(130, 2), sigint_after=after,
              check=_no_partial_outputs(out))


def _no_partial_outputs(out: Path) -> Callable[[], list[str]]:
    """An interrupted run may leave a folder, but not a run.json saying ok."""
    def check() -> list[str]:
        rj = out / "run.json"
        if rj.exists() and json.loads(rj.read_text()).get("status") == "ok":
            return ["run.json says ok after an interrupt"]
        return []
    return check


def build_cases(work: Path, env: dict[str, str]) -> list[Case]:
    """Empty ``work``, make the shared inputs (a 40-scan log and one run of it), then every case."""
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    work.chmod(0o755)  # the read-only case runs as another user, who must reach its folder
    small = work / "small.clf"
    with gzip.open(TESTS_DATA / "mit-csail-head.clf.gz", "rt") as f:
        small.write_text("".join(f.readlines()[:43]))
    run_dir = work / "base-run"
    subprocess.run([sys.executable, "-m", "objectmap", "run", str(small), "--out", str(run_dir), "--quiet"],
                   env=env, check=True, capture_output=True)
    c = _Cases(work, small, run_dir)
    for group in (_carmen, _bags, _settings, _outs, _run_folders, _trajectories, _simulate_and_state,
                  _libraries_and_sweeps, _devices_and_signals):
        group(c)
    return c.cases
