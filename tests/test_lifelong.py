"""Lifelong mapping (issue 25): the saved state, continue, localize, ROS maps as priors."""

import dataclasses
import hashlib
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from objectmap import Pipeline, load_config, open_log
from objectmap.cli import main
from objectmap.errors import EXIT_BAD_INPUT
from objectmap.eval import read_relations, relation_errors
from objectmap.eval.relations import Relations
from objectmap.io.mapfile import write_map
from objectmap.lifelong import PriorError, open_prior, parse_initial_pose
from objectmap.slam.mapping import Slam
from objectmap.slam.relocalize import Localizer
from objectmap.slam.state import Parts, StateError, load_state, save_state
from objectmap.types import CellLabel, Pose, PoseQuality, Scan

DATA = Path(__file__).parent / "data"
LOG = DATA / "mit-csail-head.clf.gz"
SPLIT, END = 75, 150  # session A: scans [0, SPLIT), session B: [SPLIT, END)


def _cfg(*extra):
    return load_config(overrides=["objects.enabled=false", *extra])


@pytest.fixture(scope="module")
def scans():
    with open_log(LOG) as log:
        return list(itertools.islice(log, END))


def _run(cfg, scans, slam=None):
    pipe = Pipeline(cfg, slam=slam)
    for s in scans:
        pipe.step(s)
    pipe.finish()
    return pipe


@pytest.fixture(scope="module")
def session_a(scans):
    return _run(_cfg(), scans[:SPLIT])


@pytest.fixture(scope="module")
def whole(scans):
    return _run(_cfg(), scans)


@pytest.fixture(scope="module")
def saved_a(session_a, tmp_path_factory):
    folder = tmp_path_factory.mktemp("state_a")
    save_state(session_a.slam.state_arrays(), folder)
    return folder


@pytest.fixture(scope="module")
def saved_whole(whole, tmp_path_factory):
    folder = tmp_path_factory.mktemp("state_whole")
    save_state(whole.slam.state_arrays(), folder)
    return folder


def _relations(stamps):
    rel = read_relations(DATA / "mit-csail-head.relations")
    inside = (rel.t2 <= stamps[-1] + 1e-3) & (rel.t1 >= stamps[0] - 1e-3)
    return Relations(rel.t1[inside], rel.t2[inside], rel.deltas[inside], rel.source)


# ------------------------------------------------------------------ the state
def test_state_round_trip_gives_the_same_grid_graph_and_trajectory(session_a, saved_a):
    state = load_state(saved_a)
    slam = Slam(_cfg().slam, _cfg().grid)
    slam.resume(state.arrays)
    a = session_a.slam
    for mine, theirs in zip(slam.grid.arrays(), a.grid.arrays()):
        assert np.array_equal(mine, theirs)
    assert slam.grid.origin == a.grid.origin
    assert slam.grid.stats() == a.grid.stats()
    assert np.array_equal(slam.grid.cell_labels(), a.grid.cell_labels())
    mine, theirs = slam.grid.state_arrays(), a.grid.state_arrays()
    assert mine.keys() == theirs.keys() and all(np.array_equal(mine[k], theirs[k]) for k in mine)
    ga, gb = a.graph.state_arrays(), slam.graph.state_arrays()
    for k in ("kf_keys", "f_kind", "f_ij", "f_measured", "f_covariance", "f_active", "f_rejected_by"):
        assert np.array_equal(ga[k], gb[k]), k
    # one iSAM2 step from the saved optimum stays on it
    assert np.abs(ga["kf_poses"] - gb["kf_poses"]).max() < 1e-4
    assert slam.trajectory.stamps == a.trajectory.stamps
    assert slam.trajectory.keys == a.trajectory.keys
    assert slam.counts.keyframes == a.counts.keyframes


def test_a_state_of_version_1_with_dense_cells_still_loads(session_a, tmp_path):
    # Version 1 saved the grid's cells as two dense arrays over the bounding box; version 2 saves its tiles.
    arrays = dict(session_a.slam.state_arrays())
    for k in [k for k in arrays if k.startswith("grid_tile_")] + ["grid_shape"]:
        del arrays[k]
    arrays["grid_logodds"], arrays["grid_flags"] = session_a.slam.grid.arrays()
    save_state(arrays, tmp_path)
    (tmp_path / "state.json").write_text(json.dumps({**json.loads((tmp_path / "state.json").read_text()), "version": 1}))
    slam = Slam(_cfg().slam, _cfg().grid)
    slam.resume(load_state(tmp_path).arrays)
    for mine, theirs in zip(slam.grid.arrays(), session_a.slam.grid.arrays()):
        assert np.array_equal(mine, theirs)
    assert slam.grid.stats() == session_a.slam.grid.stats()


