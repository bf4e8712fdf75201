"""Hardening, second round (issue 28): no output overwrites an input, runs lock their folder, one safe
loader for every file a user hands in, output that survives any terminal, and clear words for data
that runs but means nothing. One test (or a few) per class of the issue."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import pytest

from objectmap.cli import main
from objectmap.config import ConfigError, load_config
from objectmap.errors import EXIT_BAD_INPUT, EXIT_ENVIRONMENT, InputError, check_outputs_apart
from objectmap.runfolder import LOCK, RunFolderError, locked, read_run_json
from objectmap.userfile import MAX_DEPTH, ListOf, MapOf, Required, check, load_json_file, parse_json, parse_yaml
from test_hardening import log  # noqa: F401 - the fixture: the first 15 scans of the MIT CSAIL excerpt

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).parent.parent
PY = [sys.executable, "-m", "objectmap"]


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, log) -> Path:
    out = tmp_path_factory.mktemp("run") / "r"
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == 0
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


# ------------------------------------------------ no output over an input
@pytest.mark.parametrize("name", ["trajectory.tum", "run.json"])
def test_eval_json_over_a_file_of_the_run_is_refused_before_any_work(run_dir, capsys, name):
    before = _snapshot(run_dir)
    traj = str(run_dir / "trajectory.tum")
    assert main(["eval", "ate", traj, traj, "--json", str(run_dir / name)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert str(run_dir / name) in err and "reads" in err
    assert _snapshot(run_dir) == before
    assert main(["report", str(run_dir), "--out", str(run_dir / "map.pgm")]) == EXIT_BAD_INPUT
    assert _snapshot(run_dir) == before


def test_an_output_beside_the_inputs_is_fine(run_dir, tmp_path):
    assert main(["report", str(run_dir), "--out", str(tmp_path / "report.html")]) == 0
    assert (tmp_path / "report.html").stat().st_size > 0


def test_out_inside_the_input_bag_folder_or_holding_the_log_is_refused(tmp_path, log, capsys):
    bag = tmp_path / "bag"
    bag.mkdir()
    for p in (DATA / "general_tracking_moving_head_ros2").iterdir():
        (bag / p.name).write_bytes(p.read_bytes())
    assert main(["run", str(bag), "--out", str(bag / "out"), "--quiet"]) == EXIT_BAD_INPUT
    assert "is inside the log" in capsys.readouterr().err and not (bag / "out").exists()
    out = tmp_path / "r"
    out.mkdir()
    (out / "export.bag").write_bytes(log.read_bytes())  # a log named like a file the clean-up removes
    assert main(["run", str(out / "export.bag"), "--format", "carmen", "--out", str(out), "--quiet"]) == EXIT_BAD_INPUT
    assert "holds the log" in capsys.readouterr().err and (out / "export.bag").read_bytes() == log.read_bytes()


def test_check_outputs_apart_follows_symlinks_and_hard_links(tmp_path):
    src = tmp_path / "in.tum"
    src.write_text("x")
    (tmp_path / "link").symlink_to(src)
    os.link(src, tmp_path / "hard")
    for out in ("link", "hard"):
        with pytest.raises(InputError, match="in.tum"):
            check_outputs_apart([("--json file", tmp_path / out, "file")], [("trajectory", src, "file")])
    check_outputs_apart([("--json file", tmp_path / "other", "file")], [("trajectory", src, "file")])


# ------------------------------------------- a failed run keeps the library
def test_a_failed_rerun_keeps_the_category_library_in_its_out(tmp_path, log):
    out = tmp_path / "r"
    lib = out / "categories.json"
    assert main(["run", str(log), "--out", str(out), "--quiet", "--categories", str(lib)]) == 0
    saved = lib.read_bytes()
    bad = tmp_path / "bad.clf"
    bad.write_text(log.read_text() + "FLASER 3 1.0 nonsense\n")
    assert main(["run", str(bad), "--out", str(out), "--quiet", "--categories", str(lib)]) == EXIT_BAD_INPUT
    assert lib.read_bytes() == saved
    assert json.loads((out / "run.json").read_text())["status"] == "error"


def test_the_library_cannot_be_the_log(tmp_path, log, capsys):
    assert main(["run", str(log), "--out", str(tmp_path / "r"), "--categories", str(log)]) == EXIT_BAD_INPUT
    assert "category library" in capsys.readouterr().err


# ---------------------------------------------------------- the run lock
def test_a_second_writer_is_refused_naming_the_folder(tmp_path):
    with locked(tmp_path / "r"):
        code = subprocess.run([*PY, "run", str(DATA / "mit-csail-head.clf.gz"), "--out", str(tmp_path / "r"),
                               "--quiet"], env=_env(), capture_output=True, text=True, timeout=300)
        assert code.returncode == EXIT_BAD_INPUT
        assert f"{tmp_path / 'r'}: another run (process {os.getpid()}" in code.stderr
        assert (tmp_path / "r" / LOCK).read_text().startswith(f"process {os.getpid()}")
    assert not (tmp_path / "r").exists()  # released, and nothing was written


def test_a_stale_lock_is_taken_over_and_said(tmp_path, log, capsys):
    out = tmp_path / "r"
    out.mkdir()
    (out / LOCK).write_text("process 999999 on elsewhere, since 2026-01-01 00:00:00")
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "taking over the lock of process 999999" in err
    assert not (out / LOCK).exists()


def test_sweep_and_live_take_the_same_lock(tmp_path):
    from objectmap.sweep.plan import LOCK as SWEEP_LOCK
    from objectmap.sweep.runner import _locked
    from objectmap.sweep.spec import SweepError

    with _locked(tmp_path):
        code = subprocess.run([sys.executable, "-c", (
            "import sys; from pathlib import Path; from objectmap.sweep.runner import _locked\n"
            f"with _locked(Path({str(tmp_path)!r})): pass")], env=_env(), capture_output=True, text=True, timeout=60)
        assert "SweepError" in code.stderr and "another sweep" in code.stderr
        assert (tmp_path / SWEEP_LOCK).is_file()
    with pytest.raises(SweepError), locked(tmp_path, name=SWEEP_LOCK, what="sweep", error=SweepError):
        raise SweepError("inside")  # re-entrant in one process, and released on the way out
    live = (ROOT / "objectmap" / "live" / "cli.py").read_text()
    assert "with locked(args.out" in live


# ----------------------------------------------------------- safe loader
def test_deep_nesting_is_refused_in_every_format(tmp_path):
    deep_json = "[" * 5000 + "]" * 5000
    with pytest.raises(ValueError, match="nested more than"):
        parse_json(deep_json, "x.json", ValueError)
    with pytest.raises(ValueError, match="nested more than"):
        parse_yaml(deep_json, "x.yaml", ValueError)
    block = "a:\n" + "".join(" " * i + "- \n" for i in range(1, 2000))
    with pytest.raises(ValueError, match=r"x.yaml:\d+: .*nested more than"):
        parse_yaml(block, "x.yaml", ValueError)
    parse_yaml("[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1), "ok.yaml", ValueError)


@pytest.mark.parametrize("where", ["config", "set", "scenario", "sweep", "categories", "run.json"])
def test_no_recursion_error_from_any_file_a_user_hands_in(tmp_path, run_dir, where, capsys):
    deep = "[" * 3000 + "]" * 3000
    f = tmp_path / "deep"
    f.write_text(deep if where != "config" else f"sensor: {deep}\n")
    if where == "config":
        argv = ["config", "show", "--config", str(f)]
    elif where == "set":
        argv = ["config", "show", "--set", f"sensor.min_range_m={deep}"]
    elif where == "scenario":
        argv = ["simulate", str(f.rename(tmp_path / "s.yaml")), "--out", str(tmp_path / "sim")]
    elif where == "sweep":
        argv = ["sweep", str(f.rename(tmp_path / "w.yaml")), "--out", str(tmp_path / "sw"), "--dry-run"]
    elif where == "categories":
        argv = ["run", str(DATA / "mit-csail-head.clf.gz"), "--out", str(tmp_path / "o"), "--categories", str(f)]
    else:
        copy = tmp_path / "copy"
        copy.mkdir()
        for p in run_dir.iterdir():
            (copy / p.name).write_bytes(p.read_bytes())
        (copy / "run.json").write_text(deep)
        argv = ["report", str(copy), "--out", str(tmp_path / "r.html")]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "nested more than" in err or "expected" in err, err
    assert "Recursion" not in err


def test_run_json_field_types_are_checked_naming_the_field(tmp_path, run_dir):
    info = json.loads((run_dir / "run.json").read_text())
    for field, value, said in (("input", "a string", "input: expected null or an object"),
                               ("versions", ["1"], "versions: expected an object"),
                               ("realtime_factor", "fast", "realtime_factor: expected a finite number or null")):
        (tmp_path / "run.json").write_text(json.dumps({**info, field: value}))
        with pytest.raises(RunFolderError, match=said):
            read_run_json(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps(info).replace('"stage_seconds": {', '"stage_seconds": {"x": Infinity, '))
    with pytest.raises(RunFolderError, match="Infinity is not JSON"):
        read_run_json(tmp_path)


def test_schema_names_the_field_and_the_file():
    schema = {"a": Required(ListOf({"b": (int, None)})), "m": MapOf(float)}
    check({"a": [{"b": 1}, {"b": None}], "m": {"x": 1.5}}, schema, "f.json", ValueError)
    with pytest.raises(ValueError, match=r"f.json: a\[1\].b: expected an integer or null, got True"):
        check({"a": [{"b": 1}, {"b": True}]}, schema, "f.json", ValueError)
    with pytest.raises(ValueError, match="f.json: a: missing"):
        check({}, schema, "f.json", ValueError)
    with pytest.raises(ValueError, match="f.json: m.x: expected a finite number"):
        check({"a": [], "m": {"x": float("inf")}}, schema, "f.json", ValueError)


def test_files_are_bounded_in_size(tmp_path):
    big = tmp_path / "categories.json"
    big.write_text('{"format": "objectmap-categories", "pad": "' + "x" * (17 << 20) + '"}')
    assert main(["run", str(DATA / "mit-csail-head.clf.gz"), "--out", str(tmp_path / "o"),
                 "--categories", str(big)]) == EXIT_BAD_INPUT
    with pytest.raises(ValueError, match="at most 1,000"):
        load_json_file(big, ValueError, "thing", max_bytes=1000)


def test_a_set_of_true_on_a_number_is_refused():
    with pytest.raises(ConfigError, match="sensor.min_range_m: expected a number, got True"):
        load_config(None, ["sensor.min_range_m=true"])
    assert load_config(None, ["output.map=false"]).output.map is False  # a switch still takes it


# ---------------------------------------------------- terminal encodings
@pytest.mark.parametrize("argv", [["--help"], ["info", str(DATA / "mit-csail-head.clf.gz")], ["simulate", "--list"]])
def test_output_survives_an_ascii_terminal(argv):
    code = subprocess.run([*PY, *argv], env=_env(PYTHONIOENCODING="ascii", LANG="C", LC_ALL="C"),
                          capture_output=True, timeout=120)
    assert code.returncode == 0, code.stderr.decode(errors="replace")
    code.stdout.decode("ascii")  # every byte ASCII
    if argv[0] == "info":
        assert b" deg" in code.stdout


def test_eval_all_survives_an_ascii_terminal(tmp_path):
    sim = tmp_path / "sim"
    assert main(["simulate", "lab", "--out", str(sim), "--duration-s", "6"]) == 0
    assert main(["run", str(sim / "log.clf"), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    code = subprocess.run([*PY, "eval", "all", str(tmp_path / "r"), str(sim)], env=_env(PYTHONIOENCODING="ascii"),
                          capture_output=True, timeout=300)
    assert code.returncode == 0, code.stderr.decode(errors="replace")
    code.stdout.decode("ascii")


def test_a_log_name_that_is_not_utf8_reaches_the_report(tmp_path, log):
    name = os.fsdecode(b"log\xff.clf")
    (tmp_path / name).write_bytes(log.read_bytes())
    code = subprocess.run([*PY, "run", str(tmp_path / name), "--out", str(tmp_path / "r"), "--quiet"], env=_env(),
                          capture_output=True, timeout=300)
    assert code.returncode == 0, code.stderr
    info = subprocess.run([*PY, "info", str(tmp_path / name)], env=_env(), capture_output=True, timeout=120)
    assert info.returncode == 0 and b"log\\xff.clf" in info.stdout
    assert main(["report", str(tmp_path / "r")]) == 0
    assert "log\\xff.clf" in (tmp_path / "r" / "report.html").read_text(encoding="utf-8")


# ------------------------------------------------------------------ numba
def test_numba_without_a_writable_cache_compiles_in_memory(tmp_path):
    (tmp_path / "__pycache__").write_text("a file where the cache folder would go")
    (tmp_path / "cachehome").write_text("not a folder either")
    (tmp_path / "kmod.py").write_text(
        "from objectmap.compiled import njit_cached\n\n@njit_cached(nogil=True)\ndef plus(x):\n    return x + 1\n\n"
        "@njit_cached()\ndef twice(x):\n    return 2 * x\n")
    env = _env(XDG_CACHE_HOME=str(tmp_path / "cachehome"), HOME=str(tmp_path / "cachehome"))
    env.pop("NUMBA_CACHE_DIR", None)
    env["PYTHONPATH"] = str(tmp_path) + os.pathsep + env["PYTHONPATH"]
    code = subprocess.run([sys.executable, "-c", "import kmod; print(kmod.plus(1), kmod.twice(3))"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert code.returncode == 0, code.stderr
    assert code.stdout.split() == ["2", "6"]
    assert code.stderr.count("numba cannot cache") == 1  # one line, not one per kernel


def test_every_kernel_of_the_package_compiles_through_njit_cached():
    # A kernel decorated with numba's own cache=True would still fail where nothing is writable.
    root = Path(__file__).resolve().parents[1] / "objectmap"
    direct = [str(p.relative_to(root)) for p in root.rglob("*.py")
              if p.name != "compiled.py" and ("cache=True" in p.read_text(encoding="utf-8").replace("``cache=True``", "")
                                              or "from numba import njit" in p.read_text(encoding="utf-8"))]
    assert direct == []


# --------------------------------------------------------------- network
@pytest.mark.parametrize("speaks", [b"", b"HTTP/1.1 400 Bad Request\r\n\r\n"])
def test_a_scheduler_port_that_does_not_speak_dask_is_refused_in_time(speaks):
    pytest.importorskip("distributed")
    from objectmap.sweep.runner import _probe_scheduler
    from objectmap.sweep.spec import SweepError

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    held = []

    def accept():
        conn, _ = server.accept()
        held.append(conn)
        if speaks:
            conn.sendall(speaks)

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        with pytest.raises(SweepError, match=f"tcp://127.0.0.1:{port}: accepts connections but"):
            _probe_scheduler(f"tcp://127.0.0.1:{port}", 0.5)
    finally:
        t.join(2)
        for c in held:
            c.close()
        server.close()
    with pytest.raises(SweepError, match="cannot connect"):
        _probe_scheduler(f"127.0.0.1:{port}", 0.5)


# ------------------------------------------------------------------ sweep
def test_a_million_configurations_are_not_expanded_up_front(tmp_path):
    from objectmap.sweep.spec import load_sweep

    keys = ["objects.individuation.delta_I_m", "objects.tracking.delta_T_m", "slam.matcher.search_xy_m",
            "slam.matcher.search_theta_deg", "objects.tracking.delta_R_m", "grid.resolution_m"]
    values = {keys[0]: [0.3 + 0.01 * i for i in range(10)], keys[1]: [0.5 + 0.01 * i for i in range(10)],
              keys[2]: [0.2 + 0.01 * i for i in range(10)], keys[3]: [20 + i for i in range(10)],
              keys[4]: [0.005 + 0.001 * i for i in range(10)], keys[5]: [0.05 + 0.001 * i for i in range(10)]}
    spec = tmp_path / "w.yaml"
    spec.write_text(json.dumps({"datasets": [{"name": "d", "log": str(DATA / "mit-csail-head.clf.gz")}],
                                "grid": values}))
    sweep = load_sweep(spec, max_configurations=10**6)
    assert len(sweep.points) == 10**6
    last = sweep.points[10**6 - 1]
    assert dict(last.values) == {k: v[-1] for k, v in values.items()}
    assert sweep.config(sweep.datasets[0], last).grid.resolution_m == values[keys[5]][-1]


# ------------------------------------------------------- meaningless data
def test_all_readings_invalid_warns(tmp_path, log, capsys):
    lines = []
    for line in log.read_text().splitlines(keepends=True):
        p = line.split()
        if p and p[0] == "FLASER":
            n = int(p[1])
            p[2:2 + n] = ["nan"] * n
            line = " ".join(p) + "\n"
        lines.append(line)
    nan = tmp_path / "nan.clf"
    nan.write_text("".join(lines))
    assert main(["run", str(nan), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert "none of the 15 scans holds a valid reading" in capsys.readouterr().err
    assert any("valid reading" in w for w in json.loads((tmp_path / "r" / "run.json").read_text())["warnings"])


def test_most_matches_failed_warns():
    from types import SimpleNamespace

    from objectmap.run import _meaningless_data_warnings

    counts = SimpleNamespace(readings_static=10, readings_dynamic=0, readings_unlabelled=0, matches_failed=29)
    assert "29 of 29 scan matches failed" in _meaningless_data_warnings("x.bag", counts, 30)[0]
    assert _meaningless_data_warnings("x.bag", SimpleNamespace(**{**vars(counts), "matches_failed": 3}), 30) == []


# ------------------------------------------------------------------- live
def test_the_driver_says_when_the_link_drops_and_returns(tmp_path):
    from objectmap.io.sensors import make_driver
    from objectmap.io.sensors.emulate import FaultPlan, SickEmulator, load_scans

    scans = load_scans(DATA / "mit-csail-head.clf.gz")[:30]
    said: list[tuple[float, str]] = []
    link = tmp_path / "laser"
    with SickEmulator(scans, speed=0, faults=FaultPlan(reopens=((10, 0.4),)), link=link) as emu:
        driver = make_driver("sick", str(link), min_range=0.05, reconnect_max_s=0.2)
        driver.on_link = lambda text: said.append((driver.stats.disconnects + driver.stats.reconnects, text))
        driver.open()
        try:
            got = 0
            end = __import__("time").monotonic() + 20
            while got < len(scans) and __import__("time").monotonic() < end:
                got += driver.read(0.1) is not None
        finally:
            driver.close()
    assert emu.counts.reopens == 1
    texts = [t for _, t in said]
    assert any("disconnected" in t for t in texts) and any("reconnected after" in t for t in texts)
    assert said[0][0] == 1 and str(link) in texts[0]  # told when the count went up, not at the end


# ------------------------------------------------- tracebacks and unclear
def test_eval_ate_refuses_a_coordinate_whose_errors_overflow(tmp_path, capsys):
    huge = tmp_path / "huge.tum"
    huge.write_text("1.0 1e308 0 0 0 0 0 1\n2.0 -1e308 0 0 0 0 0 1\n3.0 0 1e308 0 0 0 0 1\n")
    assert main(["eval", "ate", str(huge), str(huge), "--json", str(tmp_path / "e.json")]) == EXIT_BAD_INPUT
    assert f"{huge}:1: position" in capsys.readouterr().err and not (tmp_path / "e.json").exists()


def test_eval_mot_sector_backwards_is_an_input_error(run_dir, capsys):
    assert main(["eval", "mot", str(run_dir), "--bag", str(DATA / "general_tracking_moving_head.bag"),
                 "--sector", "50", "-50"]) == EXIT_BAD_INPUT
    assert "--sector 50 -50: expected -180 <= MIN < MAX <= 180" in capsys.readouterr().err


def test_a_zip_bomb_is_refused_naming_the_zip_member(tmp_path, run_dir, capsys):
    bomb = tmp_path / "bomb.bag.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z, z.open("x.bag", "w") as f:
        for _ in range(30):
            f.write(b"\0" * (1 << 20))
    assert main(["eval", "mot", str(run_dir), "--bag", str(bomb)]) == EXIT_BAD_INPUT
    assert f"{bomb} (member x.bag): " in capsys.readouterr().err
    fake = tmp_path / "fake.bag.zip"
    with zipfile.ZipFile(fake, "w") as z:
        z.writestr("y.bag", b"#ROSBAG V2.0\n" + b"junk" * 100)
    assert main(["eval", "mot", str(run_dir), "--bag", str(fake)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{fake} (member y.bag): " in err and "objectmap-bag-" not in err


def test_a_broken_ros2_metadata_is_one_line_naming_the_field(tmp_path, capsys):
    bag = tmp_path / "b"
    bag.mkdir()
    for p in (DATA / "general_tracking_moving_head_ros2").iterdir():
        (bag / p.name).write_bytes(p.read_bytes())
    for text, said in (("a: [\n", "metadata.yaml:2: not valid YAML"),
                       ("foo: 1\n", "metadata.yaml: rosbag2_bagfile_information: missing"),
                       ("rosbag2_bagfile_information: {version: x, storage_identifier: s, relative_file_paths: []}\n",
                        "rosbag2_bagfile_information.version: expected an integer")):
        (bag / "metadata.yaml").write_text(text)
        assert main(["info", str(bag)]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1, err


def test_out_a_dangling_symlink_says_so(tmp_path, log, capsys):
    (tmp_path / "out").symlink_to(tmp_path / "nowhere")
    assert main(["run", str(log), "--out", str(tmp_path / "out")]) == EXIT_ENVIRONMENT
    assert "symbolic link to" in capsys.readouterr().err


def test_a_full_disk_while_committing_names_the_file(tmp_path):
    from objectmap.runfolder.writer import TracksWriter

    w = TracksWriter(tmp_path / "tracks.jsonl")
    w._fh.close()
    w._fh = open("/dev/full", "w")  # noqa: SIM115 - writes fail with ENOSPC
    w._fh.write("x" * 100)
    with pytest.raises(OSError) as info:
        w.commit()
    assert info.value.filename == str(tmp_path / "tracks.jsonl")


def test_eval_all_says_why_an_objects_off_run_cannot_be_scored_and_refuses_a_bad_run_json(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert main(["simulate", "lab", "--out", str(sim), "--duration-s", "4"]) == 0
    off = tmp_path / "off"
    assert main(["run", str(sim / "log.clf"), "--out", str(off), "--quiet", "--set", "objects.enabled=false"]) == 0
    capsys.readouterr()
    assert main(["eval", "all", str(off), str(sim)]) == EXIT_BAD_INPUT
    assert "objects.enabled=false" in capsys.readouterr().err
    (off / "run.json").write_text("{not json")
    assert main(["eval", "all", str(off), str(sim)]) == EXIT_BAD_INPUT
    assert f"{off / 'run.json'}: line 1: not valid JSON" in capsys.readouterr().err
