"""The benchmark's protocol (leg_tracker_benchmarks clear_mot.py) on a hand-built bag.

The bag and the run are tiny and made here, so every count below is derived
by hand from the script's rules: messages between scan k and scan k+1 (in
receive order) belong to scan k; every scan is a frame; a sector in the laser
frame filters annotations and estimates alike; continuity of remembered
correspondences; Hungarian assignment on raw distances; id switches seen from
the estimate's side, then from the person's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from objectmap.eval.bag import evaluate_bag_mot
from objectmap.eval.mot import clear_mot
from objectmap.eval.runfiles import RunFileError
from objectmap.io.tum import write_tum

PERSON_DEF = """geometry_msgs/Pose pose
uint32 id
"""
NS = 1_000_000_000
SCAN_RECEIVED = 10.0 + 0.1 * np.arange(6)  # scans 0..5
HEADER_LAG = 0.05  # header stamps precede the receive time, as on the real bags
# (receive time, id, x, y): one before the first scan, then between scans;
# none between scans 1 and 2, one after the last scan (it belongs to scan 5).
ANNOTATIONS = [
    (9.95, 7, 2.0, 0.0),  # before scan 0: left out
    (10.05, 1, 2.0, 0.0), (10.05, 2, 1.0, 1.0),  # scan 0; person 2 at 45°: outside the sector
    (10.25, 1, 2.1, 0.0),  # scan 2
    (10.35, 1, 2.2, 0.0), (10.35, 3, 3.0, -1.0),  # scan 3
    (10.45, 1, 2.3, 0.0), (10.45, 3, 3.0, -1.1),  # scan 4
    (10.55, 1, 2.4, 0.0),  # scan 5 (after the last scan)
]
# scan -> [(track id, x, y, kind)] in the laser frame (the run's poses are identity).
TRACKS = {
    0: [(10, 2.0, 0.1, "mover"), (11, 1.0, 1.1, "mover"), (12, 2.0, 0.05, "object")],
    1: [(10, 2.05, 0.0, "mover")],  # a frame without annotation: a false positive
    2: [(10, 2.1, 0.2, "mover")],
    3: [(10, 2.9, -1.0, "mover"), (13, 2.2, 0.3, "mover")],  # 10 leaves person 1 for person 3
    4: [(10, 3.0, -1.0, "mover"), (13, 2.3, 0.3, "mover")],
    5: [(13, 2.4, 0.1, "mover"), (14, 4.0, -3.0, "mover"), (15, 0.5, -5.0, "mover")],  # 15 at -84°
}


def _make_bag(path: Path, annotations=ANNOTATIONS, scans_received=SCAN_RECEIVED) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(PERSON_DEF, "leg_tracker/msg/Person"))
    Scan = store.types["sensor_msgs/msg/LaserScan"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Person = store.types["leg_tracker/msg/Person"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    Point = store.types["geometry_msgs/msg/Point"]
    Quat = store.types["geometry_msgs/msg/Quaternion"]
    events = []
    for k, t in enumerate(scans_received):
        stamp = t - HEADER_LAG
        msg = Scan(Header(k, Time(int(stamp), int(round((stamp % 1) * NS))), "laser"),
                   angle_min=-math.pi / 2, angle_max=math.pi / 2, angle_increment=math.pi / 8, time_increment=0.0,
                   scan_time=0.1, range_min=0.05, range_max=5.6,
                   ranges=np.full(9, 3.0, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32))
        events.append((t, "/scan", msg))
    for t, pid, x, y in annotations:
        events.append((t, "/ground_truth_people_tracks", Person(Pose(Point(x, y, 0.0), Quat(0.0, 0.0, 0.0, 1.0)), pid)))
    events.sort(key=lambda e: e[0])
    with Writer(path) as w:
        conns = {
            "/scan": w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store),
            "/ground_truth_people_tracks": w.add_connection(
                "/ground_truth_people_tracks", "leg_tracker/msg/Person", typestore=store),
        }
        for t, topic, msg in events:
            w.write(conns[topic], int(round(t * NS)), store.serialize_ros1(msg, conns[topic].msgtype))


def _make_run(folder: Path, missed: dict[tuple[int, int], int] | None = None) -> None:
    """The run of TRACKS; with ``missed`` ((scan, track id) -> count, else 0) its rows say which scans saw them."""
    folder.mkdir()
    stamps = SCAN_RECEIVED - HEADER_LAG
    write_tum(folder / "trajectory.tum", stamps, np.zeros((len(stamps), 3)))
    lines = []
    for k, s in enumerate(stamps):
        tracks = [{"id": i, "x": x, "y": y, "radius": 0.2, "moving": kind == "mover", "state": "tracking",
                   "category": None, "kind": kind} for i, x, y, kind in TRACKS[k]]
        if missed is not None:
            for t in tracks:
                t["missed"] = missed.get((k, t["id"]), 0)
        lines.append(json.dumps({"stamp": float(s), "pose": [0.0, 0.0, 0.0], "tracks": tracks}))
    (folder / "tracks.jsonl").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def bag_and_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    _make_bag(root / "hand.bag")
    _make_run(root / "run")
    return root / "hand.bag", root / "run"


def test_benchmark_protocol_counts_by_hand(bag_and_run):
    bag, run = bag_and_run
    r = evaluate_bag_mot(run, bag, sector_deg=(-80, 12))
    # Annotations: scan 0: person 1 (person 2 out of the sector), scan 2: 1, scans 3 and 4: 2 each, scan 5: 1.
    assert r.annotations == 7 and r.frames == 6 and r.skipped_frames == 0
    # Movers in the sector: scan 0: 10 (11 out of the sector, 12 is an object), 1, 1, 2, 2, scan 5: 13, 14 (15 out).
    assert r.hypotheses == 9
    # Scan 3: 10 -> person 3 while remembered with 1 (switch), 13 -> person 1 remembered with 10 (switch).
    assert (r.matches, r.misses, r.false_positives, r.id_switches) == (7, 0, 2, 2)
    assert r.mota == pytest.approx(1 - (0 + 2 + 2) / 7)
    assert r.motp_m == pytest.approx((0.1 + 0.2 + 0.1 + 0.3 + 0.1 + 0.3 + 0.1) / 7)
    assert r.extra["correct assignments (matches - id switches)"] == 5
    assert r.extra["annotations before the first scan (left out)"] == 1
    assert r.extra["annotations outside the sector"] == 1
    assert r.rules == "benchmark"


def test_benchmark_protocol_without_sector_and_other_people(bag_and_run):
    bag, run = bag_and_run
    r = evaluate_bag_mot(run, bag)
    # Person 2 counts now and track 11 sits 0.1 m from it at scan 0; 15 is one more false positive.
    assert (r.annotations, r.hypotheses) == (8, 11)
    assert (r.matches, r.misses, r.false_positives, r.id_switches) == (8, 0, 3, 2)
    everything = evaluate_bag_mot(run, bag, sector_deg=(-80, 12), people="all")
    # Track 12 (an object) is nearer person 1 at scan 0 than 10: 12 matches, 10 is a false positive,
    # and at scan 2 track 10 takes person 1 remembered with 12: one more switch.
    assert everything.hypotheses == 10
    assert (everything.matches, everything.false_positives, everything.id_switches) == (7, 3, 3)


def test_seen_only_scores_a_track_only_at_the_scans_that_saw_it(bag_and_run, tmp_path):
    bag, old_run = bag_and_run
    # Track 10 coasts through scan 1 (no snapshot of it there): the annotators mark only people with returns.
    run = tmp_path / "run"
    _make_run(run, missed={(1, 10): 1})
    assert evaluate_bag_mot(run, bag, sector_deg=(-80, 12)).false_positives == 2  # as the run without "missed"
    r = evaluate_bag_mot(run, bag, sector_deg=(-80, 12), seen_only=True)
    # Scan 1's false positive goes; at scan 2 track 10 still holds person 1 (remembered across scan 1).
    assert r.hypotheses == 8
    assert (r.matches, r.misses, r.false_positives, r.id_switches) == (7, 0, 1, 2)
    with pytest.raises(RunFileError, match="missed"):
        evaluate_bag_mot(old_run, bag, sector_deg=(-80, 12), seen_only=True)


def test_earlier_protocol_puts_annotations_one_scan_late(bag_and_run):
    bag, run = bag_and_run
    r = evaluate_bag_mot(run, bag, protocol="objectmap", people="mover", sector_deg=(-80, 12))
    # Nearest header stamp: every annotation lands on the scan after its own (header stamps lag 0.05 s), the
    # one received before scan 0 on scan 0, and the one after scan 5 is more than half a period from any.
    assert r.rules == "objectmap"
    assert r.frames == 5  # scans 0 (9.95), 1, 3, 4, 5: the annotated ones
    assert r.annotations == 1 + 1 + 1 + 2 + 2
    assert r.extra["annotations between scans (left out)"] == 1


def test_bad_options(bag_and_run):
    bag, run = bag_and_run
    with pytest.raises(ValueError, match="sector"):
        evaluate_bag_mot(run, bag, sector_deg=(12, -80))
    with pytest.raises(ValueError, match="protocol"):
        evaluate_bag_mot(run, bag, protocol="nearest")
    old = run.parent / "old"
    old.mkdir()
    (old / "trajectory.tum").write_text((run / "trajectory.tum").read_text())
    (old / "tracks.jsonl").write_text((run / "tracks.jsonl").read_text().replace(', "kind": "mover"', "")
                                      .replace(', "kind": "object"', ""))
    with pytest.raises(RunFileError, match="kind"):
        evaluate_bag_mot(old, bag)
    assert evaluate_bag_mot(old, bag, people="moving").annotations == 8


def test_benchmark_hungarian_minimises_raw_distance():
    # A at (0,0), hyp 2 0.1 m from A; B 0.7 m from hyp 2 and 0.9 m from hyp 1, hyp 1 0.7 m from A.
    # Summed raw distance prefers {A-2, B-1} (1.0) to {A-1, B-2} (1.4): one match, as clear_mot.py.
    gt_xy = [(0.0, 0.0), (-0.1, math.sqrt(0.45))]
    hyp_xy = [(-0.7, 0.0), (0.1, 0.0)]
    frame = ([1, 2], gt_xy, [1, 2], hyp_xy)
    bench = clear_mot([frame], rules="benchmark")
    assert (bench.matches, bench.misses, bench.false_positives) == (1, 1, 1)
    ours = clear_mot([frame], rules="objectmap")
    assert ours.matches == 2


def test_benchmark_remembers_a_correspondence_across_frames_without_it():
    # Hypothesis 5 on person 1, then person 1 unannotated for a frame while 5 is a false positive,
    # then both again: continuity from two frames back, no switch.
    frames = [([1], [(0, 0)], [5], [(0.1, 0)]), ([], [], [5], [(0.1, 0)]),
              ([1, 2], [(0, 0), (0.3, 0)], [5, 6], [(0.35, 0), (0.05, 0)])]
    r = clear_mot(frames, rules="benchmark")
    # Frame 3: 5-1 kept (0.35 < 0.75) although 6 is nearer; 6 takes person 2 (0.25).
    assert (r.matches, r.false_positives, r.id_switches, r.frames) == (3, 1, 0, 3)
    with pytest.raises(ValueError, match="rules"):
        clear_mot(frames, rules="nope")


def test_tracks_reader_checks_missed(tmp_path):
    from objectmap.eval.runfiles import read_tracks

    def line(missed):
        return json.dumps({"stamp": 1.0, "pose": [0.0, 0.0, 0.0], "tracks": [
            {"id": 1, "x": 0.0, "y": 0.0, "radius": 0.1, "moving": False, "state": "tracking", "category": None,
             "kind": "unknown", **({} if missed is None else {"missed": missed})}]})

    good = tmp_path / "good.jsonl"
    good.write_text(line(0) + "\n" + line(2) + "\n")
    assert read_tracks(good).missed.tolist() == [0, 2]
    older = tmp_path / "older.jsonl"
    older.write_text(line(None) + "\n" + line(0) + "\n")
    assert read_tracks(older).missed is None  # one row does not say: the run cannot tell seen rows
    empty = tmp_path / "empty.jsonl"  # a run that never tracked anything (fr079-excerpt) is not an older run
    empty.write_text(json.dumps({"stamp": 1.0, "pose": [0.0, 0.0, 0.0], "tracks": []}) + "\n")
    rows = read_tracks(empty)
    assert rows.kind.tolist() == [] and rows.missed.tolist() == []
    assert rows.people("mover", seen_only=True).tolist() == []
    for bad in (-1, 1.5, True, "0"):
        path = tmp_path / "bad.jsonl"
        path.write_text(line(0) + "\n" + line(bad) + "\n")
        with pytest.raises(RunFileError, match=r"bad\.jsonl:2: .*missed must be a count"):
            read_tracks(path)


# ------------------------------------------------- walkers, standers, the annotated span
# A second hand-made bag: 8 scans; scans 1-6 annotate a walker (id 1) and a stander (id 2), scans 0 and
# 7 nothing. The robot drives 0.2 m forward per scan and the walker keeps pace with it, so in the laser
# frame the walker stays put at (2, -1) while the stander, still at (3, 1) in the map, drifts 1 m back:
# only the map frame (through the run's poses) tells who walks.
WALK_RECEIVED = 20.0 + 0.1 * np.arange(8)
WALK_ANNOTATED = range(1, 7)
WALK_ANNOTATIONS = [a for k in WALK_ANNOTATED for a in (
    (WALK_RECEIVED[k] + 0.05, 1, 2.0, -1.0),  # between scan k and k+1: scan k's
    (WALK_RECEIVED[k] + 0.05, 2, 3.0 - 0.2 * k, 1.0),
)]
WALK_POSES = np.column_stack((0.2 * np.arange(8), np.zeros(8), np.zeros(8)))


def _walk_tracks(k: int) -> list[tuple[int, float, float]]:
    """Laser-frame movers of scan k: 10 a tenth of a metre off the walker, 11 on the stander, and 12 a
    false positive far from both on the two scans outside the annotated span."""
    if k in WALK_ANNOTATED:
        return [(10, 2.1, -1.0), (11, 3.0 - 0.2 * k, 1.0)]
    return [(12, 1.0, -3.0)]


def _make_walk_run(folder: Path, poses: np.ndarray) -> Path:
    """The movers of _walk_tracks in the map frame of ``poses`` (one per scan), as a run writes them."""
    from objectmap.types import Pose as SE2

    folder.mkdir()
    stamps = WALK_RECEIVED - HEADER_LAG
    write_tum(folder / "trajectory.tum", stamps, poses)
    lines = []
    for k, s in enumerate(stamps):
        pose = SE2.from_array(poses[k])
        tracks = []
        for i, x, y in _walk_tracks(k):
            mx, my = pose.transform(np.array([[x, y]]))[0]
            tracks.append({"id": i, "x": float(mx), "y": float(my), "radius": 0.2, "moving": True,
                           "state": "moving", "category": None, "kind": "mover", "missed": 0})
        lines.append(json.dumps({"stamp": float(s), "pose": [float(v) for v in poses[k]], "tracks": tracks}))
    (folder / "tracks.jsonl").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture(scope="module")
def walk_bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("walk")
    _make_bag(root / "walk.bag", WALK_ANNOTATIONS, WALK_RECEIVED)
    return root / "walk.bag", _make_walk_run(root / "run", WALK_POSES)


def test_every_annotated_person_and_every_scan_by_default(walk_bag):
    bag, run = walk_bag
    r = evaluate_bag_mot(run, bag)
    assert (r.frames, r.annotations, r.matches, r.misses) == (8, 12, 12, 0)
    assert (r.false_positives, r.dont_care) == (2, 0)  # track 12 on scans 0 and 7
    assert r.motp_m == pytest.approx((6 * 0.1 + 6 * 0.0) / 12)
    assert "walkers" not in r.extra and "span first scan" not in r.extra


def test_walkers_only_the_stander_is_dont_care(walk_bag):
    bag, run = walk_bag
    r = evaluate_bag_mot(run, bag, annotations="walkers")
    assert r.extra["walkers"] == 1 and r.extra["people who stand (don't-care)"] == 1
    # The walker's 6 annotations are scored (track 10, 0.1 m off); the stander's are not, and track 11
    # on it is neither a match nor a false positive.
    assert (r.annotations, r.matches, r.misses) == (6, 6, 0)
    assert (r.false_positives, r.dont_care) == (2, 6)
    assert r.motp_m == pytest.approx(0.1)
    assert r.first_sight.people == 1 and r.first_sight.delays_frames == (0,)


def test_who_walks_is_judged_in_the_map_frame(walk_bag, tmp_path):
    # The same laser-frame tracks from a run whose poses say the robot stood still: now the walker's
    # annotations stay put and the stander's spread 1 m, so the roles swap. Track 11 matches the
    # scored person exactly, and track 10 sits on the don't-care one.
    bag, _ = walk_bag
    still = _make_walk_run(tmp_path / "still", np.zeros((8, 3)))
    r = evaluate_bag_mot(still, bag, annotations="walkers")
    assert r.extra["walkers"] == 1
    assert (r.annotations, r.matches, r.false_positives, r.dont_care) == (6, 6, 2, 6)
    assert r.motp_m == pytest.approx(0.0, abs=1e-9)


def test_span_drops_the_scans_before_the_first_and_after_the_last_annotation(walk_bag):
    bag, run = walk_bag
    span = evaluate_bag_mot(run, bag, frames="span")
    assert (span.frames, span.annotations, span.matches) == (6, 12, 12)
    assert span.false_positives == 0  # track 12 lies outside the span
    assert (span.extra["span first scan"], span.extra["span last scan"]) == (1, 6)
    both = evaluate_bag_mot(run, bag, annotations="walkers", frames="span")
    assert (both.frames, both.annotations, both.matches, both.false_positives, both.dont_care) == (6, 6, 6, 0, 6)
    assert both.mota == 1.0


def test_walkers_and_span_options_are_checked(walk_bag):
    from objectmap.eval.bag import BagEvalError

    bag, run = walk_bag
    with pytest.raises(ValueError, match="annotations must be one of"):
        evaluate_bag_mot(run, bag, annotations="standing")
    with pytest.raises(ValueError, match="frames must be one of"):
        evaluate_bag_mot(run, bag, frames="annotated")
    # Both people lie at bearings -27..30 degrees: none inside 100..170, so there is no span.
    with pytest.raises(BagEvalError, match="no annotation inside the sector"):
        evaluate_bag_mot(run, bag, frames="span", sector_deg=(100, 170))