def test_state_files_are_plain_arrays_with_a_manifest(saved_a):
    manifest = json.loads((saved_a / "state.json").read_text())
    assert manifest["format"] == "objectmap-state" and manifest["version"] == 2
    data = (saved_a / "state.npz").read_bytes()
    assert manifest["sha256"] == hashlib.sha256(data).hexdigest() and manifest["bytes"] == len(data)
    with np.load(saved_a / "state.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
        assert set(z.files) == set(manifest["arrays"])


def test_arrays_saved_in_parts_load_as_one_array(tmp_path):
    # Parts are written one after another into one .npy member: np.load reads them back as the joined array.
    parts = (np.arange(5, dtype=np.int16), np.empty(0, dtype=np.int16), np.array([-7, 300], dtype=np.int16))
    saved = {"joined": Parts(parts, np.dtype(np.int16)), "empty": Parts((), np.dtype(np.uint8)),
             "plain": np.eye(3), "grid": np.arange(12, dtype=np.uint8).reshape(3, 4)[:, 1:3]}
    save_state(saved, tmp_path)
    arrays = load_state(tmp_path).arrays
    assert arrays["joined"].dtype == np.int16 and arrays["joined"].tolist() == [0, 1, 2, 3, 4, -7, 300]
    assert arrays["empty"].dtype == np.uint8 and arrays["empty"].shape == (0,)
    assert np.array_equal(arrays["plain"], np.eye(3)) and np.array_equal(arrays["grid"], saved["grid"])
    manifest = json.loads((tmp_path / "state.json").read_text())
    assert manifest["arrays"]["joined"] == {"dtype": "int16", "shape": [7]}
    assert np.array_equal(np.asarray(saved["joined"]), arrays["joined"])


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


@pytest.mark.parametrize("damage, file, words", [
    (lambda d: (d / "state.npz").write_bytes((d / "state.npz").read_bytes()[:1000]), "state.npz", "damaged"),
    (lambda d: (d / "state.json").write_text("{not json"), "state.json", "not JSON"),
    (lambda d: (d / "state.json").write_text(json.dumps({**json.loads((d / "state.json").read_text()), "version": 99})),
     "state.json", "version 99"),
    (lambda d: (d / "state.json").write_text(json.dumps({"format": "something-else"})), "state.json", "not an objectmap state"),
    (lambda d: (d / "state.npz").unlink(), "state.npz", "missing"),
    (lambda d: (d / "state.json").unlink(), "state.json", "no saved state"),
])
def test_damaged_or_foreign_state_is_refused_naming_the_file(saved_a, tmp_path, damage, file, words):
    folder = _copy(saved_a, tmp_path / "run")
    damage(folder)
    with pytest.raises(StateError) as err:
        load_state(folder)
    assert str(folder / file) in str(err.value) and words in str(err.value)


def test_npz_that_matches_its_checksum_but_lacks_arrays_is_refused(saved_a, tmp_path):
    folder = _copy(saved_a, tmp_path / "run")
    arrays = dict(load_state(folder).arrays)
    del arrays["kf_points"]
    save_state(arrays, folder)
    with pytest.raises(StateError, match="state.npz: cannot be used"):
        open_prior(folder, _cfg(), localize=False)


def test_a_pickled_array_is_never_loaded(saved_a, tmp_path):
    folder = _copy(saved_a, tmp_path / "run")
    np.savez(folder / "state.npz", kf_keys=np.array([object()], dtype=object))
    data = (folder / "state.npz").read_bytes()
    manifest = json.loads((folder / "state.json").read_text())
    manifest.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest(),
                    arrays={"kf_keys": {"dtype": "object", "shape": [1]}})
    (folder / "state.json").write_text(json.dumps(manifest))
    with pytest.raises(StateError, match="damaged: cannot read the arrays"):
        load_state(folder)


