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
from objectmap.viz.canvas import Sheet
from objectmap.viz.figs_shapes import robust_hull
from objectmap.viz.figures import FIGURES, SIZES, fig_categories, fig_individuation, fig_shape_model, fig_slam
from objectmap.viz.placement import (
    LEGEND_MAX_COVER,
    Label,
    busy_pixels,
    distinct_colours,
    place_labels,
    place_legend,
)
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


def blank(path: Path) -> float:
    """Share of the PNG's pixels in rows or columns with nothing drawn (all near-white)."""
    from matplotlib.image import imread

    white = imread(path)[..., :3].min(axis=-1) >= 0.95
    return float(np.mean(white.all(axis=1)[:, None] | white.all(axis=0)[None, :]))


# Grids of panels are as tall as their panels need (at most their SIZES); the others are exactly their SIZES.
GRIDS = ("shape_model", "categories")


def fits(name: str, size: tuple[int, int]) -> bool:
    w, h = SIZES[name]
    return size == (w, h) if name not in GRIDS else size[0] <= w and size[1] <= h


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
    assert fits(spec.name, png_size(path.read_bytes()))
    assert inked(path) > 0.02  # drawn, not blank
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically: no temporary left behind


def test_grids_of_panels_are_as_tall_and_wide_as_their_panels_need(sim_folder, tmp_path):
    """Figures 3 and 4 hold no wide blank margins: the simulated run's single
    category draws one panel, not one panel in a four-panel canvas."""
    for name, draw in (("shape_model", fig_shape_model), ("categories", fig_categories)):
        path = draw(sim_folder, tmp_path / f"{name}.png")
        w, h = png_size(path.read_bytes())
        assert w * h < 0.8 * SIZES[name][0] * SIZES[name][1], name
        assert blank(path) < 0.2, name


# ------------------------------------------------------------ placement
def _panel(size_in: float = 4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_in, size_in), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_xlim(-5, 5)
    ax.set_ylim(-5, 5)
    return fig, ax


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _text_boxes(ax) -> list:
    """Where each label's text is drawn (an annotation's own extent includes its leader line)."""
    from matplotlib.text import Text

    renderer = ax.figure.canvas.get_renderer()
    return [Text.get_window_extent(t, renderer) for t in ax.texts]


def test_labels_cover_neither_data_nor_each_other():
    fig, ax = _panel()
    rng = np.random.default_rng(0)
    blob = rng.normal(0.0, 0.5, (400, 2))
    ax.scatter(blob[:, 0], blob[:, 1], s=6, color="black")
    # Six names crowded on the blob: drawn where each would first go, they would pile up on it.
    anchors = [(0.5, 0.0), (0.6, 0.2), (0.4, -0.2), (0.0, 0.6), (-0.5, 0.1), (0.1, -0.6)]
    fig.canvas.draw()
    busy = busy_pixels(fig)
    boxes = place_labels([Label(ax, f"T{i}", xy, 0.0, {"fontsize": 10}) for i, xy in enumerate(anchors)], busy)
    assert len(boxes) == len(anchors)
    for i, a in enumerate(boxes):
        assert busy.share(a) == 0.0
        assert not any(_overlap(a, b) for b in boxes[i + 1:])
    fig.canvas.draw()
    drawn = _text_boxes(ax)
    assert len(drawn) == len(anchors)
    for i, a in enumerate(drawn):
        assert not any(_overlap(a, b) for b in drawn[i + 1:])
    # Pushed off the blob, a label is tied to its point by a leader line.
    assert all(t.arrow_patch is not None for t in ax.texts)


def test_a_label_with_room_sits_next_to_its_point_without_a_leader():
    fig, ax = _panel()
    ax.plot([2.0], [2.0], marker="o", color="red")
    fig.canvas.draw()
    (box,) = place_labels([Label(ax, "T7", (2.0, 2.0), 0.3, {"fontsize": 10})], busy_pixels(fig))
    (text,) = ax.texts
    assert text.arrow_patch is None
    x, y = ax.transData.transform((2.0, 2.0))
    r = ax.transData.transform((2.3, 2.0))[0] - x
    assert box.y0 >= y + r - 1  # above the point, clear of its 0.3 m circle
    assert abs((box.x0 + box.x1) / 2 - x) < 1 and box.y0 - (y + r) < 10


