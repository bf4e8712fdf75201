"""Figures, the run-folder reader and the HTML report (objectmap.viz).

Two small run folders are built once (tests/vizdata.py): a simulated room
where a box is circled until it founds a category while a person walks by,
and the first 60 scans of the MIT CSAIL excerpt. Every figure is drawn from
the first; the report is written from the second and opened in headless
Chromium when it is installed.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import vizdata
import yaml

from objectmap.cli import main
from objectmap.types import ReadingLabel
from objectmap.viz.figures import FIGURES, SIZES, fig_individuation, fig_slam
from objectmap.viz.report import SECTIONS, metrics_section
from objectmap.viz.run_folder import RunFolder, RunFolderError

CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    return vizdata.simulated_run(tmp_path_factory.mktemp("viz_sim"))


@pytest.fixture(scope="module")
def sim_folder(sim) -> RunFolder:
    """One reader for the figure tests, so the log and the JSON files are parsed once."""
    return RunFolder(sim)


@pytest.fixture(scope="module")
def real(tmp_path_factory) -> Path:
    run = vizdata.real_run(tmp_path_factory.mktemp("viz_real"))
    # An evaluation as `objectmap eval all` leaves it (flat metrics; NaN written as null).
    (run / "eval.json").write_text(json.dumps({"metrics": {"slam.ate_rmse_m": 0.0123, "tracking.mota": None}}))
    (run / "eval.md").write_text("| metric | value |\n| --- | --- |\n| `slam.ate_rmse_m` | 0.0123 |\n")
    return run


@pytest.fixture(scope="module")
def report(real: Path, tmp_path_factory) -> tuple[Path, str, Path]:
    """``objectmap report`` on the real run: (page, what it printed, kept figures)."""
    figures = tmp_path_factory.mktemp("viz_report_figures")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["report", str(real), "--figures", str(figures)])
    assert status == 0
    return real / "report.html", out.getvalue(), figures


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def inked(path: Path) -> float:
    """Fraction of the PNG's pixels that are not white."""
    from matplotlib.image import imread

    img = imread(path)
    return float(np.mean(img[..., :3].min(axis=-1) < 0.95))


# ------------------------------------------------------------ the reader
def test_run_folder_reads_back_what_the_run_wrote(sim):
    run = RunFolder(sim)
    info = json.loads((sim / "run.json").read_text())
    stamps, _ = run.trajectory
    assert len(stamps) == len(run.frames) == len(run.labels[1]) == info["counts"]["scans"]
    meta = yaml.safe_load((sim / "map.yaml").read_text())
    assert run.map.resolution == meta["resolution"] and run.map.origin == tuple(meta["origin"][:2])
    grid = run.map.occupancy()  # ROS values, row 0 at the origin: the PGM upside down
    assert grid.shape == run.map.shape
    np.testing.assert_array_equal(grid[::-1] == 100, run.map.image == 0)
    np.testing.assert_array_equal(grid[::-1] == 0, run.map.image == 254)
    # graph.g2o: one vertex per keyframe; the non-sequential factors are the accepted loop closures.
    assert len(run.graph.keys) == info["counts"]["keyframes"]
    assert len(run.graph.loop_closures) == info["counts"]["loop_closures"] > 0
    # The scenario's entities: the box founds a category, the person is the mover.
    assert len(run.categories) == 1 and run.categories[0].members
    assert len(run.scene.of_kind("moving")) == 1 and len(run.scene.of_kind("classified")) == 1
    assert run.scene.static.n_cells == int(run.scene.permanent_mask().sum()) > 100
    # The simulator's truth.tum next to the log is found, and the log can be re-read.
    assert run.log_problem is None and run.log_path == sim.parent / "sim" / "log.clf"
    assert run.truth_trajectory is not None and run.truth_trajectory[0] == sim.parent / "sim" / "truth.tum"


def test_readings_reproject_the_log_with_the_runs_labels(sim):
    """Static readings re-read from the log land on occupied cells of the map."""
    run = RunFolder(sim)
    k = len(run.frames) // 2
    (r,) = run.readings([k]).values()
    assert len(r.points) == np.count_nonzero(run.labels[1][k] >= 0)
    static = r.points[r.labels == ReadingLabel.STATIC]
    m = run.map
    left, _, _, top = m.extent()
    cols = ((static[:, 0] - left) / m.resolution).astype(int)
    rows = ((top - static[:, 1]) / m.resolution).astype(int)
    # Within one cell of an occupied (black) pixel: endpoints sit on cell edges.
    occupied = m.image < 100
    near = np.zeros_like(occupied)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near |= np.roll(np.roll(occupied, dr, axis=0), dc, axis=1)
    assert len(static) > 50
    assert near[rows, cols].mean() > 0.95


def test_objects_json_splits_each_shape_model_into_its_snapshots(sim):
    doc = json.loads((sim / "objects.json").read_text())
    cap = RunFolder(sim).config.objects.shape.max_model_snapshots
    modelled = 0
    for o in doc["objects"]:
        sizes = o["shape_snapshot_sizes"]
        if o["shape_model"] is None:
            assert sizes is None
            continue
        modelled += 1
        assert sum(sizes) == len(o["shape_model"]) and min(sizes) >= 1 and len(sizes) <= cap
    assert modelled >= 1
    box = next(o for o in RunFolder(sim).objects if o.category is not None)
    assert len(box.shape_snapshots) >= 6  # one per bearing bucket at least
    np.testing.assert_array_equal(np.concatenate(box.shape_snapshots), box.shape_model)