# ------------------------------------------------------------------ continue
def test_continue_extends_the_graph_and_matches_one_whole_run(scans, saved_a, session_a, whole):
    prior = open_prior(saved_a, _cfg(), localize=False)
    pipe = _run(_cfg(), scans[SPLIT:], slam=prior.slam)
    slam = pipe.slam
    k_a = session_a.slam.counts.keyframes
    assert slam.counts.keyframes > k_a
    # the first new keyframe hangs on the last saved one
    g = slam.graph.state_arrays()
    assert any(tuple(ij) == (k_a - 1, k_a) for ij in g["f_ij"].tolist())
    stamps, poses = slam.poses()
    assert len(stamps) == END and np.all(np.diff(stamps) > 0)
    ref_stamps, ref_poses = whole.slam.poses()
    rel = _relations(stamps)
    two = relation_errors(rel, stamps, poses)
    one = relation_errors(rel, ref_stamps, ref_poses)
    assert two.count == one.count >= 50
    # measured 0.0204 m (two sessions) and 0.0206 m (one run) on this excerpt
    assert two.trans_mean_m < 1.2 * one.trans_mean_m


def test_continue_refuses_another_grid_resolution(saved_a):
    with pytest.raises(StateError, match="grid.resolution_m"):
        open_prior(saved_a, _cfg("grid.resolution_m=0.1"), localize=False)


# ------------------------------------------------------------------ localize
def _localize(prior_slam, scans):
    pipe = _run(_cfg(), scans, slam=prior_slam)
    return pipe.slam


def test_localize_from_a_given_pose_tracks_the_whole_run(scans, whole, saved_whole):
    ref_stamps, ref_poses = whole.slam.poses()
    start = Pose.from_array(ref_poses[SPLIT])
    prior = open_prior(saved_whole, _cfg(), localize=True, initial_pose=start)
    loc = _localize(prior.slam, scans[SPLIT:])
    assert isinstance(loc, Localizer)
    stamps, poses = loc.poses()
    assert np.array_equal(stamps, ref_stamps[SPLIT:])
    err = np.hypot(*(poses[:, :2] - ref_poses[SPLIT:, :2]).T)
    assert loc.report()["scans_not_localized"] == 0
    assert np.median(err) < 0.1, f"median pose error {np.median(err):.3f} m"
    # the frozen map is unchanged by localization
    assert np.array_equal(loc.grid.state_arrays()["grid_tile_logodds"], load_state(saved_whole).arrays["grid_tile_logodds"])


def test_localize_without_a_start_finds_it_by_global_search(scans, whole, saved_whole):
    _, ref_poses = whole.slam.poses()
    prior = open_prior(saved_whole, _cfg(), localize=True)
    loc = _localize(prior.slam, scans[SPLIT:SPLIT + 30])
    report = loc.report()
    assert report["start"]["source"] == "global_search"
    first = report["start"]["scan"] - scans[SPLIT].index
    _, poses = loc.poses()
    err = np.hypot(*(poses[first:, :2] - ref_poses[SPLIT + first:SPLIT + 30, :2]).T)
    assert err.max() < 0.3


def test_localize_recovers_when_lost_and_says_so(scans, whole, saved_whole):
    _, ref_poses = whole.slam.poses()
    prior = open_prior(saved_whole, _cfg(), localize=True, initial_pose=Pose.from_array(ref_poses[SPLIT]))
    jump = Pose(3.0, -2.0, math.radians(60))  # the wheels report a kidnapping from scan 10 on
    fed = [s if i < 10 else dataclasses.replace(s, odometry=jump.compose(s.odometry))
           for i, s in enumerate(scans[SPLIT:])]
    loc = _localize(prior.slam, fed)
    report = loc.report()
    assert report["times_lost"] >= 1 and report["recovered"] == report["times_lost"]
    lost = report["lost"][0]
    assert lost["recovered_scan"] > lost["scan"]
    _, poses = loc.poses()
    back = lost["recovered_scan"] - scans[SPLIT].index
    err = np.hypot(*(poses[back:, :2] - ref_poses[SPLIT + back:, :2]).T)
    assert np.median(err) < 0.1


