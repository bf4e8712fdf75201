import gzip
import json
from pathlib import Path

import pytest

from objectmap.cli import main

DATA = Path(__file__).parent / "data"


def _head(tmp_path, n):
    lines = gzip.open(DATA / "mit-csail-head.clf.gz", "rt").read().splitlines(keepends=True)
    keep = [l for l in lines if l.startswith("#")] + [l for l in lines if l.startswith("FLASER")][:n]
    path = tmp_path / "head.clf"
    path.write_text("".join(keep))
    return path, keep


def test_run_writes_outputs_and_says_where(tmp_path, capsys):
    log, _ = _head(tmp_path, 30)
    out = tmp_path / "out"
    assert main(["run", str(log), "--out", str(out), "--quiet", "--set", "slam.loop_closure.enabled=false"]) == 0
    said = capsys.readouterr().out
    assert "30 scans" in said and str(out.resolve()) in said
    assert (out / "trajectory.tum").exists() and (out / "config.yaml").exists()
    assert "enabled: false" in (out / "config.yaml").read_text()


def test_broken_log_names_file_and_line_and_exits_2(tmp_path, capsys):
    log, lines = _head(tmp_path, 10)
    fields = lines[7].split()
    fields[5] = "1.3x"
    lines[7] = " ".join(fields) + "\n"
    log.write_text("".join(lines))
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{log}:8:" in err and "1.3x" in err and "Traceback" not in err
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["status"] == "error"


def test_skip_bad_lines_counts_and_reports(tmp_path, capsys):
    log, lines = _head(tmp_path, 12)
    lines[6] = lines[6][: len(lines[6]) // 2] + "\n"  # a truncated line
    log.write_text("".join(lines))
    out = tmp_path / "o"
    assert main(["run", str(log), "--out", str(out), "--quiet", "--skip-bad-lines",
                 "--set", "slam.loop_closure.enabled=false"]) == 0
    assert "skipped 1 bad line" in capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["skipped_lines"] == 1 and run["counts"]["scans"] == 11


def test_bad_override_exits_2_naming_the_key(tmp_path, capsys):
    log, _ = _head(tmp_path, 3)
    assert main(["run", str(log), "--out", str(tmp_path / "o"), "--set", "objects.tracking.delta_T_m=-1"]) == 2
    assert "objects.tracking.delta_T_m" in capsys.readouterr().err


def test_empty_file_is_an_error(tmp_path, capsys):
    empty = tmp_path / "empty.clf"
    empty.write_text("")
    assert main(["info", str(empty)]) == 2
    assert "empty.clf" in capsys.readouterr().err


def test_config_show_prints_effective_config(capsys):
    assert main(["config", "show", "--set", "objects.individuation.delta_I_m=0.4"]) == 0
    text = capsys.readouterr().out
    assert "delta_I_m: 0.4" in text and "delta_T_m: 1.0" in text


def test_info_summarises(capsys):
    assert main(["info", str(DATA / "general_tracking_moving_head.bag")]) == 0
    text = capsys.readouterr().out
    assert "scans:         75" in text and "270.0°" in text and "odometry:      yes" in text


@pytest.mark.parametrize("cmd", ["run", "demo", "info", "config", "eval"])
def test_help_has_an_example(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main([cmd, "--help"])
    assert exc.value.code == 0
    assert "example:" in capsys.readouterr().out


def test_eval_relations(tmp_path, capsys):
    from objectmap.io.tum import write_tum
    import numpy as np

    write_tum(tmp_path / "t.tum", np.array([1.0, 2.0]), np.array([[0, 0, 0], [1, 0, 0.1]]))
    (tmp_path / "r.relations").write_text("1.0 2.0 1.0 0 0 0 0 0.1\n")
    assert main(["eval", "relations", str(tmp_path / "t.tum"), str(tmp_path / "r.relations"),
                 "--json", str(tmp_path / "e.json")]) == 0
    assert "| translation (m) | 0.0000" in capsys.readouterr().out
    assert json.loads((tmp_path / "e.json").read_text())["count"] == 1


def test_category_library_persists_across_runs(tmp_path, capsys):
    from objectmap.objects.categorization import CategoryLibrary

    log, _ = _head(tmp_path, 20)
    lib = tmp_path / "categories.json"
    args = ["run", str(log), "--quiet", "--categories", str(lib), "--set", "slam.loop_closure.enabled=false"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert CategoryLibrary.load(lib).categories == ()  # a corridor excerpt founds no category, but the file exists
    lib.write_text('{"version": 1, "categories": "nope"}')
    assert main(args + ["--out", str(tmp_path / "b")]) == 2
    assert "categories.json" in capsys.readouterr().err


def test_demo_simulates_runs_scores_and_reports(tmp_path, capsys):
    """The demo's whole chain on a short stretch of the built-in lab."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration-s", "6", "--quiet"]) == 0
    printed = capsys.readouterr().out
    for name in ("sim/log.clf", "sim/truth.npz", "trajectory.tum", "labels.npz", "eval.md", "eval.json", "report.html"):
        assert (out / name).is_file(), name
    assert "simulated 'lab'" in printed and "report: " in printed
    metrics = json.loads((out / "eval.json").read_text())["metrics"]
    assert metrics["slam.ate_rmse_m"] < 0.05  # a 6 s stretch of a well-featured room


def test_run_json_reports_memory(tmp_path):
    """A user reprocessing a long log wants to know what it held: peak RSS and the grid's size."""
    log, _ = _head(tmp_path, 20)
    out = tmp_path / "o"
    assert main(["run", str(log), "--out", str(out), "--quiet", "--set", "slam.loop_closure.enabled=false"]) == 0
    mem = json.loads((out / "run.json").read_text())["memory"]
    assert mem["peak_rss_mb"] is None or mem["peak_rss_mb"] > 10
    assert mem["grid_cells"] > 1000 and mem["grid_record_entries"] > 1000
