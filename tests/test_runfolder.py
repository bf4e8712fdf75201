"""The run folder's one writer and one reader (objectmap.runfolder): what the
stages hand over is what lands in the folder, every field of tracks.jsonl is
read back the same way by eval and viz, and input checks live in objectmap.io."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from objectmap import Pipeline, load_config, open_log
from objectmap.eval.runfiles import read_tracks
from objectmap.io.errors import FormatError
from objectmap.run import execute
from objectmap.runfolder import RunFolderError
from objectmap.runfolder.reader import read_track_log, run_file
from objectmap.types import Pose, TrackStatus
from objectmap.viz.figs_objects import _moving_tracker, _still_object
from objectmap.viz.run_folder import RunFolder

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]


def _track(i, *, moving=False, kind="unknown", missed=0, vx=None, vy=None):
    return TrackStatus(id=i, x=float(i), y=0.5, radius=0.2, moving=moving, state="tracking", kind=kind,
                       missed=missed, vx=vx, vy=vy)


def _write_tracks(path: Path, frames: list[list[TrackStatus]], drop: tuple[str, ...] = ()) -> Path:
    lines = []
    for k, tracks in enumerate(frames):
        rows = [{n: v for n, v in t.to_json().items() if n not in drop} for t in tracks]
        lines.append(json.dumps({"stamp": 10.0 + k, "pose": [0.1 * k, 0.0, 0.0], "tracks": rows}))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_reader_keeps_every_field(tmp_path):
    path = _write_tracks(tmp_path / "tracks.jsonl", [
        [_track(1, moving=True, kind="mover", vx=0.5, vy=-0.25), _track(2, kind="object", missed=3)],
        [],
        [_track(2, kind="object", missed=4)],
    ])
    log = read_track_log(path)
    assert log.has_kind and log.has_missed
    assert [f.index for f in log.frames] == [0, 1, 2] and [f.stamp for f in log.frames] == [10.0, 11.0, 12.0]
    assert log.frames[2].pose == Pose(0.2, 0.0, 0.0)
    mover, still = log.frames[0].tracks
    assert (mover.kind, mover.missed, mover.vx, mover.vy, mover.moving) == ("mover", 0, 0.5, -0.25, True)
    assert (still.kind, still.missed, still.vx, still.radius) == ("object", 3, None, 0.2)
    rows = read_tracks(path)  # eval's arrays come from the same reader
    assert rows.kind.tolist() == ["mover", "object", "object"] and rows.missed.tolist() == [0, 3, 4]
    assert rows.scan.tolist() == [0, 0, 2] and rows.track_id.tolist() == [1, 2, 2]


def test_tracks_of_an_older_run_read_without_kind_or_missed(tmp_path):
    path = _write_tracks(tmp_path / "tracks.jsonl", [[_track(1, moving=True)]], drop=("kind", "missed"))
    log = read_track_log(path)
    assert not log.has_kind and not log.has_missed
    assert log.frames[0].tracks[0].kind == "unknown"
    rows = read_tracks(path)
    assert rows.kind is None and rows.missed is None


@pytest.mark.parametrize("field, value, said", [("kind", "walker", "kind must be one of"),
                                                ("missed", -1, "missed must be a count"),
                                                ("missed", True, "missed must be a count"),
                                                ("x", "left", "could not convert")])
def test_a_bad_track_field_is_named_with_file_and_line(tmp_path, field, value, said):
    path = _write_tracks(tmp_path / "tracks.jsonl", [[_track(1)], [_track(2)]])
    lines = path.read_text().splitlines()
    rec = json.loads(lines[1])
    rec["tracks"][0][field] = value
    path.write_text(lines[0] + "\n" + json.dumps(rec) + "\n")
    with pytest.raises(RunFolderError, match=f"tracks.jsonl:2: .*{said}"):
        read_track_log(path)


def test_figures_pick_the_mover_by_kind_not_by_the_moving_flag(tmp_path):
    # Tracker 2 is "moving now" in every frame but never a mover (clutter that
    # jitters); tracker 1 is the mover eval scores, moving in one frame only.
    frames = [[_track(1, moving=k == 0, kind="mover"), _track(2, moving=True)] for k in range(4)]
    _write_tracks(tmp_path / "tracks.jsonl", frames)
    assert _moving_tracker(RunFolder(tmp_path)) == 1
    # a run of an older objectmap has no kind: then the moving flag is all there is
    _write_tracks(tmp_path / "tracks.jsonl", frames, drop=("kind",))
    assert _moving_tracker(RunFolder(tmp_path)) == 2


def test_a_mover_standing_at_its_end_is_not_the_still_object(tmp_path):
    def obj(i, kind):
        return {"id": i, "first_stamp": 0.0, "last_stamp": 1.0, "state": "ended", "moving": False, "kind": kind,
                "category": None, "trajectory": [[0.0, 1.0, 2.0]], "shape_model": [[0.0, 0.0], [0.1, 0.0]]}

    (tmp_path / "objects.json").write_text(json.dumps({"objects": [obj(1, "mover"), obj(2, "unknown")]}))
    run = RunFolder(tmp_path)
    assert [o.kind for o in run.objects] == ["mover", "unknown"]
    assert _still_object(run).id == 2
    (tmp_path / "objects.json").write_text(json.dumps({"objects": [obj(1, "walker")]}))
    with pytest.raises(RunFolderError, match=r"objects\[0\]: kind must be one of"):
        RunFolder(tmp_path).objects


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    with open_log(DATA / "mit-csail-head.clf.gz") as log:
        scans = list(itertools.islice(log, 40))
    pipe = Pipeline(load_config(overrides=["slam.loop_closure.enabled=false"]))
    execute(pipe, scans, out)
    return pipe, out


def test_the_writer_writes_what_the_stages_hand_over(short_run):
    pipe, out = short_run
    assert pipe.slam.graph is not None and pipe.slam.graph.num_keyframes > 1
    assert (out / "graph.g2o").read_text() == pipe.slam.graph.to_g2o()
    for name, data in pipe.objects.outputs(pipe.slam).items():
        assert json.loads((out / name).read_text()) == json.loads(json.dumps(data)), name
    info = json.loads((out / "run.json").read_text())
    assert (out / "config.yaml").read_text().startswith(f"# run_id: {info['run_id']}\n")
    assert set(info["files"]) == set(info["outputs"]) - {"run.json"}


def test_graph_and_scene_stages_do_not_import_the_file_writers():
    import ast

    modules = [*sorted((REPO / "objectmap/slam/graph").glob("*.py")), REPO / "objectmap/objects/scene.py"]
    assert REPO / "objectmap/slam/graph/pose_graph.py" in modules
    for module in modules:
        tree = ast.parse(module.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & {"objectmap.io.atomic", "objectmap.io.mapfile", "objectmap.io.tum"}, module


def test_a_file_of_another_run_is_refused(short_run, tmp_path):
    _, out = short_run
    assert len(read_tracks(run_file(out, "tracks.jsonl")).stamps) == 40
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for p in out.iterdir():
        (mixed / p.name).write_bytes(p.read_bytes())
        os.utime(mixed / p.name, ns=(p.stat().st_atime_ns, p.stat().st_mtime_ns))
    assert run_file(mixed, "trajectory.tum") == mixed / "trajectory.tum"  # a faithful copy reads
    (mixed / "trajectory.tum").write_text((mixed / "trajectory.tum").read_text()[:-1] + " \n")
    with pytest.raises(RunFolderError, match="refusing to mix runs"):
        run_file(mixed, "trajectory.tum")


def test_input_checks_live_in_io_without_the_run_folder(tmp_path):
    from objectmap.io.inputs import check_input_file

    fifo = tmp_path / "laser"
    os.mkfifo(fifo)
    with pytest.raises(FormatError, match="is a FIFO, not a log file"):
        check_input_file(fifo)
    with pytest.raises(FormatError, match="no such file"):
        check_input_file(tmp_path / "absent.clf")
    assert check_input_file(DATA / "fr079-excerpt.clf") == DATA / "fr079-excerpt.clf"
    code = "import sys, objectmap.io; sys.exit('objectmap.runfolder' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          check=False).returncode == 0


def test_labels_round_trip_through_the_writer_and_reader(short_run):
    from objectmap.run import read_labels

    _, out = short_run
    stamps, rows = read_labels(out / "labels.npz")
    assert len(stamps) == len(rows) == 40 and np.all(np.diff(stamps) > 0)