def test_localize_lost_in_a_crowd_comes_back_by_dead_reckoning(scans, whole, saved_whole):
    # Scans 10-19 return nothing (the laser covered, by a crowd or a hand): lost after 5 of them.
    # The odometry stays right, so the first scan that sees the walls again is matched around where the
    # odometry carried the last pinned pose: back at once, without waiting for a global search.
    _, ref_poses = whole.slam.poses()
    prior = open_prior(saved_whole, _cfg(), localize=True, initial_pose=Pose.from_array(ref_poses[SPLIT]))

    def crowd(s):
        return Scan.from_ranges(s.stamp, np.full(s.num_beams, np.inf), s.angles[0], s.angles[1] - s.angles[0], s.max_range,
                                index=s.index, odometry=s.odometry, sensor_offset=s.sensor_offset)

    fed = [crowd(s) if 10 <= i < 20 else s for i, s in enumerate(scans[SPLIT:])]
    loc = _localize(prior.slam, fed)
    report = loc.report()
    assert report["times_lost"] == 1 and report["recovered"] == 1
    lost = report["lost"][0]
    assert lost["recovered_by"] == "dead_reckoning"
    assert lost["recovered_scan"] == scans[SPLIT + 20].index
    assert loc.counts.local_fixes == 1 and loc.counts.global_fixes == 0
    _, poses = loc.poses()
    err = np.hypot(*(poses[20:, :2] - ref_poses[SPLIT + 20:, :2]).T)
    assert np.median(err) < 0.1


# ------------------------------------------------------------------ ROS maps
def _write_ros_map(grid, folder: Path) -> Path:
    meta = grid.map_metadata()
    write_map(folder, grid.map_image(), resolution=meta.resolution, origin=meta.origin,
              occupied_thresh=meta.occupied_thresh, free_thresh=meta.free_thresh)
    return folder / "map.yaml"


def test_map_server_map_as_prior_labels_free_cells_transient_and_localizes(scans, whole, tmp_path):
    yaml_path = _write_ros_map(whole.slam.grid, tmp_path)
    _, ref_poses = whole.slam.poses()
    prior = open_prior(yaml_path, _cfg(), localize=True, initial_pose=Pose.from_array(ref_poses[SPLIT]))
    grid = prior.slam.grid
    img = whole.slam.grid.map_image()[::-1]
    labels = grid.cell_labels()[4:-4, 4:-4]
    assert (labels[img == 254] == CellLabel.TRANSIENT).all()
    assert (labels[img == 0] == CellLabel.PERMANENT).all()
    assert (labels[img == 205] == CellLabel.UNKNOWN).all()
    loc = _localize(prior.slam, scans[SPLIT:])
    _, poses = loc.poses()
    err = np.hypot(*(poses[:, :2] - ref_poses[SPLIT:, :2]).T)
    assert np.median(err) < 0.1


def test_a_ros_map_continued_is_mapped_in_its_frame_and_labels_by_its_cells(scans, whole, tmp_path):
    yaml_path = _write_ros_map(whole.slam.grid, tmp_path)
    _, ref_poses = whole.slam.poses()
    for start in (Pose.from_array(ref_poses[SPLIT]), None):  # given, then found by the global search
        prior = open_prior(yaml_path, _cfg(), localize=False, initial_pose=start)
        assert isinstance(prior.slam, Slam)
        pipe = _run(_cfg(), scans[SPLIT:], slam=prior.slam)
        _, poses = pipe.slam.poses()
        err = np.hypot(*(poses[:, :2] - ref_poses[SPLIT:, :2]).T)
        assert np.median(err) < 0.1 and err.max() < 0.3
        report = pipe.slam.report()
        assert report["start"]["source"] == ("initial_pose" if start is not None else "global_search")
        assert report["map_matches"]["pinned"] >= 0.8 * report["map_matches"]["keyframes"] > 0
    # Labels: a cell the ROS map saw free is transient for this run before it sees it; one the map holds
    # occupied and this run never observed is permanent.
    grid = prior.slam.grid
    ros = grid._prior
    rows, cols = np.nonzero(ros.cell_labels() == CellLabel.TRANSIENT)
    oy, ox = ros.origin[1], ros.origin[0]
    free_pts = np.column_stack((ox + (cols + 0.5) * ros.resolution, oy + (rows + 0.5) * ros.resolution))
    fresh = Slam(_cfg().slam, _cfg().grid)
    fresh.grid.set_prior(ros)
    assert (fresh.grid.label_readings(free_pts[::50]) == 1).all()  # ReadingLabel.DYNAMIC
    rows, cols = np.nonzero(ros.cell_labels() == CellLabel.PERMANENT)
    wall_pts = np.column_stack((ox + (cols + 0.5) * ros.resolution, oy + (rows + 0.5) * ros.resolution))
    assert (fresh.grid.label_readings(wall_pts[::50]) == 0).all()  # ReadingLabel.STATIC
    assert (Slam(_cfg().slam, _cfg().grid).grid.label_readings(wall_pts[::50]) == 2).all()  # without it: unknown
    # The run's state carries the ROS map, so a session --from it (continuing or localizing) reads it too.
    folder = tmp_path / "state"
    folder.mkdir()
    save_state(pipe.slam.state_arrays(), folder)
    for localize in (False, True):
        restored = open_prior(folder, _cfg(), localize=localize, initial_pose=Pose()).slam.grid
        assert all(np.array_equal(a, b) for a, b in zip(restored._prior.arrays(), ros.arrays()))
        assert (restored.label_readings(free_pts[::50]) == 1).all()


