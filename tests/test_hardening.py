"""Bad input and a hostile environment (issue 16): one line, the right exit status, nothing mixed or left behind.

Exit statuses: 2 bad input, 1 the environment refused (permission, disk
full, a file where a folder should be), 130 interrupted.
"""

from __future__ import annotations

import errno
import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from objectmap.cli import main
from objectmap.config import ConfigError, load_config
from objectmap.errors import EXIT_BAD_INPUT, EXIT_ENVIRONMENT, InputError
from objectmap.io.errors import LogError

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).parent.parent


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    """The first 15 scans of the vendored MIT CSAIL excerpt."""
    lines, n = [], 0
    with gzip.open(DATA / "mit-csail-head.clf.gz", "rt") as fh:
        for line in fh:
            if line.startswith("FLASER"):
                n += 1
                if n > 15:
                    break
            lines.append(line)
    path = tmp_path_factory.mktemp("log") / "log.clf"
    path.write_text("".join(lines))
    return path


@pytest.fixture(scope="module")
def run_dir(log, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == 0
    return out


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert err.count("\n") == 0, err
    assert err.startswith("objectmap: error: ")
    return err


def test_errors_are_one_hierarchy():
    from objectmap.eval.runfiles import RunFileError
    from objectmap.sim.scenario import ScenarioError
    from objectmap.viz.run_folder import RunFolderError

    for cls in (ConfigError, LogError, RunFileError, RunFolderError, ScenarioError):
        assert issubclass(cls, InputError), cls
    assert RunFileError is RunFolderError  # one error type for run folders


# ------------------------------------------------------------ --out, environment
@pytest.mark.parametrize("where", ["file", "under_file", "devnull"])
def test_out_that_cannot_be_a_folder_exits_1_naming_it(log, tmp_path, capsys, where):
    afile = tmp_path / "afile"
    afile.write_text("mine\n")
    out = {"file": afile, "under_file": afile / "x", "devnull": Path(os.devnull)}[where]
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == EXIT_ENVIRONMENT
    err = _one_line_error(capsys)
    assert str(afile if where != "devnull" else out) in err
    assert afile.read_text() == "mine\n"


def test_empty_out_is_an_error_and_writes_nothing(log, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "config.yaml").write_text("mine\n")
    assert main(["run", str(log), "--out", "", "--quiet"]) == EXIT_BAD_INPUT
    assert "empty" in _one_line_error(capsys)
    assert sorted(os.listdir(tmp_path)) == ["config.yaml"]
    assert (tmp_path / "config.yaml").read_text() == "mine\n"


def test_non_empty_folder_that_is_not_a_run_is_refused(log, tmp_path, capsys):
    (tmp_path / "config.yaml").write_text("mine\n")
    assert main(["run", str(log), "--out", str(tmp_path), "--quiet"]) == EXIT_BAD_INPUT
    assert "not a run folder" in _one_line_error(capsys)
    assert (tmp_path / "config.yaml").read_text() == "mine\n"


def test_permission_denied_exits_1_with_the_path(log, tmp_path, capsys, monkeypatch):
    # Tests may run as root, who may write anywhere: the refusal is simulated.
    import objectmap.io.atomic as atomic

    def refuse(path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(atomic, "temp_sibling", refuse)
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_ENVIRONMENT
    err = _one_line_error(capsys)
    assert "Permission denied" in err and str(tmp_path / "o") in err


def test_disk_full_mid_stream_exits_1_and_leaves_no_temp_file(log, tmp_path, capsys, monkeypatch):
    from objectmap import run

    calls = {"n": 0}
    real = run.TracksWriter.write

    def full(self, result):
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, result)

    monkeypatch.setattr(run.TracksWriter, "write", full)
    out = tmp_path / "o"
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == EXIT_ENVIRONMENT
    err = _one_line_error(capsys)
    assert "tracks.jsonl" in err and "No space left" in err
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
    assert json.loads((out / "run.json").read_text())["status"] == "error"


def test_tracks_writer_abort_after_a_failed_flush_removes_its_temp_file(tmp_path):
    from objectmap.runfolder.writer import TracksWriter

    w = TracksWriter(tmp_path / "tracks.jsonl")

    class Full:
        def close(self):
            raise OSError(errno.ENOSPC, "No space left on device")

    real, w._fh = w._fh, Full()
    w.abort()  # must not raise
    real.close()
    assert os.listdir(tmp_path) == []


def test_file_size_limit_names_the_file(log, tmp_path):
    # ulimit -f in a child: Python ignores SIGXFSZ, so the write fails with EFBIG.
    code = (f"import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
            f"from objectmap.cli import main; sys.exit(main(['run', {str(log)!r}, '--out', {str(tmp_path / 'o')!r}, '--quiet']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert p.returncode == EXIT_ENVIRONMENT, p.stderr
    assert "Traceback" not in p.stderr and "File too large" in p.stderr and str(tmp_path / "o") in p.stderr


def test_report_and_export_check_their_output_first(run_dir, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["report", str(run_dir), "--out", str(afile / "r.html")]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)
    assert main(["export", str(run_dir), "--format", "mcap", "--out", str(afile / "e.mcap")]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)


def test_eval_outputs_and_bad_trajectories(run_dir, tmp_path, capsys):
    traj = run_dir / "trajectory.tum"
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["eval", "ate", str(traj), str(traj), "--json", str(afile / "x.json")]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)
    assert main(["eval", "all", str(run_dir), str(run_dir), "--csv", str(afile / "x.csv")]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)
    short = tmp_path / "short.tum"
    short.write_text("".join(traj.read_text().splitlines(keepends=True)[:3]))
    assert main(["eval", "ate", str(short), str(short)]) == EXIT_BAD_INPUT
    assert "1 m" in _one_line_error(capsys)
    moved = tmp_path / "moved.tum"
    moved.write_text("".join(f"{float(l.split()[0]) + 1000} {' '.join(l.split()[1:])}\n"
                             for l in traj.read_text().splitlines() if l and not l.startswith("#")))
    assert main(["eval", "ate", str(traj), str(moved)]) == EXIT_BAD_INPUT
    _one_line_error(capsys)


def test_simulate_and_live_arguments(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["simulate", "lab", "--out", str(afile), "--duration-s", "2"]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)
    for duration in ("inf", "nan", "1e7", "-1"):
        assert main(["simulate", "lab", "--out", str(tmp_path / "s"), "--duration-s", duration]) == EXIT_BAD_INPUT
        _one_line_error(capsys)
    assert not (tmp_path / "s").exists()
    live = ["live", "--sensor", "sick", "--out", str(tmp_path / "lv")]
    assert main(live + ["--port", "bogus://x", "--max-scans", "1"]) == EXIT_BAD_INPUT
    assert "bogus://x" in _one_line_error(capsys)
    assert main(live + ["--port", os.devnull, "--duration", "-1"]) == EXIT_BAD_INPUT
    assert "--duration" in _one_line_error(capsys)
    assert main(live + ["--port", os.devnull, "--max-scans", "0"]) == EXIT_BAD_INPUT
    assert "--max-scans" in _one_line_error(capsys)
    assert main(["live", "--sensor", "sick", "--out", str(afile), "--port", "bogus://x"]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)


# ------------------------------------------------------------------ the input log
def test_fifo_and_devices_are_refused_without_reading(tmp_path, capsys):
    fifo = tmp_path / "ff"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/zero")):
        assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet", "--format", "carmen"]) == EXIT_BAD_INPUT
        assert "not a log file" in _one_line_error(capsys)
        assert main(["info", str(path), "--format", "carmen"]) == EXIT_BAD_INPUT
        _one_line_error(capsys)


def test_unreadable_log_is_reported_by_the_reader(tmp_path, capsys, monkeypatch):
    import objectmap.io.inputs as rf

    log = tmp_path / "x.clf"
    log.write_text("FLASER 1 1.0 0 0 0 0 0 0 1.0 host 1.0\n")
    real_open = open

    def deny(path, *a, **k):
        if str(path) == str(log):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(rf, "open", deny, raising=False)
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_BAD_INPUT
    assert "Permission denied" in _one_line_error(capsys)


def test_a_log_whose_every_scan_is_dropped_is_a_clean_error(tmp_path, capsys):
    log = tmp_path / "bad.clf"
    log.write_text("FLASER 3 1.0 1.0\nFLASER 3 1.0 x 1.0 0 0 0 0 0 0 1.0 host 1.0\n")
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet", "--skip-bad-lines"]) == EXIT_BAD_INPUT
    assert "2 bad lines were skipped" in _one_line_error(capsys)


def test_bag_whose_scan_topic_has_no_messages_is_a_clean_error(tmp_path, capsys):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "empty.bag"
    with Writer(bag) as w:
        w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=get_typestore(Stores.ROS1_NOETIC))
    out = tmp_path / "o"
    assert main(["run", str(bag), "--out", str(out), "--quiet"]) == EXIT_BAD_INPUT
    assert "holds no usable scans" in _one_line_error(capsys)
    assert json.loads((out / "run.json").read_text())["status"] == "error"


