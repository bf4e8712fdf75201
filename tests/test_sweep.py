"""Sweeps: spec validation, deterministic run ids, local vs Dask execution,
resuming, failures, tables and the report.

The runs are real (the pipeline over 25-scan excerpts of the vendored MIT
CSAIL and Intel logs, objects off to keep them fast); one local process pool
is shared by the tests that execute, so its workers import GTSAM once.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import sys
from pathlib import Path

import pytest

from objectmap.cli import main
from objectmap.io import open_log
from objectmap.io.carmen import write_carmen
from objectmap.sweep.results import comparable, select_metrics
from objectmap.sweep.runner import DONE, ERROR, make_executor, plan, run_sweep
from objectmap.sweep.spec import SweepError, load_sweep, override_text

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).parent.parent
SCANS = 25
ABLATIONS = sorted((REPO / "configs" / "ablations").glob("*.yaml"))

BASE = """
base:
  overrides: [objects.enabled=false, slam.loop_closure.enabled=false, output.map=false]
"""

TINY = BASE + """
datasets:
  - name: csail
    log: csail.clf
    relations: csail.relations
  - name: intel
    log: intel.clf
grid:
  grid.resolution_m: [0.05, 0.1]
metrics: ["slam.relations_*", "run.scans", "run.keyframes", "time.ms_per_scan"]
"""


def _excerpt(src: Path, dst: Path, start: int, n: int) -> None:
    with open_log(src) as log:
        write_carmen(dst, itertools.islice(log, start, start + n))


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Two 25-scan logs (short runs keep the file fast). The CSAIL one starts
    at scan 60 so that the vendored relations (which begin 13 s into the log)
    fall inside it."""
    d = tmp_path_factory.mktemp("sweepdata")
    _excerpt(DATA / "mit-csail-head.clf.gz", d / "csail.clf", 60, SCANS)
    _excerpt(DATA / "intel-head.log", d / "intel.clf", 0, SCANS)
    (d / "csail.relations").write_text((DATA / "mit-csail-head.relations").read_text())
    lines = (d / "csail.clf").read_text().splitlines(keepends=True)
    scan_lines = [i for i, line in enumerate(lines) if line.startswith("ROBOTLASER1")]
    bad = scan_lines[SCANS // 2]
    fields = lines[bad].split()
    fields[10] = "1.3x"  # a range that is not a number, halfway through the log
    lines[bad] = " ".join(fields) + "\n"
    (d / "corrupt.clf").write_text("".join(lines))
    (d / "tiny.yaml").write_text(TINY)
    return d


@pytest.fixture(scope="module")
def pool():
    ex = make_executor("local", workers=2)
    yield ex
    ex.close()


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


# ------------------------------------------------------------ spec, ids
def test_run_ids_are_deterministic_and_follow_config_data_and_seed(data, tmp_path):
    a = plan(load_sweep(data / "tiny.yaml"), tmp_path / "a")
    b = plan(load_sweep(data / "tiny.yaml"), tmp_path / "b")  # another output folder: same ids
    ids = [r.run_id for r in a.runs]
    assert ids == [r.run_id for r in b.runs]
    assert len(set(ids)) == 4 and all(len(i) == 12 for i in ids)
    # Table order is the sweep file's: datasets, then configurations.
    assert [(r.dataset.name, r.params) for r in a.runs] == [
        ("csail", (("grid.resolution_m", 0.05),)), ("csail", (("grid.resolution_m", 0.1),)),
        ("intel", (("grid.resolution_m", 0.05),)), ("intel", (("grid.resolution_m", 0.1),)),
    ]
    # Changing one value changes only the runs that use it.
    spec = _write(data, "tiny2.yaml", TINY.replace("[0.05, 0.1]", "[0.05, 0.2]"))
    c = [r.run_id for r in plan(load_sweep(spec), tmp_path / "c").runs]
    assert c[0] == ids[0] and c[2] == ids[2] and c[1] != ids[1] and c[3] != ids[3]
    # A different log (same name) is a different run.
    other = data / "intel-copy.clf"
    _excerpt(DATA / "intel-head.log", other, 1, SCANS)
    spec = _write(data, "tiny3.yaml", TINY.replace("log: intel.clf", "log: intel-copy.clf"))
    d = [r.run_id for r in plan(load_sweep(spec), tmp_path / "d").runs]
    assert d[:2] == ids[:2] and d[2] != ids[2]


def test_seeds_multiply_prepared_datasets_only(data, tmp_path):
    spec = _write(data, "seeds.yaml", TINY.replace("metrics:", "seeds: [0, 1, 2]\nmetrics:").replace(
        "log: intel.clf", "log: intel.clf\n    perturb_odometry: true"))
    runs = plan(load_sweep(spec), tmp_path).runs
    assert [(r.dataset.name, r.seed) for r in runs if r.dataset.name == "csail"] == [("csail", None)] * 2
    intel = [r for r in runs if r.dataset.name == "intel"]
    assert [r.seed for r in intel] == [0, 1, 2, 0, 1, 2] and len({r.run_id for r in intel}) == 6
    assert intel[0].task.log == str(tmp_path.resolve() / "datasets" / "intel-0" / "log.clf")


def test_grid_times_zip(data, tmp_path):
    spec = _write(data, "zip.yaml", BASE + """
datasets: [{name: csail, log: csail.clf}]
grid: {experimental.grid.neighbour_rule: [true, false]}
zip:
  objects.tracking.delta_T_m: [0.5, 1.5]
  objects.tracking.delta_R_m: [0.0, 0.02]
""")
    sweep = load_sweep(spec)
    assert sweep.parameters == ("experimental.grid.neighbour_rule", "objects.tracking.delta_T_m", "objects.tracking.delta_R_m")
    assert [p.values for p in sweep.points] == [
        (("experimental.grid.neighbour_rule", True), ("objects.tracking.delta_T_m", 0.5), ("objects.tracking.delta_R_m", 0.0)),
        (("experimental.grid.neighbour_rule", True), ("objects.tracking.delta_T_m", 1.5), ("objects.tracking.delta_R_m", 0.02)),
        (("experimental.grid.neighbour_rule", False), ("objects.tracking.delta_T_m", 0.5), ("objects.tracking.delta_R_m", 0.0)),
        (("experimental.grid.neighbour_rule", False), ("objects.tracking.delta_T_m", 1.5), ("objects.tracking.delta_R_m", 0.02)),
    ]
    cfg = sweep.config(sweep.datasets[0], sweep.points[3])
    assert cfg.grid.neighbour_rule is False and cfg.objects.tracking.delta_T_m == 1.5 and cfg.objects.enabled is False


def test_dataset_overrides_apply_to_that_dataset_only(data, tmp_path):
    spec = _write(data, "per-dataset.yaml", TINY.replace("log: intel.clf", "log: intel.clf\n    overrides: [sensor.max_range_m=30, grid.resolution_m=0.2]"))
    sweep = load_sweep(spec)
    csail, intel = sweep.datasets
    for point in sweep.points:
        assert sweep.config(csail, point).sensor.max_range_m is None
        assert sweep.config(intel, point).sensor.max_range_m == 30
        # The grid's value wins over the dataset's.
        assert sweep.config(intel, point).grid.resolution_m == dict(point.values)["grid.resolution_m"]
    tiny = [r.run_id for r in plan(load_sweep(data / "tiny.yaml"), tmp_path).runs]
    ids = [r.run_id for r in plan(sweep, tmp_path).runs]
    assert ids[:2] == tiny[:2] and not set(ids[2:]) & set(tiny)


@pytest.mark.parametrize("value", [1e-5, True, "true", None, 3, "a b", 0.1])
def test_override_text_round_trips(value):
    import yaml

    key, _, text = override_text("a.b", value).partition("=")
    assert key == "a.b" and yaml.safe_load(text) == value and type(yaml.safe_load(text)) is type(value)


@pytest.mark.parametrize(
    "text, expected",
    [
        (TINY.replace("grid.resolution_m:", "grid.resolutoin_m:"), ["grid.grid.resolutoin_m[0]", "unknown key"]),
        (TINY.replace("[0.05, 0.1]", "[0.05, -0.1]"), ["grid.grid.resolution_m[1] = -0.1", "grid.resolution_m", "≥ 0.005"]),
        (TINY.replace("metrics:", "metircs:"), ["metircs", "unknown key"]),
        (TINY.replace("overrides: [", "overrides: [objects.tracking.delta_T_m=0, "), ["base", "objects.tracking.delta_T_m"]),
        (TINY.replace("log: intel.clf", "log: nowhere.clf"), ["datasets[1] (intel).log", "nowhere.clf", "does not exist"]),
        (TINY.replace("relations: csail.relations", "relations: gone.relations"), ["datasets[0] (csail).relations"]),
        (TINY.replace("log: intel.clf", "log: intel.clf\n    overrides: [sensor.max_range_m=-1]"),
         ["datasets[1] (intel).overrides", "sensor.max_range_m"]),
        (TINY.replace("log: intel.clf", "log: intel.clf\n    duration_s: 3"), ["duration_s: only for a 'scenario'"]),
        (BASE + "datasets: [{name: sim, scenario: no_such_world}]\n", ["datasets[0] (sim).scenario", "not a built-in"]),
        (TINY.replace("log: intel.clf", "log: intel.clf\n    scenario: hallway"), ["datasets.1", "exactly one of 'log' or 'scenario'"]),
        (TINY + "zip:\n  experimental.grid.free_margin_m: [0.1, 0.2]\n  experimental.grid.log_odds_free: [-0.4]\n", ["zip", "equal lengths"]),
        (TINY + "zip:\n  grid.resolution_m: [0.1]\n", ["grid.resolution_m", "both 'grid' and 'zip'"]),
        (TINY.replace("name: intel", "name: csail"), ["datasets[1].name", "twice"]),
        (TINY.replace("[0.05, 0.1]", "[0.05, 0.05]"), ["same computation"]),
        ("datasets: [", ["not valid YAML"]),
        (TINY.replace("grid.resolution_m: [0.05, 0.1]", "grid.resolution_m: [[0.05]]"), ["grid.grid.resolution_m.0"]),
    ],
)
def test_spec_errors_name_the_file_and_the_key(data, tmp_path, text, expected):
    spec = _write(data, "bad.yaml", text)
    with pytest.raises(SweepError) as err:
        plan(load_sweep(spec), tmp_path)
    message = str(err.value)
    assert str(spec) in message
    for part in expected:
        assert part in message, message


def test_cli_spec_error_exits_2_before_running(data, tmp_path, capsys):
    spec = _write(data, "bad-cli.yaml", TINY.replace("[0.05, 0.1]", "[0.05, -1]"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("objectmap: error: ") and str(spec) in err and "grid.resolution_m" in err
    assert not (tmp_path / "o").exists()


def test_dask_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(SweepError, match=r"objectmap\[distributed\]"):
        make_executor("dask", workers=1)


def test_select_metrics_keeps_pattern_order():
    names = ["slam.ate_rmse_m", "run.scans", "tracking.mota", "slam.poses", "time.ms_per_scan"]
    assert select_metrics(names, ["tracking.mota", "slam.*"]) == ["tracking.mota", "slam.ate_rmse_m", "slam.poses"]
    assert select_metrics(names, ["*"]) == sorted(names)


# -------------------------------------------------------------- execution
@pytest.fixture(scope="module")
def local_sweep(data, pool, tmp_path_factory):
    """The tiny sweep on the local executor, stopped after one run (as a kill
    after the first `done` would leave it), then resumed."""
    out = tmp_path_factory.mktemp("local") / "sweep"
    the_plan = plan(load_sweep(data / "tiny.yaml"), out)
    first = run_sweep(the_plan, executor=pool, max_runs=1, progress=False)
    done_first = {r.run_id: (Path(r.task.run_dir) / DONE).read_text() for r in the_plan.runs if (Path(r.task.run_dir) / DONE).exists()}
    table_first = (out / "results.csv").read_text()
    # What a kill in the middle of the second run leaves: a folder without `done`.
    half = Path(the_plan.runs[1].task.run_dir)
    half.mkdir(parents=True)
    (half / ".trajectory.tum.x.tmp").write_text("half written")
    (half / "run.json").write_text("{}")
    second = run_sweep(the_plan, executor=pool, progress=False)
    return the_plan, out, first, second, done_first, table_first


def test_resume_runs_only_what_is_left(local_sweep):
    the_plan, out, first, second, done_first, table_first = local_sweep
    assert (first.executed, first.ok, first.pending) == (1, 1, 3)
    assert len(done_first) == 1
    rows = list(csv.DictReader(io.StringIO(table_first)))
    assert [r["status"] for r in rows].count("ok") == 1 and [r["status"] for r in rows].count("pending") == 3
    assert (second.complete_before, second.executed, second.ok, second.failed, second.pending) == (1, 3, 4, 0, 0)
    (rid, marker), = done_first.items()
    assert (out / "runs" / rid / DONE).read_text() == marker  # the completed run was not redone
    half = Path(the_plan.runs[1].task.run_dir)
    assert not (half / ".trajectory.tum.x.tmp").exists() and json.loads((half / "run.json").read_text())["status"] == "ok"
    again = run_sweep(the_plan, executor="local", workers=1, progress=False)  # nothing left: no pool is even started
    assert (again.complete_before, again.executed) == (4, 0)


def test_tables_hold_every_run_in_spec_order_with_metrics(local_sweep):
    the_plan, out, *_ = local_sweep
    rows = list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))
    assert [r["run_id"] for r in rows] == [r.run_id for r in the_plan.runs]
    assert list(rows[0])[:4] == ["run_id", "dataset", "seed", "grid.resolution_m"]
    assert list(rows[0])[-3:] == ["wall_s", "status", "error"]
    assert [r["grid.resolution_m"] for r in rows] == ["0.05", "0.1", "0.05", "0.1"]
    assert all(r["status"] == "ok" and float(r["wall_s"]) > 0 and r["run.scans"] == str(SCANS) for r in rows)
    # The relation error comes only where the dataset has relations, and is a sane SLAM error.
    assert all(0 <= float(r["slam.relations_trans_mean_m"]) < 0.2 for r in rows[:2])
    assert all(int(r["slam.relations_count"]) > 10 for r in rows[:2])
    assert rows[2]["slam.relations_trans_mean_m"] == ""
    md = (out / "results.md").read_text()
    assert "4 runs — 4 ok, 0 failed, 0 pending" in md and all(r["run_id"] in md for r in rows)
    metrics = json.loads((out / "runs" / rows[0]["run_id"] / "metrics.json").read_text())
    assert metrics["dataset"] == "csail" and metrics["params"] == [["grid.resolution_m", 0.05]]
    run = json.loads((out / "runs" / rows[0]["run_id"] / "run.json").read_text())
    assert run["sweep"]["run_id"] == rows[0]["run_id"] and run["input"]["path"].endswith("csail.clf")


def test_dask_local_cluster_gives_the_same_table(data, local_sweep, tmp_path):
    pytest.importorskip("distributed")
    _, out, *_ = local_sweep
    ex = make_executor("dask", workers=1)  # one process: it is the code path under test, not the speed-up
    try:
        address = ex._cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")  # never every interface by default
        dask_plan = plan(load_sweep(data / "tiny.yaml"), tmp_path / "dask")
        summary = run_sweep(dask_plan, executor=ex, progress=False)
        assert (summary.executed, summary.ok) == (4, 4)
        # The --scheduler path: a client of an existing cluster (this one).
        other = plan(load_sweep(data / "tiny.yaml"), tmp_path / "remote")
        remote = run_sweep(other, executor="dask", scheduler=address, max_runs=1, progress=False)
        assert (remote.executed, remote.ok) == (1, 1)
    finally:
        ex.close()
    local_rows = comparable((out / "results.csv").read_text())
    dask_rows = comparable((tmp_path / "dask" / "results.csv").read_text())
    assert dask_rows == local_rows
    assert "slam.relations_trans_mean_m" in dask_rows[0] and "time.ms_per_scan" not in dask_rows[0]
    assert comparable((tmp_path / "remote" / "results.csv").read_text())[0] == local_rows[0]


def test_unreachable_scheduler_is_a_clear_error():
    pytest.importorskip("distributed")
    with pytest.raises(SweepError, match="cannot connect to a Dask scheduler"):
        make_executor("dask", scheduler="tcp://127.0.0.1:9", workers=1, connect_timeout_s=1)


def test_a_failing_run_is_recorded_and_the_others_go_on(data, pool, tmp_path, capsys):
    spec = _write(data, "failing.yaml", BASE + """
datasets:
  - {name: broken, log: corrupt.clf}
  - {name: intel, log: intel.clf}
""")
    the_plan = plan(load_sweep(spec), tmp_path / "o")
    summary = run_sweep(the_plan, executor=pool, progress=True, stream=sys.stdout)
    assert (summary.executed, summary.ok, summary.failed) == (2, 1, 1)
    said = capsys.readouterr().out
    assert "FAILED" in said and "remaining 0" in said and "ETA" in said
    rows = list(csv.DictReader(io.StringIO((tmp_path / "o" / "results.csv").read_text())))
    assert [r["status"] for r in rows] == ["failed", "ok"]
    assert rows[1]["run.scans"] == str(SCANS)
    for r in rows[:1]:
        assert "corrupt.clf" in r["error"] and "1.3x" in r["error"]
        err = json.loads((tmp_path / "o" / "runs" / r["run_id"] / ERROR).read_text())
        assert "Traceback" in err["traceback"] and "1.3x" in err["error"]
        assert not (tmp_path / "o" / "runs" / r["run_id"] / DONE).exists()
    assert "failed: CarmenLineError" in (tmp_path / "o" / "results.md").read_text()
    # A failed run is retried by the next invocation; the good ones are not.
    again = run_sweep(the_plan, executor=pool, progress=False)
    assert (again.complete_before, again.executed, again.failed) == (1, 1, 1)


def test_prepared_datasets_are_made_once_per_seed_and_cached(data, pool, tmp_path):
    """A simulated scenario and a corrected log with perturbed odometry, two
    seeds each: every run gets the metrics of its ground truth."""
    pytest.importorskip("objectmap.sim.simulate")
    spec = _write(data, "prepared.yaml", """
base: {overrides: [output.map=false, slam.loop_closure.enabled=false]}
datasets:
  - {name: lab, scenario: lab, duration_s: 2}
  - {name: intel, log: intel.clf, perturb_odometry: true, overrides: [objects.enabled=false]}
seeds: [0, 1]
""")
    the_plan = plan(load_sweep(spec), tmp_path / "o")
    summary = run_sweep(the_plan, executor=pool, progress=False)
    assert (summary.executed, summary.ok) == (4, 4), (tmp_path / "o" / "results.md").read_text()
    datasets = tmp_path / "o" / "datasets"
    assert sorted(p.name for p in datasets.iterdir()) == ["intel-0", "intel-1", "lab-0", "lab-1"]
    assert {"log.clf", "truth.npz", "truth.json", "truth.tum"} <= {p.name for p in (datasets / "lab-0").iterdir()}
    rows = list(csv.DictReader(io.StringIO((tmp_path / "o" / "results.csv").read_text())))
    assert [(r["dataset"], r["seed"]) for r in rows] == [("lab", "0"), ("lab", "1"), ("intel", "0"), ("intel", "1")]
    # evaluate_all against the simulation; ATE against the corrected poses for the perturbed log.
    assert all(r["slam.ate_rmse_m"] != "" for r in rows)
    assert rows[0]["individuation.readings"] != "" and rows[2]["individuation.readings"] == ""
    # Different seeds drift differently: the perturbed logs differ.
    assert (datasets / "intel-0" / "log.clf").read_bytes() != (datasets / "intel-1" / "log.clf").read_bytes()
    # A rerun after losing one run redoes that run only, from the cached dataset folders.
    stamps = {p: p.stat().st_mtime_ns for p in datasets.glob("*/prepared.json")}
    (Path(the_plan.runs[3].task.run_dir) / DONE).unlink()
    again = run_sweep(the_plan, executor=pool, progress=False)
    assert (again.complete_before, again.executed, again.ok) == (3, 1, 4)
    assert {p: p.stat().st_mtime_ns for p in datasets.glob("*/prepared.json")} == stamps


def test_report_draws_plots_and_a_per_dataset_summary(local_sweep, capsys):
    _, out, *_ = local_sweep
    assert main(["sweep", "report", str(out)]) == 0
    assert "summary:" in capsys.readouterr().out
    png = out / "plots" / "grid.resolution_m.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    summary = (out / "summary.md").read_text()
    assert "## csail" in summary and "## intel" in summary
    assert "Mean per value of `grid.resolution_m`" in summary and "slam.relations_trans_mean_m" in summary


def test_cli_dry_run_lists_runs_and_their_state(data, local_sweep, capsys):
    _, out, *_ = local_sweep
    assert main(["sweep", str(data / "tiny.yaml"), "--out", str(out), "--dry-run"]) == 0
    said = capsys.readouterr().out
    assert "→ 4 runs" in said and said.count("\tdone") == 4


def test_cli_usage_errors(data, capsys):
    with pytest.raises(SystemExit) as e:
        main(["sweep", "report"])
    assert e.value.code == 2 and "report needs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sweep", str(data / "tiny.yaml")])
    assert "--out DIR is required" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sweep", str(data / "tiny.yaml"), "--out", "x", "--scheduler", "tcp://127.0.0.1:1"])
    assert "--executor dask" in capsys.readouterr().err