def test_a_first_scan_the_ros_map_does_not_hold_maps_in_its_own_frame_and_says_so(session_a, tmp_path):
    prior = open_prior(_write_ros_map(session_a.slam.grid, tmp_path), _cfg(), localize=False)
    with open_log(DATA / "intel-head.log") as log:  # another building
        other = list(itertools.islice(log, 5))
    pipe = _run(_cfg(), other, slam=prior.slam)
    assert pipe.slam.report()["start"]["source"] == "not_found" and pipe.slam.grid._prior is None
    assert pipe.slam.report()["map_matches"] == {"keyframes": 0, "pinned": 0}  # none matched in a map it is not in


def test_a_run_found_in_the_ros_map_later_reads_it_through_the_frames_transform(scans, whole, tmp_path):
    from objectmap.lifelong import occupancy_arrays, read_map_server
    from objectmap.slam.grid import OccupancyGrid
    from objectmap.slam.relocalize import GlobalSearch, map_points

    image, res, origin = read_map_server(_write_ros_map(whole.slam.grid, tmp_path))
    ros = OccupancyGrid(_cfg().grid.model_copy(update={"resolution_m": res}))
    ros.restore_arrays(occupancy_arrays(image, res, origin, ros))
    search, calls = GlobalSearch(_cfg().slam.matcher, map_points(ros)), []

    def flaky(points):  # the first scan and the first retry find nothing (a robot that starts off the map)
        calls.append(len(points))
        return None if len(calls) <= 2 else search.find(points)

    slam = Slam(_cfg().slam, _cfg().grid)
    slam.start_on_map(ros, None, search=flaky)
    pipe = _run(_cfg(), scans[SPLIT:], slam=slam)
    start = pipe.slam.report()["start"]
    assert start["source"] == "global_search" and start["scan"] == 2 * 10 and len(calls) == 3
    frame = Pose(*start["frame"])  # map <- run: the run's first scan is at its own origin
    _, poses = pipe.slam.poses()
    _, ref = whole.slam.poses()
    in_map = np.array([frame.compose(Pose.from_array(p)).as_array() for p in poses])
    assert np.median(np.hypot(*(in_map[:, :2] - ref[SPLIT:, :2]).T)) < 0.1
    assert pipe.slam.report()["map_matches"]["pinned"] > 0


def test_a_bad_ros_map_yaml_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: map.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(PriorError, match=str(bad)):
        open_prior(bad, _cfg(), localize=True)


def test_bag_map_as_prior(session_a, tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    t = ts.types
    grid = session_a.slam.grid
    img = grid.map_image()[::-1]
    data = np.where(img == 0, 100, np.where(img == 254, 0, -1)).astype(np.int8).ravel()
    ox, oy = grid.origin
    msg = t["nav_msgs/msg/OccupancyGrid"](
        header=t["std_msgs/msg/Header"](seq=0, stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="map"),
        info=t["nav_msgs/msg/MapMetaData"](
            map_load_time=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), resolution=grid.resolution,
            width=img.shape[1], height=img.shape[0],
            origin=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=ox, y=oy, z=0.0),
                                               orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
        data=data)
    bag = tmp_path / "map.bag"
    with Writer(bag) as w:
        conn = w.add_connection("/map", "nav_msgs/msg/OccupancyGrid", typestore=ts)
        w.write(conn, 10**9, ts.serialize_ros1(msg, "nav_msgs/msg/OccupancyGrid"))
    prior = open_prior(bag, _cfg(), localize=True, initial_pose=Pose())
    assert prior.info["kind"] == "bag /map"
    assert np.array_equal(prior.slam.grid.map_image()[4:-4, 4:-4], grid.map_image())