def test_categories_file_binary_or_unwritable(log, tmp_path, capsys):
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\x00\x01\xff\xfe binary")
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet", "--categories", str(binary)]) == EXIT_BAD_INPUT
    assert str(binary) in _one_line_error(capsys)
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["run", str(log), "--out", str(tmp_path / "o2"), "--quiet",
                 "--categories", str(afile / "cat.json")]) == EXIT_ENVIRONMENT
    _one_line_error(capsys)
    assert not (tmp_path / "o2").exists()  # refused before the run


# ------------------------------------------------------------------------ config
@pytest.mark.parametrize("override", [
    "sensor.max_range_m=.inf", "sensor.min_range_m=.inf", "grid.resolution_m=.inf", "grid.resolution_m=1e-9",
    "slam.matcher.search_xy_m=1e6", "experimental.slam.matcher.fine_resolution_m=1e-7", "experimental.slam.matcher.angle_step_deg=1e-6",
    "sensor.max_range_m=.nan",
])
def test_unphysical_values_are_refused_naming_the_set(override):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert f"--set {override}" in str(err.value)


def test_derived_sizes_are_checked_against_the_memory_budget():
    with pytest.raises(ConfigError) as err:
        load_config(overrides=["grid.resolution_m=0.005", "grid.max_extent_m=300"])
    assert "grid.max_extent_m" in str(err.value) and "limits.memory_budget_mb" in str(err.value)
    assert "--set grid.resolution_m=0.005" in str(err.value)
    load_config(overrides=["grid.resolution_m=0.005", "grid.max_extent_m=30"])  # fits


