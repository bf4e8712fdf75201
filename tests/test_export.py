"""``objectmap export``: a run folder as mcap / ROS 2 / ROS 1 bags, read back
with rosbags' AnyReader.

The main run is the first 30 scans of the vendored ROS 1 bag excerpt (real
stamps, 768-beam scans), so the export can be checked against the input
message for message. The simulated run of tests/vizdata.py adds a classified
object, whose hull and category label the markers must carry.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import vizdata
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.typesys import Stores, get_typestore

from objectmap import open_log
from objectmap.cli import main
from objectmap.viz.export import (
    FORMATS,
    TOPICS,
    ExportError,
    default_output,
    export_run,
)
from objectmap.viz.run_folder import RunFolder, RunFolderError

SCANS = 30
BAG = "general_tracking_moving_head.bag"
LINE_STRIP, TEXT, DELETEALL = 4, 9, 3


@pytest.fixture(scope="module")
def bag_run(tmp_path_factory) -> Path:
    return vizdata.real_run(tmp_path_factory.mktemp("export_bag"), log=BAG, scans=SCANS)


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    return vizdata.simulated_run(tmp_path_factory.mktemp("export_sim"))


def read_back(path: Path) -> tuple[dict[str, list], dict[str, object]]:
    """{topic: [(record time ns, message)]} and {topic: connection} of a bag."""
    messages: dict[str, list] = defaultdict(list)
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = {c.topic: c for c in reader.connections}
        for conn, t, raw in reader.messages():
            messages[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
    return messages, conns


def stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


@pytest.mark.parametrize("fmt", FORMATS)
def test_export_round_trips(bag_run, tmp_path, fmt):
    out = tmp_path / {"mcap": "run.mcap", "ros2": "run_ros2", "ros1": "run.bag"}[fmt]
    result = export_run(bag_run, fmt, out)
    assert result.path == out and result.notes == ()
    msgs, conns = read_back(out)
    run = RunFolder(bag_run)
    stamps, poses = run.trajectory
    n = len(stamps)
    assert n == SCANS and set(msgs) == set(TOPICS)
    assert {t: len(m) for t, m in msgs.items()} == {"/map": 1, "/tf": n, "/scan": n, "/objects": n + 1,
                                                    "/trajectory": 1} == result.counts
    # /scan: the input's scans, stamped (header and record time) like the input.
    with open_log(vizdata.DATA / BAG) as reader:
        inputs = [s for _, s in zip(range(n), reader)]
    for (t_ns, scan), src in zip(msgs["/scan"], inputs):
        assert abs(stamp_s(scan.header) - src.stamp) < 1e-6 and abs(t_ns * 1e-9 - src.stamp) < 1e-6
        assert scan.header.frame_id == "laser" and len(scan.ranges) == src.num_beams == 768
        np.testing.assert_array_equal(scan.ranges, src.ranges.astype(np.float32))
        assert math.isclose(scan.angle_min, src.angles[0], abs_tol=1e-6)
        assert math.isclose(scan.angle_min + 767 * scan.angle_increment, src.angles[-1], abs_tol=1e-5)
    # /tf: map -> laser at each scan's optimized pose.
    for (_, tf), stamp, pose in zip(msgs["/tf"], stamps, poses):
        (tr,) = tf.transforms
        assert (tr.header.frame_id, tr.child_frame_id) == ("map", "laser")
        assert abs(stamp_s(tr.header) - stamp) < 1e-6
        q = tr.transform.rotation
        np.testing.assert_allclose([tr.transform.translation.x, tr.transform.translation.y,
                                    2 * math.atan2(q.z, q.w)], pose, atol=1e-6)
    # /map: the final grid, latched, at the first stamp.
    (t_map, grid), = msgs["/map"]
    image = run.map.image
    assert (grid.info.width, grid.info.height) == (image.shape[1], image.shape[0])
    assert math.isclose(grid.info.resolution, run.map.resolution, rel_tol=1e-6)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == pytest.approx(run.map.origin)
    data = np.asarray(grid.data).reshape(grid.info.height, grid.info.width)
    np.testing.assert_array_equal(data[::-1] == 100, image == 0)  # row 0 at the origin
    np.testing.assert_array_equal(data[::-1] == -1, image == 205)
    assert abs(t_map * 1e-9 - stamps[0]) < 1e-6
    if fmt == "ros1":
        assert conns["/map"].ext.latching == 1
    else:
        assert conns["/map"].ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL
    # /objects: per scan DELETEALL, then a body and a label per live tracker.
    for (_, array), frame in zip(msgs["/objects"], run.frames):
        assert array.markers[0].action == DELETEALL
        bodies = [m for m in array.markers if m.ns == "tracks"]
        labels = [m for m in array.markers if m.ns == "labels"]
        assert sorted(m.id for m in bodies) == sorted(m.id for m in labels) == sorted(t.id for t in frame.tracks)
        for m in bodies:
            t = next(t for t in frame.tracks if t.id == m.id)
            assert (m.pose.position.x, m.pose.position.y) == pytest.approx((t.x, t.y))
            assert m.type == (2 if t.moving else 3)
    assert sum(len(f.tracks) for f in run.frames) > 0
    # /trajectory: the whole path once, at the end.
    (t_path, path), = msgs["/trajectory"]
    assert len(path.poses) == n and abs(t_path * 1e-9 - stamps[-1]) < 1e-6
    np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y] for p in path.poses], poses[:, :2])


def test_markers_carry_hulls_and_category_labels(sim, tmp_path):
    msgs, _ = read_back(export_run(sim, "mcap", tmp_path / "sim.mcap").path)
    run = RunFolder(sim)
    (box,) = [o for o in run.objects if o.category is not None]
    # Once classified, the tracker's frame arrays carry its hull and its category in the label.
    classified = [a for _, a in msgs["/objects"][:-1]
                  if any(m.ns == "hulls" and m.id == box.id for m in a.markers)]
    assert classified
    last = classified[-1]
    (hull,) = [m for m in last.markers if m.ns == "hulls"]
    assert hull.type == LINE_STRIP and len(hull.points) >= 4
    assert (hull.points[0].x, hull.points[0].y) == (hull.points[-1].x, hull.points[-1].y)  # closed
    (label,) = [m for m in last.markers if m.ns == "labels" and m.id == box.id]
    assert label.type == TEXT and label.text == f"T{box.id} category {box.category}"
    # The final array is the world description: the classified object's hull and label, the mover's path.
    _, scene = msgs["/objects"][-1]
    kinds = {(m.ns, m.type) for m in scene.markers}
    assert ("scene_hulls", LINE_STRIP) in kinds and ("scene_trajectories", LINE_STRIP) in kinds
    assert [m.text for m in scene.markers if m.type == TEXT] == [f"category {box.category}"]


def test_without_the_log_there_is_no_scan_topic(sim, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(sim, moved)
    info = json.loads((moved / "run.json").read_text())
    info["input"]["path"] = str(tmp_path / "gone.clf")
    (moved / "run.json").write_text(json.dumps(info))
    result = export_run(moved, "ros1")
    assert result.path == default_output(moved, "ros1") == moved / "export.bag"
    assert "/scan" not in result.counts and "no longer there" in result.notes[0]
    msgs, _ = read_back(result.path)
    assert set(msgs) == set(TOPICS) - {"/scan"}


def test_export_command_prints_the_path_and_replaces_an_old_export(bag_run, tmp_path):
    out = tmp_path / "bag_ros2"
    for _ in range(2):  # the second run replaces the first folder
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["export", str(bag_run), "--format", "ros2", "--out", str(out)]) == 0
        assert buf.getvalue().strip() == str(out)
    assert (out / "metadata.yaml").is_file() and len(list(out.glob("*.db3"))) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["bag_ros2"]  # no temporary left behind


def test_bad_exports_give_clear_errors(bag_run, tmp_path, capsys):
    with pytest.raises(ExportError, match="expected one of mcap, ros2, ros1"):
        export_run(bag_run, "zip")
    (tmp_path / "a_folder").mkdir()
    assert main(["export", str(bag_run), "--format", "mcap", "--out", str(tmp_path / "a_folder")]) == 1  # an output path that cannot be used: the environment, exit 1
    assert "a_folder: is a folder" in capsys.readouterr().err
    not_a_bag = tmp_path / "not_a_bag"
    not_a_bag.mkdir()
    (not_a_bag / "notes.txt").write_text("mine")
    with pytest.raises(ExportError, match="not a ROS 2 bag folder; not replacing it"):
        export_run(bag_run, "ros2", not_a_bag)
    assert (not_a_bag / "notes.txt").read_text() == "mine"
    broken = tmp_path / "broken"
    shutil.copytree(bag_run, broken)
    (broken / "trajectory.tum").unlink()
    with pytest.raises(RunFolderError, match=r"trajectory\.tum: missing"):
        export_run(broken, "mcap")
    assert not (broken / "export.mcap").exists()
