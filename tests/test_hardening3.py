"""Issue 28's leftovers: a sweep of 10^6 runs planned without holding them,
a large category library loaded without nested lists, a ``socket://`` laser
that never answers refused in bounded time."""

from __future__ import annotations

import csv
import json
import socket
from pathlib import Path

import numpy as np
import pytest

from objectmap.cli import main
from objectmap.errors import EXIT_BAD_INPUT, InputError

DATA = Path(__file__).parent / "data"
LOG = DATA / "mit-csail-head.clf.gz"


def _spec(tmp_path: Path, grid: dict, zipped: dict | None = None, name: str = "w.yaml") -> Path:
    spec = tmp_path / name
    body = {"datasets": [{"name": "a", "log": str(LOG)},
                         {"name": "b", "scenario": "hallway", "duration_s": 2.0}],
            "grid": grid, "seeds": [0, 1]}
    if zipped:
        body["zip"] = zipped
    spec.write_text(json.dumps(body))
    return spec


GRID = {"objects.individuation.delta_I_m": [0.3, 0.4, 0.5], "grid.resolution_m": [0.05, 0.06]}
ZIP = {"objects.tracking.delta_T_m": [0.5, 1.0], "objects.tracking.delta_R_m": [0.005, 0.01]}


# ------------------------------------------------------------------ sweep
def test_the_points_override_texts_are_each_values_own(tmp_path):
    from objectmap.sweep.spec import load_sweep, override_text

    sweep = load_sweep(_spec(tmp_path, GRID, ZIP))
    assert len(sweep.points) == 12
    for p in sweep.points:
        assert p.overrides == tuple(override_text(k, v) for k, v in p.values)
    assert dict(sweep.points[7].values) == {"objects.individuation.delta_I_m": 0.4, "grid.resolution_m": 0.06,
                                            "objects.tracking.delta_T_m": 1.0, "objects.tracking.delta_R_m": 0.01}


def test_the_config_loader_is_load_config(tmp_path):
    from objectmap.config import ConfigError, ConfigLoader, load_config

    base = tmp_path / "base.yaml"
    base.write_text("objects:\n  individuation:\n    delta_I_m: 0.4\n")
    loader = ConfigLoader(base)
    for overrides in ([], ["grid.resolution_m=0.06"], ["grid.resolution_m=0.06", "grid.resolution_m=0.07"],
                      ["objects.tracking.delta_T_m=1.0", "sensor.max_range_m=50"]):
        mine, theirs = loader(overrides), load_config(base, overrides)
        assert mine == theirs and mine.digest() == theirs.digest()
    for bad in (["grid.resolution_m=abc"], ["grid.resolution_m=0.06", "grid=3"], ["nosuch.key=1"]):
        with pytest.raises(ConfigError) as a:
            loader(bad)
        with pytest.raises(ConfigError) as b:
            load_config(base, bad)
        assert str(a.value) == str(b.value)


def test_a_plan_makes_no_run_until_one_is_asked_for(tmp_path, monkeypatch):
    from objectmap.sweep import planning, runner
    from objectmap.sweep.spec import load_sweep

    made = []
    planned = planning._planned
    monkeypatch.setattr(planning, "_planned", lambda *a: made.append(a[2]) or planned(*a))
    the_plan = runner.plan(load_sweep(_spec(tmp_path, GRID)), tmp_path / "o")
    runs = the_plan.runs
    # a: one run a configuration; b (a scenario): one a configuration and seed
    assert len(runs) == 6 + 6 * 2 and runs._ids.dtype == np.int64 and runs._ids.nbytes == 8 * len(runs)
    rows = [runs.brief(i) for i in range(len(runs))]
    the_plan.write(tmp_path / "sweep.json")
    assert made == []  # ids, rows, the table and sweep.json: no task made
    r = runs[8]
    assert made == [8]
    assert (r.run_id, r.dataset.name, r.seed, r.params) == rows[8]
    assert r.task.run_dir == str(the_plan.run_dir(r.run_id))
    assert r.prepare == runner.prepare_task(the_plan, 8) and r.prepare is not None
    assert [x.run_id for x in runs[-2:]] == [rows[-2][0], rows[-1][0]]
    with pytest.raises(IndexError):
        runs[len(runs)]
    plan_json = json.loads((tmp_path / "sweep.json").read_text())
    assert [x["run_id"] for x in plan_json["runs"]] == [row[0] for row in rows]