# ------------------------------------------------------------------ the command
def _log_excerpt(tmp_path: Path, name: str, first: int, last: int) -> Path:
    import gzip

    lines = gzip.decompress(LOG.read_bytes()).decode().splitlines(keepends=True)
    head, body = lines[:3], [ln for ln in lines[3:] if ln.startswith("FLASER")]
    path = tmp_path / name
    path.write_text("".join(head + body[first:last]))
    return path


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_cli_continue_and_localize_never_touch_the_old_run(tmp_path, capsys):
    a = _log_excerpt(tmp_path, "a.clf", 0, 60)
    b = _log_excerpt(tmp_path, "b.clf", 60, 100)
    assert main(["run", str(a), "--out", str(tmp_path / "A"), "--quiet"]) == 0
    before = _tree(tmp_path / "A")
    stats = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "A").iterdir()}
    assert main(["run", str(b), "--out", str(tmp_path / "B"), "--from", str(tmp_path / "A"), "--quiet"]) == 0
    assert main(["run", str(b), "--out", str(tmp_path / "L"), "--from", str(tmp_path / "A"), "--localize",
                 "--quiet"]) == 0
    assert _tree(tmp_path / "A") == before
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "A").iterdir()} == stats
    info = json.loads((tmp_path / "B" / "run.json").read_text())
    assert info["from"]["mode"] == "continue" and info["from"]["source"] == str((tmp_path / "A").resolve())
    loc = json.loads((tmp_path / "L" / "run.json").read_text())
    assert loc["localization"]["mode"] == "localize" and loc["localization"]["start"]["source"] == "global_search"
    assert (tmp_path / "B" / "state.json").is_file() and not (tmp_path / "L" / "state.json").exists()
    # The object library goes with the state, and each new session says what became of its objects.
    library = json.loads((tmp_path / "A" / "state.json").read_text())["objects"]
    assert library["format"] == "objectmap-objects" and isinstance(library["objects"], list)
    for run in ("B", "L"):
        changes = json.loads((tmp_path / run / "changes.json").read_text())
        assert len(changes["known"]) == len(library["objects"]) == sum(v for k, v in changes["counts"].items()
                                                                        if k != "added")
        assert "changes.json" in json.loads((tmp_path / run / "run.json").read_text())["files"]
    assert not (tmp_path / "A" / "changes.json").exists()
    # The report shows them for a run --from another, and has no such section otherwise.
    from objectmap.viz.report import changes_section
    from objectmap.viz.run_folder import RunFolder

    assert "earlier session knew no object" in changes_section(RunFolder(tmp_path / "B"))
    assert changes_section(RunFolder(tmp_path / "A")) is None


def test_cli_refuses_out_equal_to_from_and_options_without_from(tmp_path, capsys):
    a = _log_excerpt(tmp_path, "a.clf", 0, 30)
    assert main(["run", str(a), "--out", str(tmp_path / "A"), "--quiet", "--set", "objects.enabled=false"]) == 0
    before = _tree(tmp_path / "A")
    capsys.readouterr()
    assert main(["run", str(a), "--out", str(tmp_path / "A"), "--from", str(tmp_path / "A")]) == EXIT_BAD_INPUT
    assert "is the --from" in capsys.readouterr().err  # the one check of every output against every input
    assert _tree(tmp_path / "A") == before
    assert main(["run", str(a), "--out", str(tmp_path / "X"), "--localize"]) == EXIT_BAD_INPUT
    assert "--from" in capsys.readouterr().err