def test_report_of_a_folder_that_is_not_a_sweep(tmp_path, capsys):
    assert main(["sweep", "report", str(tmp_path)]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


# ------------------------------------------------------ shipped ablations
def test_data_paths_resolve_through_objectmap_data(tmp_path, monkeypatch):
    """$OBJECTMAP_DATA names the datasets' folder; a sweep whose files are not
    there stops naming every missing file and the variable."""
    data = tmp_path / "data"
    (data / "carmen").mkdir(parents=True)
    (data / "carmen" / "a.clf").write_text("")
    spec = tmp_path / "spec" / "s.yaml"
    spec.parent.mkdir()
    spec.write_text(BASE + "datasets:\n  - {name: a, log: $OBJECTMAP_DATA/carmen/a.clf}\n"
                    "  - name: b\n    log: ${OBJECTMAP_DATA}/carmen/b.clf\n  - {name: c, log: c.clf}\n")
    monkeypatch.setenv("OBJECTMAP_DATA", str(data))
    sweep = load_sweep(spec, allow_missing=True)
    assert [d.log for d in sweep.datasets] == [(data / "carmen" / n).resolve() for n in ("a.clf", "b.clf")] + [spec.parent / "c.clf"]
    assert [bool(d.missing) for d in sweep.datasets] == [False, True, True]
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    text = str(err.value)
    assert "datasets[1] (b).log" in text and "datasets[2] (c).log" in text
    assert f"$OBJECTMAP_DATA is {data}" in text and "Public datasets" in text
    monkeypatch.delenv("OBJECTMAP_DATA")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    with pytest.raises(SweepError, match=r"OBJECTMAP_DATA is not set, so they are looked for in .*home/objectmap_data"):
        load_sweep(spec)


def test_shipped_ablations_validate(tmp_path, capsys, monkeypatch):
    """Every configuration of every shipped ablation is valid, and the datasets
    are the simulator's scenarios and the real logs under $OBJECTMAP_DATA."""
    monkeypatch.setenv("OBJECTMAP_DATA", str(tmp_path / "data"))
    assert len(ABLATIONS) >= 12, "configs/ablations/*.yaml"
    keys = set()
    for spec in ABLATIONS:
        sweep = load_sweep(spec, allow_missing=True)  # the real logs may be absent (CI): a dry run lists them
        assert len(sweep.points) >= 2, spec
        assert {d.scenario for d in sweep.datasets} >= {"hallway", "lab", "crowd", "long_loop"}, spec
        logs = [d.log for d in sweep.datasets if d.log is not None]
        assert logs and all(p.is_relative_to((tmp_path / "data").resolve()) for p in logs), spec
        keys.update(sweep.parameters)
        assert plan(sweep, tmp_path).runs, spec
    assert {
        "objects.individuation.delta_I_m", "objects.tracking.delta_T_m", "objects.tracking.delta_R_m",
        "objects.shape.delta_M", "objects.shape.delta_N", "objects.categorization.delta_C",
        "objects.tracking.missing_frames_tolerated", "experimental.objects.tracking.smoothing.enabled",
        "experimental.objects.shape.align_with_slam", "experimental.grid.neighbour_rule", "grid.resolution_m", "slam.loop_closure.enabled",
    } <= keys
    assert main(["sweep", str(ABLATIONS[0]), "--dry-run"]) == 0
    assert "every configuration validated" in capsys.readouterr().out


def test_a_sweep_whose_base_is_itself_is_named_so(data):
    spec = _write(data, "selfbase.yaml", TINY.replace("  overrides: [", "  config: selfbase.yaml\n  overrides: [", 1))
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    assert str(err.value).count("\n") == 0 and "is this sweep file itself" in str(err.value)