def test_a_sweep_past_the_limit_keeps_only_the_latest_configurations(tmp_path, monkeypatch):
    """The same ids whether every configuration is held or only the latest few."""
    from objectmap.sweep import runner, spec
    from objectmap.sweep.spec import load_sweep

    path = _spec(tmp_path, GRID, ZIP)
    every = runner.plan(load_sweep(path), tmp_path / "o")
    assert len(every.sweep.configs) == 12  # each held (the datasets, without overrides of their own, share them)
    monkeypatch.setattr(spec, "MAX_CONFIGURATIONS", 10)
    monkeypatch.setattr(spec, "LATEST_CONFIGURATIONS", 3)
    latest = runner.plan(load_sweep(path, max_configurations=100), tmp_path / "o")
    assert len(latest.sweep.configs) <= 3
    ids = [latest.runs.run_id(i) for i in range(len(latest.runs))]
    assert ids == [every.runs.run_id(i) for i in range(len(every.runs))]
    assert [r.task.config_yaml for r in latest.runs] == [r.task.config_yaml for r in every.runs]
    assert len(latest.sweep.configs) <= 3


def test_the_duplicate_named_is_the_first_in_table_order(tmp_path):
    from objectmap.sweep.runner import plan
    from objectmap.sweep.spec import SweepError, load_sweep

    sweep = load_sweep(_spec(tmp_path, {"grid.resolution_m": [0.05, 0.06, 0.05, 0.06]}))
    with pytest.raises(SweepError, match=r"dataset a, configurations 0 and 2 give the same effective config"):
        plan(sweep, tmp_path / "o")


def test_the_table_holds_outcomes_only_and_its_rewrites_are_throttled(tmp_path):
    from objectmap.sweep.plan import RunOutcome
    from objectmap.sweep.results import CSV, Table
    from objectmap.sweep.runner import plan
    from objectmap.sweep.spec import load_sweep

    the_plan = plan(load_sweep(_spec(tmp_path, GRID)), tmp_path / "o")
    out = tmp_path / "o"
    out.mkdir()
    table = Table.from_plan(the_plan)
    assert table._outcomes == {} and table.counts() == {"ok": 0, "failed": 0, "pending": 18}
    first = the_plan.runs.run_id(0)
    table.set(first, RunOutcome(first, "ok", {"slam.x": 1.5}, 2.0))
    table.write(out)
    rows = list(csv.DictReader((out / CSV).open()))
    assert len(rows) == 18 and rows[0]["status"] == "ok" and rows[0]["slam.x"] == "1.5"
    assert {r["status"] for r in rows[1:]} == {"pending"}
    assert len(table._outcomes) == 1
    table.THROTTLE = 1e9  # the next throttled rewrite is then out of reach
    table.write(out)
    second = the_plan.runs.run_id(1)
    table.set(second, RunOutcome(second, "failed", {}, 1.0, error="boom"))
    table.write(out, throttle=True)
    assert list(csv.DictReader((out / CSV).open()))[1]["status"] == "pending"  # not rewritten
    table.write(out)  # the last one, unthrottled
    assert list(csv.DictReader((out / CSV).open()))[1]["status"] == "failed"
    assert table.to_csv() == (out / CSV).read_text()


# ------------------------------------------------------- category library
def _library(tmp_path: Path, n: int = 4) -> Path:
    from objectmap.objects.categorization import Category, CategoryLibrary
    from objectmap.objects.image import StandardImage

    rng = np.random.default_rng(3)
    lib = CategoryLibrary(epsilon_m=0.05)
    for k in range(n):
        snaps = tuple(rng.normal(0, 0.4, size=(20 + k, 2)) for _ in range(3))
        lib._categories.append(Category(k, StandardImage(snaps, 0.1 * k, rng.normal(size=2), 0.5), (k,)))
    path = tmp_path / "categories.json"
    lib.save(path)
    return path