# ------------------------------------------------------------ figures
@pytest.mark.parametrize("spec", FIGURES, ids=[s.name for s in FIGURES])
def test_each_figure_is_a_png_of_its_size(sim_folder, tmp_path, spec):
    path = spec.draw(sim_folder, tmp_path / spec.filename)
    assert path == tmp_path / spec.filename
    assert png_size(path.read_bytes()) == SIZES[spec.name]
    assert inked(path) > 0.02  # drawn, not blank
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically: no temporary left behind


def test_slam_figure_compares_with_the_truth_when_there_is_one(sim, tmp_path):
    from objectmap.viz.figures import truth_error

    stamps, errors, ate = truth_error(RunFolder(sim))
    assert len(stamps) == len(errors) == len(RunFolder(sim).trajectory[0])
    assert 0 < ate.rmse_m < 0.05  # the synthetic run localizes to centimetres
    with pytest.raises(RunFolderError, match="no such truth file"):
        fig_slam(RunFolder(sim, truth=tmp_path / "absent.tum"), tmp_path / "slam.png")


def _moved_copy(run: Path, dest: Path, log: str) -> Path:
    """The run folder copied, with run.json naming another input log."""
    shutil.copytree(run, dest)
    info = json.loads((dest / "run.json").read_text())
    info["input"]["path"] = log
    (dest / "run.json").write_text(json.dumps(info))
    return dest


def test_a_run_whose_log_is_gone_or_changed_still_draws(sim, tmp_path):
    gone = RunFolder(_moved_copy(sim, tmp_path / "gone", str(tmp_path / "nowhere.clf")))
    assert "no longer there" in gone.log_problem
    with pytest.raises(RunFolderError, match="cannot re-read the input log"):
        next(gone.scans())
    path = fig_individuation(gone, tmp_path / "fig1.png")
    assert png_size(path.read_bytes()) == SIZES["individuation"]
    other = tmp_path / "other.clf"
    other.write_text("# another log\n")
    changed = RunFolder(_moved_copy(sim, tmp_path / "changed", str(other)))
    assert "has changed since the run" in changed.log_problem


def test_missing_or_bad_files_give_clear_errors(sim, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(sim, broken)
    # Files are rewritten by hand below: without run.json's record of what the
    # run wrote (as before runs kept one), or the readers would refuse them as
    # not the run's own (tests/test_hardening.py).
    info = json.loads((broken / "run.json").read_text())
    del info["files"]
    (broken / "run.json").write_text(json.dumps(info))
    (broken / "map.yaml").unlink()
    with pytest.raises(RunFolderError, match=r"map\.yaml: missing"):
        fig_individuation(RunFolder(broken), tmp_path / "x.png")
    (broken / "objects.json").write_text('{"objects": [{"id": 1}]}')
    with pytest.raises(RunFolderError, match=r"objects\.json: objects\[0\]: missing key 'trajectory'"):
        _ = RunFolder(broken).objects
    (broken / "tracks.jsonl").write_text('{"stamp": 1.0, "pose": [0, 0, 0]}\n')
    with pytest.raises(RunFolderError, match=r"tracks\.jsonl:1: .*missing key 'tracks'"):
        _ = RunFolder(broken).frames
    (broken / "graph.g2o").write_text("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n")
    with pytest.raises(RunFolderError, match=r"graph\.g2o: EDGE_SE2 0 7 names a vertex"):
        _ = RunFolder(broken).graph
    with pytest.raises(RunFolderError, match="not a folder"):
        RunFolder(tmp_path / "absent")


def test_report_command_on_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "config.yaml").write_text("{}\n")
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("objectmap: error: ") and "run.json: missing" in err
    assert not (tmp_path / "report.html").exists()


# ------------------------------------------------------------ the report
def test_report_holds_every_section_and_only_inline_data(report, real):
    page_path, printed, figures = report
    assert printed.strip() == str(page_path)
    page = page_path.read_text()
    for section in SECTIONS:
        assert f'<section id="{section}">' in page
    srcs = re.findall(r'\bsrc="([^"]*)"', page)
    assert len(srcs) == len(FIGURES)
    for spec, src in zip(FIGURES, srcs, strict=True):
        assert src.startswith("data:image/png;base64,")
        data = base64.b64decode(src.split(",", 1)[1])
        assert png_size(data) == SIZES[spec.name]
        assert data == (figures / spec.filename).read_bytes()  # the kept PNGs are the embedded ones
    # Nothing is fetched: no external URL anywhere, links are in-page anchors.
    assert not re.search(r"(?:src|href)=\"(?:https?:|//|file:)", page)
    assert all(h.startswith("#") for h in re.findall(r'href="([^"]*)"', page))
    # Configuration verbatim, counts and timings from run.json, metrics from eval.json/eval.md.
    import html

    assert html.escape((real / "config.yaml").read_text()) in page
    info = json.loads((real / "run.json").read_text())
    assert f'<tr><td>scans</td><td class="num">{info["counts"]["scans"]}</td></tr>' in page
    for stage in info["stage_seconds"]:
        assert f"<td>{stage}</td>" in page
    assert '<td>slam.ate_rmse_m</td><td class="num">0.0123</td>' in page
    assert "<td>tracking.mota</td><td>–</td>" in page
    assert "eval.md (every stage" in page


def test_metrics_section_says_how_to_get_metrics_when_there_are_none(sim):
    assert "objectmap eval all" in metrics_section(RunFolder(sim))


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (apt-get install chromium)")
def test_report_renders_in_headless_chromium_with_every_image_loaded(report, tmp_path):
    page_path, _, _ = report
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
           page_path.as_uri()]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    m = re.search(r'<body[^>]*data-loaded="(\d+)/(\d+)"', done.stdout)
    assert m, "the page's load script did not run: " + done.stdout[:500]
    assert int(m.group(1)) == int(m.group(2)) == len(FIGURES)