def test_empty_set_key_is_named():
    with pytest.raises(ConfigError, match=r"--set '\.\.=1'"):
        load_config(overrides=["..=1"])


def test_duplicate_yaml_keys_are_an_error(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("grid:\n  resolution_m: 0.1\ngrid:\n  resolution_m: 0.2\n")
    with pytest.raises(ConfigError, match=r"c.yaml:3: .*'grid' given twice"):
        load_config(path)
    path.write_text("grid: {resolution_m: 0.1, resolution_m: 0.2}\n")
    with pytest.raises(ConfigError, match="given twice"):
        load_config(path)


def _bomb(levels: int = 8) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def test_yaml_alias_bomb_is_refused_quickly(tmp_path, capsys):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb())
    assert main(["config", "show", "--config", str(path)]) == EXIT_BAD_INPUT
    assert "alias" in _one_line_error(capsys)
    # a small document with aliases is fine, and its error message stays short
    path.write_text("x: &x [1, 2, 3]\ngrid: {resolution_m: *x}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert len(str(err.value)) < 400


def test_error_messages_show_values_cut_short():
    with pytest.raises(ConfigError) as err:
        load_config(overrides=["grid.resolution_m=[" + ",".join(["[1,2,3,4,5,6,7,8]"] * 500) + "]"])
    assert len(str(err.value)) < 400


# ----------------------------------------------------------------- interruption
def test_ctrl_c_at_import_time_exits_130(tmp_path):
    """SIGINT while the command line is still importing: no traceback, 130."""
    code = ("import builtins, sys\n"
            "real = builtins.__import__\n"
            "def imp(name, *a, **k):\n"
            "    if name == 'objectmap.cli':\n"
            "        raise KeyboardInterrupt\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = imp\n"
            "sys.argv = ['objectmap', '--help']\n"
            "import runpy; runpy.run_module('objectmap', run_name='__main__')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert p.returncode == 130, p.stderr
    assert "Traceback" not in p.stderr and "interrupted" in p.stderr


def test_importing_the_package_is_light():
    code = "import sys, objectmap, objectmap.cli; print(sorted(m for m in ('numpy', 'pydantic', 'gtsam') if m in sys.modules))"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert p.stdout.strip() == "[]", p.stdout + p.stderr


def test_exit_codes_are_in_the_readme():
    text = (ROOT / "README.md").read_text()
    for code in ("130", "exit status"):
        assert code in text


# --------------------------------------------------------------- map growth
def test_one_far_reading_cannot_grow_the_map_past_the_extent():
    import numpy as np

    from objectmap.config import GridConfig
    from objectmap.slam.grid import OccupancyGrid
    from objectmap.types import Pose

    g = OccupancyGrid(GridConfig(max_extent_m=10.0))
    none = np.empty((0, 2))
    g.insert(0, Pose(), Pose(), np.array([[1.0, 0.0], [1e8, 0.0]]), np.array([[0.0, 1e6]]))
    rows, cols = g.shape
    assert rows * g.resolution < 2 * 10.0 + 10 and cols * g.resolution < 2 * 10.0 + 10
    g.insert(0, Pose(), Pose(), np.array([[1.0, 0.5]]), none)
    assert g.shape == (rows, cols)


# ------------------------------------------------------------- no mixing of runs
def test_a_rerun_replaces_every_output_of_the_previous_run(log, tmp_path):
    out = tmp_path / "mix"
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == 0
    (out / "eval.md").write_text("scores of the first run\n")
    (out / ".map.pgm.abc123.tmp").write_bytes(b"left by a killed writer")
    first = json.loads((out / "run.json").read_text())["run_id"]
    assert main(["run", str(log), "--out", str(out), "--quiet", "--set", "output.map=false"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["run_id"] != first
    names = set(os.listdir(out))
    assert not names & {"map.pgm", "map.yaml", "eval.md", ".map.pgm.abc123.tmp"}
    assert set(info["files"]) <= names


def test_readers_refuse_a_file_of_another_run(log, run_dir, tmp_path, capsys):
    import shutil

    from objectmap.eval.runfiles import read_tracks
    from objectmap.runfolder.reader import run_file
    from objectmap.viz.run_folder import RunFolder, RunFolderError

    other = tmp_path / "other"
    assert main(["run", str(log), "--out", str(other), "--quiet", "--set", "objects.tracking.delta_T_m=0.5"]) == 0
    mixed = tmp_path / "mixed"
    shutil.copytree(run_dir, mixed)
    shutil.copy(other / "scene.json", mixed / "scene.json")  # a plain copy: a new modification time
    with pytest.raises(RunFolderError, match="refusing to mix runs"):
        _ = RunFolder(mixed).scene
    shutil.copy(other / "tracks.jsonl", mixed / "tracks.jsonl")
    with pytest.raises(RunFolderError, match="refusing to mix runs"):
        read_tracks(run_file(mixed, "tracks.jsonl"))
    assert main(["report", str(mixed)]) == EXIT_BAD_INPUT
    assert "refusing to mix runs" in capsys.readouterr().err
    RunFolder(run_dir).scene  # the untouched run reads fine


def test_unknown_carmen_message_names_are_warned_about(log, tmp_path, capsys):
    bad = tmp_path / "um.clf"
    bad.write_text(log.read_text() + "FLAZER 3 1 2 3\nFLAZER 1 1\nXYZZY 1\n")
    out = tmp_path / "o"
    assert main(["run", str(bad), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "unknown message name" in err and "FLAZER" in err and "2x" in err
    unknown = json.loads((out / "run.json").read_text())["input_quality"]["unknown_messages"]
    assert unknown["FLAZER"]["lines"] == 2 and unknown["XYZZY"]["lines"] == 1


def test_a_sweep_grid_too_large_is_refused_before_it_is_expanded(tmp_path, log):
    from objectmap.sweep.spec import SweepError, load_sweep

    keys = ["experimental.grid.free_margin_m", "experimental.grid.log_odds_occupied", "objects.tracking.delta_T_m", "objects.shape.delta_M",
            "objects.individuation.delta_I_m", "slam.keyframes.distance_m", "slam.keyframes.rotation_deg",
            "experimental.slam.matcher.min_score", "objects.shape.delta_N", "objects.categorization.delta_C"]
    grid = "\n".join(f"  {k}: [{', '.join(str(round(0.05 * (i + 1), 2)) for i in range(10))}]" for k in keys)
    spec = tmp_path / "big.yaml"
    spec.write_text(f"datasets:\n  - {{name: a, log: {log}}}\ngrid:\n{grid}\n")
    with pytest.raises(SweepError, match="10,000,000,000 configurations"):
        load_sweep(spec)


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_mid_run_cleans_up_and_records_it(tmp_path, sig, code):
    import signal
    import time

    out = tmp_path / "o"
    # A job started in the background by a non-interactive shell inherits
    # SIGINT ignored, and Python then keeps ignoring it: restore the default
    # so the child behaves as at a terminal wherever the suite runs.
    p = subprocess.Popen([sys.executable, "-m", "objectmap", "run", str(DATA / "mit-csail-head.clf.gz"), "--out", str(out),
                          "--quiet"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while not any(n.startswith(".tracks.jsonl") for n in (os.listdir(out) if out.is_dir() else [])):
        assert p.poll() is None and time.monotonic() < deadline, "the run ended before it could be interrupted"
        time.sleep(0.02)
    p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err
    assert not [n for n in os.listdir(out) if n.endswith(".tmp")]
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"


def test_scenario_walls_must_be_finite(tmp_path, capsys):
    from objectmap.sim.scenario import builtin_scenarios

    text = Path(builtin_scenarios()["lab"]).read_text()
    assert "[[0.0, 5.0], [0.0, -1.2]" in text
    for bad in (".nan", ".inf"):
        path = tmp_path / f"lab{bad}.yaml"
        path.write_text(text.replace("[[0.0, 5.0], [0.0, -1.2]", f"[[0.0, {bad}], [0.0, -1.2]"))
        assert main(["simulate", str(path), "--out", str(tmp_path / "s"), "--duration-s", "1"]) == EXIT_BAD_INPUT
        assert "finite" in _one_line_error(capsys)


def test_a_random_bag_is_not_a_codec_error(tmp_path, capsys):
    import numpy as np

    bag = tmp_path / "r.bag"
    for seed in range(5):
        bag.write_bytes(np.random.default_rng(seed).bytes(5000))
        assert main(["info", str(bag)]) == EXIT_BAD_INPUT
        err = _one_line_error(capsys)
        assert "codec" not in err and ("not a ROS bag" in err or "cannot read the bag" in err)


def test_absurd_stamps_print_short_durations(tmp_path, capsys):
    log = tmp_path / "s.clf"
    lines = [f"FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 {i * 1e298:.6g} host {i * 1e298:.6g}" for i in range(1, 4)]
    log.write_text("\n".join(lines) + "\n")
    assert main(["info", str(log)]) == 0
    out = capsys.readouterr().out
    assert "implausible" in out and max(len(line) for line in out.splitlines()) < 120


def test_a_sweep_hands_out_runs_only_as_workers_free_up_and_none_after_ctrl_c(tmp_path):
    """SIGINT to the sweep's parent: nothing more starts; only the runs already running finish."""
    import array
    import concurrent.futures
    from types import SimpleNamespace

    from objectmap.sweep import runner
    from objectmap.sweep.plan import RunOutcome

    class Executor(runner._LocalExecutor):
        def __init__(self):
            self.workers = 2
            self.submitted = []
            self.in_flight = 0
            self.max_in_flight = 0
            self.waits = 0

        def submit(self, fn, arg, key):
            self.submitted.append(key)
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
            fut = concurrent.futures.Future()
            fut.set_result(RunOutcome(arg.run_id, "ok", {}, 0.1))
            return fut

        def wait(self, pending):
            self.waits += 1
            if self.waits == 3:
                raise KeyboardInterrupt
            done = {next(iter(pending))}
            self.in_flight -= 1
            return done

    class Runs(list):  # a plan's runs: made when indexed; none needs a dataset prepared
        def locate(self, i):
            return SimpleNamespace(prepared=False), i, None, ""

    runs = Runs(SimpleNamespace(run_id=f"r{i}", task=SimpleNamespace(run_id=f"r{i}", run_dir=str(tmp_path / f"r{i}")))
                for i in range(8))
    the_plan = SimpleNamespace(runs=runs, out=tmp_path)
    table = SimpleNamespace(set=lambda *a: None, write=lambda *a, **k: None)
    report = SimpleNamespace(update=lambda *a: None)
    ex = Executor()
    with pytest.raises(KeyboardInterrupt):
        runner._dispatch(ex, the_plan, array.array("q", range(8)), table, tmp_path, report)
    assert ex.max_in_flight == 2
    assert len(ex.submitted) == 4  # 2 at the start, one per finished run, none after the interrupt


def test_a_scan_with_too_many_beams_is_refused(log, tmp_path, capsys):
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet", "--set", "sensor.max_beams=100"]) == EXIT_BAD_INPUT
    assert "361 beams, more than sensor.max_beams = 100" in _one_line_error(capsys)


def test_the_input_checksum_is_taken_while_reading(run_dir, log):
    from objectmap.runfolder import file_checksum

    info = json.loads((run_dir / "run.json").read_text())
    assert info["input"]["sha256"] == file_checksum(log)


def test_carmen_reader_hashes_gzip_and_plain_logs_as_it_reads(tmp_path):
    from objectmap.io import open_log
    from objectmap.runfolder import file_checksum

    for path in (DATA / "mit-csail-head.clf.gz", DATA / "intel-head.log"):
        with open_log(path) as reader:
            it = iter(reader)
            next(it)
            assert reader.input_sha256 is None  # not read to the end yet
            for _ in it:
                pass
            assert reader.input_sha256 == file_checksum(path)


def test_a_log_whose_stamps_do_not_advance_is_warned_about(log, tmp_path, capsys):
    # Corrected logs may stamp every scan 0 (or print stamps too coarsely to differ): SLAM copes,
    # but the object stages measure motion over time, and the user must hear that they cannot.
    lines = []
    for line in log.read_text().splitlines():
        if line.startswith("FLASER"):
            tok = line.split()
            tok[-3] = tok[-1] = "0"
            line = " ".join(tok)
        lines.append(line)
    frozen = tmp_path / "frozen.clf"
    frozen.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    assert main(["run", str(frozen), "--out", str(out), "--quiet"]) == 0
    assert "14 of 14 scans carry the stamp of the scan before them" in capsys.readouterr().err
    info = json.loads((out / "run.json").read_text())
    assert info["input_quality"]["stamps_repeated"] == 14
    assert any("moving_window_s" in w for w in info["warnings"])
    # Without the object stages nothing depends on time: the count stays, the warning goes.
    assert main(["run", str(frozen), "--out", str(tmp_path / "p"), "--quiet", "--set", "objects.enabled=false"]) == 0
    assert "carry the stamp" not in capsys.readouterr().err
    info = json.loads((tmp_path / "p" / "run.json").read_text())
    assert info["input_quality"]["stamps_repeated"] == 14 and info["warnings"] == []
    # A log whose stamps advance says nothing of it.
    assert main(["run", str(log), "--out", str(tmp_path / "q"), "--quiet"]) == 0
    assert "stamps_repeated" not in json.loads((tmp_path / "q" / "run.json").read_text())["input_quality"]