def test_cli_damaged_state_exits_2_with_one_line_naming_it(tmp_path, capsys):
    a = _log_excerpt(tmp_path, "a.clf", 0, 30)
    assert main(["run", str(a), "--out", str(tmp_path / "A"), "--quiet", "--set", "objects.enabled=false"]) == 0
    npz = tmp_path / "A" / "state.npz"
    npz.write_bytes(npz.read_bytes()[:-10])
    capsys.readouterr()
    assert main(["run", str(a), "--out", str(tmp_path / "B"), "--from", str(tmp_path / "A")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(npz) in err[0] and "damaged" in err[0]
    assert not (tmp_path / "B").exists()


def test_cli_unreadable_object_library_exits_2_with_one_line_naming_it(tmp_path, capsys):
    a = _log_excerpt(tmp_path, "a.clf", 0, 30)
    assert main(["run", str(a), "--out", str(tmp_path / "A"), "--quiet"]) == 0
    manifest = tmp_path / "A" / "state.json"
    doc = json.loads(manifest.read_text())
    doc["objects"]["objects"] = [{"id": 1, "category": 0, "position": [0.0, "x"], "hull": [], "points": []}]
    manifest.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["run", str(a), "--out", str(tmp_path / "B"), "--from", str(tmp_path / "A")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(manifest) in err[0] and "objects.objects[0]" in err[0]
    assert not (tmp_path / "B").exists()


def test_initial_pose_is_in_degrees():
    p = parse_initial_pose(["1", "2", "90"])
    assert (p.x, p.y) == (1.0, 2.0) and math.isclose(p.theta, math.pi / 2)
    with pytest.raises(PriorError, match="degrees"):
        parse_initial_pose(["1", "nan", "0"])


def test_localizer_keeps_the_localize_integrate_contract(scans, saved_a):
    prior = open_prior(saved_a, _cfg(), localize=True, initial_pose=Pose())
    loc = prior.slam
    first = loc.localize(scans[SPLIT])
    with pytest.raises(RuntimeError, match="never integrated"):
        loc.localize(scans[SPLIT + 1])
    loc.integrate(first)
    assert first.pose_quality in (PoseQuality.CONSTRAINED, PoseQuality.DEGENERATE, PoseQuality.FAILED)


def test_live_starts_from_a_saved_run_and_localizes(tmp_path, saved_whole, capsys):
    from objectmap.io.sensors.emulate import SickEmulator, load_scans

    live_scans = load_scans(LOG)[SPLIT:SPLIT + 20]
    with SickEmulator(live_scans, speed=0) as emu:
        status = main(["live", "--sensor", "sick", "--port", emu.path, "--out", str(tmp_path / "live"),
                       "--from", str(saved_whole), "--localize", "--max-scans", "20",
                       "--set", "experimental.live.skip_stale=false", "--set", "slam.motion.model=stationary"])
    assert status == 0
    run = json.loads((tmp_path / "live" / "run.json").read_text())
    assert run["status"] == "ok" and run["from"]["mode"] == "localize"
    assert run["localization"]["start"]["source"] == "global_search"
    assert run["localization"]["scans_localized"] >= 15
    changes = json.loads((tmp_path / "live" / "changes.json").read_text())  # a state without objects: none known
    assert changes["known"] == [] and "changes.json" in run["outputs"]


def test_the_lab_second_session_moves_adds_and_removes_objects():
    from objectmap.sim.scenario import load_scenario

    one, two = load_scenario("lab"), load_scenario("lab_session2")
    assert one.world == two.world and one.robot == two.robot and one.seed != two.seed
    first = {o.name: o for o in one.objects}
    second = {o.name: o for o in two.objects}
    assert all(o.appear_s == 0 for o in two.objects)  # there from the first scan of the session
    assert set(first) - set(second) == {"bin", "wheelchair"}  # removed
    assert set(second) - set(first) == {"bin2"}  # added, where the wheelchair stood
    assert (second["bin2"].pose.x_m, second["bin2"].pose.y_m) == (first["wheelchair"].pose.x_m, first["wheelchair"].pose.y_m)
    assert (second["small_robot"].pose.x_m, second["small_robot"].pose.y_m) == (first["bin"].pose.x_m, first["bin"].pose.y_m)
    assert second["chair"].pose == first["chair"].pose


def test_continue_without_a_start_pose_finds_a_restarted_robot_by_global_search(scans, saved_whole, whole):
    """A robot restarted elsewhere (here: session B's start, while the saved run ended at scan 150) is found
    by the global search, and its keyframes join the saved ones near it."""
    _, ref_poses = whole.slam.poses()
    prior = open_prior(saved_whole, _cfg(), localize=False)
    pipe = _run(_cfg(), scans[SPLIT:SPLIT + 30], slam=prior.slam)
    report = pipe.slam.report()
    assert report["mode"] == "continue" and report["start"]["source"] == "global_search"
    stamps, poses = pipe.slam.poses()
    new = poses[END:]
    err = np.hypot(*(new[:, :2] - ref_poses[SPLIT:SPLIT + 30, :2]).T)
    assert np.median(err) < 0.1, f"median {np.median(err):.3f} m"


def test_continue_where_the_saved_run_stopped_needs_no_search(scans, saved_a):
    prior = open_prior(saved_a, _cfg(), localize=False)
    pipe = _run(_cfg(), scans[SPLIT:SPLIT + 5], slam=prior.slam)
    assert pipe.slam.report()["start"]["source"] == "last_pose"