def test_legend_takes_the_emptiest_place_or_goes_below_the_panel():
    fig, ax = _panel()
    xs, ys = np.meshgrid(np.linspace(-5, 5, 60), np.linspace(-5, 5, 60))
    full = np.column_stack((xs.ravel(), ys.ravel()))
    data = full[~((full[:, 0] < -1) & (full[:, 1] < -1))]  # everything but the lower left
    ax.scatter(data[:, 0], data[:, 1], s=4, color="black", label="walls")
    ax.plot([0, 1], [0, 1], color="red", label="trajectory")
    fig.canvas.draw()
    busy = busy_pixels(fig)
    place_legend(ax, busy, {"fontsize": 9})
    box = ax.get_legend().get_window_extent(fig.canvas.get_renderer())
    assert busy.share(box) <= LEGEND_MAX_COVER
    assert box.x1 < ax.bbox.x0 + ax.bbox.width / 2 and box.y1 < ax.bbox.y0 + ax.bbox.height / 2

    fig, ax = _panel()
    ax.imshow(np.random.default_rng(1).random((50, 50)), cmap="gray", extent=(-5, 5, -5, 5))
    ax.plot([0, 1], [0, 1], color="red", label="trajectory")
    ax.set_xlabel("x (m)")
    fig.canvas.draw()
    place_legend(ax, busy_pixels(fig), {"fontsize": 9})
    renderer = fig.canvas.get_renderer()
    box = ax.get_legend().get_window_extent(renderer)
    assert box.y1 <= ax.xaxis.get_tightbbox(renderer).y0  # below the tick labels and the x label


def test_a_sheet_places_labels_on_a_frozen_layout(tmp_path):
    """Sheet.save lays out, then places: the labels it drew still sit clear of each other in the PNG."""
    sheet = Sheet("timings")
    ax = sheet.fig.subplots(1, 1)
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 10)
    for i in range(5):
        ax.plot([5.0], [5.0 + 0.1 * i], marker="o", color="black")
        sheet.label(ax, f"object {i}", (5.0, 5.0 + 0.1 * i), clear_m=0.2)
    path = sheet.save(tmp_path / "labels.png")
    assert png_size(path.read_bytes()) == SIZES["timings"]
    fig = sheet.fig
    fig.canvas.draw()
    drawn = _text_boxes(ax)
    assert len(drawn) == 5
    for i, a in enumerate(drawn):
        assert not any(_overlap(a, b) for b in drawn[i + 1:])


def test_a_legend_below_its_panel_stays_on_the_canvas(tmp_path):
    """A panel with no empty corner: its legend goes below, and the layout makes room for it."""
    sheet = Sheet("scene")
    ax_left, ax = sheet.fig.subplots(1, 2)
    for a in (ax_left, ax):
        a.imshow(np.random.default_rng(2).random((40, 40)), cmap="gray", extent=(0, 10, 0, 10))
        a.set_aspect("equal")
        a.set_title("a title")
        a.set_xlabel("x (m)")
    for k in range(5):
        ax.plot([0, 10], [k, k], color=f"C{k}", label=f"line {k} with a long name")
    sheet.legend(ax)
    sheet.save(tmp_path / "below.png")
    renderer = sheet.fig.canvas.get_renderer()
    canvas = sheet.fig.bbox
    legend = ax.get_legend().get_window_extent(renderer)
    assert legend.y1 <= ax.xaxis.get_tightbbox(renderer).y0
    assert legend.y0 >= canvas.y0 and legend.x0 >= canvas.x0 and legend.x1 <= canvas.x1
    assert ax.title.get_window_extent(renderer).y1 <= canvas.y1  # the layout made room below, not above


def test_robust_hull_is_not_stretched_by_a_lone_outlier():
    xs, ys = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    square = np.column_stack((xs.ravel(), ys.ravel()))
    hull = robust_hull(np.vstack((square, [[5.0, 5.0]])))
    assert hull.max() <= 1.0 + 1e-9

    def area(p):
        x, y = p[:, 0], p[:, 1]
        return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))

    assert area(hull) > 0.9  # the dense square itself is kept
    line = np.column_stack((np.linspace(0, 2, 30), np.linspace(0, 1, 30)))
    ends = robust_hull(line)
    assert len(ends) == 2 and np.ptp(ends[:, 0]) > 1.8
    assert len(robust_hull(np.array([[0.0, 0.0], [1.0, 0.0]]))) == 2


def test_neighbouring_clusters_never_share_a_colour():
    centres = np.column_stack((np.arange(12) * 0.5, np.zeros(12)))
    palette = [f"C{k}" for k in range(10)]
    colours = distinct_colours(centres, palette, near=1.2)
    for i in range(12):
        for j in range(i + 1, 12):
            if abs(centres[i, 0] - centres[j, 0]) < 1.2:
                assert colours[i] != colours[j]
    assert len(set(distinct_colours(np.zeros((14, 2)), palette, near=1.0))) == 10  # a crowd uses every colour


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
        assert fits(spec.name, png_size(data))
        w, h = png_size(data)
        assert f'id="fig-{spec.name}"><img src="{src}" width="{w}" height="{h}"' in page  # drawn at its own size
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