def test_a_library_becomes_arrays_while_it_is_parsed(tmp_path, monkeypatch):
    from objectmap.objects.categorization import CategoryLibrary

    path = _library(tmp_path)
    seen = []
    from_json = CategoryLibrary.from_json.__func__
    monkeypatch.setattr(CategoryLibrary, "from_json",
                        classmethod(lambda cls, data, *a: seen.append(data) or from_json(cls, data, *a)))
    lib = CategoryLibrary.load(path)
    snaps = [s for c in seen[0]["categories"] for s in c["snapshots"]]
    assert len(snaps) == 12 and all(isinstance(s, np.ndarray) and s.dtype == np.float64 for s in snaps)
    raw = json.loads(path.read_text())
    for c, r in zip(lib.categories, raw["categories"]):
        for a, b in zip(c.image.snapshots, r["snapshots"]):
            np.testing.assert_array_equal(a, np.array(b))
    lib.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()


@pytest.mark.parametrize("snapshot, problem", [
    ("[[1.0, 2.0, 3.0]]", "shape"), ("[]", "non-empty"), ("[[1e999, 0.0]]", "non-finite"),
    ('[["a", 0.0]]', "number pairs"), ("7", "non-empty list"),
])
def test_a_bad_snapshot_is_still_named_after_parsing_as_arrays(tmp_path, snapshot, problem):
    from objectmap.objects.categorization import CategoryLibrary, LibraryFileError

    path = _library(tmp_path, 2)
    text = path.read_text()
    cut = text.index('"snapshots": [') + len('"snapshots": [')
    path.write_text(text[:cut] + snapshot + ", " + text[cut:])
    with pytest.raises(LibraryFileError, match=rf"categories\.json: categories\[0\]\.snapshots\[0\]: .*{problem}"):
        CategoryLibrary.load(path)


def test_an_absurdly_large_library_is_refused_naming_the_file(tmp_path, monkeypatch, capsys):
    from objectmap.objects import categorization

    path = _library(tmp_path)
    monkeypatch.setattr(categorization, "LIBRARY_MAX_BYTES", 1000)
    with pytest.raises(InputError, match=rf"{path}: [\d,]+ bytes; a category library is at most 1,000"):
        categorization.CategoryLibrary.load(path)
    assert main(["run", str(LOG), "--out", str(tmp_path / "o"), "--quiet", "--categories", str(path)]) == EXIT_BAD_INPUT
    assert str(path) in capsys.readouterr().err


# ------------------------------------------------------------------ live
@pytest.fixture
def unanswered_port():
    """A listener that never accepts, its backlog full: the kernel drops further SYNs, so connecting hangs."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    port = server.getsockname()[1]
    held = []
    for _ in range(3):
        c = socket.socket()
        c.setblocking(False)
        try:
            c.connect(("127.0.0.1", port))
        except BlockingIOError:
            pass
        held.append(c)
    yield port
    for c in held:
        c.close()
    server.close()


@pytest.mark.parametrize("sensor", ["sick", "hokuyo"])
def test_a_socket_laser_that_never_answers_times_out_naming_the_address(tmp_path, unanswered_port, monkeypatch,
                                                                       capsys, sensor):
    from serial.urlhandler import protocol_socket

    monkeypatch.setattr(protocol_socket, "POLL_TIMEOUT", 0.2)  # pyserial's 5 s, made short for the test
    url = f"socket://127.0.0.1:{unanswered_port}"
    assert main(["live", "--sensor", sensor, "--port", url, "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{url}: no answer within 0.2 s" in err and "Traceback" not in err


def test_a_socket_address_nobody_listens_at_is_refused_as_such(tmp_path, capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # bound, then closed: nothing listens there
    url = f"socket://127.0.0.1:{port}"
    assert main(["live", "--sensor", "hokuyo", "--port", url, "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    assert f"{url}: connection refused" in capsys.readouterr().err


def test_a_yaml_file_is_bounded_below_what_its_parser_reads_quickly(tmp_path):
    """A YAML file over MAX_YAML_BYTES is refused before parsing, naming the file and the bound
    (PyYAML reads ~1 MB/s: a 16 MB config held `config show` for 16 s)."""
    from objectmap.config import ConfigError, load_config
    from objectmap.userfile import MAX_YAML_BYTES

    cfg = tmp_path / "big.yaml"
    cfg.write_text("grid: {}\n#" + "x" * MAX_YAML_BYTES + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(cfg)
    assert str(cfg) in str(err.value) and f"{MAX_YAML_BYTES:,}" in str(err.value)
    ok = tmp_path / "ok.yaml"
    ok.write_text("grid: {}\n#" + "x" * 1000 + "\n")
    assert load_config(ok).digest() == load_config(None).digest()
