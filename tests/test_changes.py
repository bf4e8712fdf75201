"""What changed since an earlier session: the evidence a scan gives about a known object's place, the
verdicts, the library carried to the next session, and a library that cannot be read."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from objectmap.config import ChangesConfig
from objectmap.objects.changes import (
    ChangeDetection,
    KnownObject,
    LibraryError,
    library_json,
    objects_of,
    read_library,
)
from objectmap.objects.dissimilarity import d_D
from objectmap.objects.scene import TrackRecord
from objectmap.slam.state import load_state, save_state
from objectmap.types import LocalizedScan, Pose, Scan

MAX_RANGE = 30.0
BEAMS = 721  # 180° at 0.25°


def _square(cx: float, cy: float, half: float = 0.15) -> np.ndarray:
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def _outline(corners: np.ndarray, step: float = 0.05) -> np.ndarray:
    return np.array([a + (b - a) * t for a, b in zip(corners, np.roll(corners, -1, axis=0))
                     for t in np.arange(0.0, 1.0, step / np.linalg.norm(b - a))])


def known(tid: int, category: int, x: float, y: float, run_id: str = "s1") -> KnownObject:
    return KnownObject(tid, category, (x, y), _square(x, y), _outline(_square(x, y)), run_id)


def seen_again(k: KnownObject, tid: int, category: int | None = None, shift: float = 0.02) -> KnownObject:
    """The object ``k`` classified by another session, its points ``shift`` off (a few cm of pose error)."""
    return KnownObject(tid, k.category if category is None else category, (k.position[0] + shift, k.position[1]),
                       k.hull + (shift, 0.0), k.points + (shift, 0.0), "s2")


def scan_with(pose: Pose, *, wall_m: float = 10.0, boxes=(), blocker_m: float | None = None) -> LocalizedScan:
    """A 180° scan from ``pose``: a wall ``wall_m`` away on every beam, the near faces of ``boxes`` (centre,
    half size, map frame) in front of it, and with ``blocker_m`` something that near on every beam."""
    angles = -math.pi / 2 + math.pi / (BEAMS - 1) * np.arange(BEAMS)
    ranges = np.full(BEAMS, wall_m)
    for (cx, cy), half in boxes:
        local = pose.inverse().transform(np.array([[cx, cy]]))[0]
        d = math.hypot(*local)
        bearing = math.atan2(local[1], local[0])
        width = math.atan2(half, d)
        ranges[np.abs(angles - bearing) <= width] = np.minimum(ranges[np.abs(angles - bearing) <= width], d - half)
    if blocker_m is not None:
        ranges[:] = blocker_m
    scan = Scan.from_ranges(0.0, ranges, angles[0], angles[1] - angles[0], MAX_RANGE)
    beams = np.flatnonzero(scan.valid)
    return LocalizedScan(scan, pose, 0, Pose(), pose.transform(scan.points()), beams, np.zeros(len(beams), np.int8))


def watched(obj: KnownObject, scans) -> ChangeDetection:
    det = ChangeDetection([obj])
    for s in scans:
        det.observe(s)
    return det


ROBOT = Pose(0.0, 0.0, 0.0)


def test_a_place_seen_through_is_empty_and_one_the_beams_stop_at_is_occupied():
    obj = known(1, 0, 3.0, 0.5)
    empty = watched(obj, [scan_with(ROBOT)] * 3)
    assert (empty.empty.tolist(), empty.occupied.tolist()) == ([3], [0])
    there = watched(obj, [scan_with(ROBOT, boxes=[((3.0, 0.5), 0.15)])] * 3)
    assert (there.empty.tolist(), there.occupied.tolist()) == ([0], [3])


def test_a_place_behind_something_nearer_or_out_of_view_says_nothing():
    obj = known(1, 0, 3.0, 0.5)
    assert watched(obj, [scan_with(ROBOT, blocker_m=1.0)] * 3).empty.tolist() == [0]  # occluded
    behind = Pose(0.0, 0.0, math.pi)  # the place is behind a 180° laser
    det = watched(obj, [scan_with(behind)] * 3)
    assert (det.empty.tolist(), det.occupied.tolist()) == ([0], [0])
    far = known(2, 0, 40.0, 0.0)  # beyond the laser's reach
    det = watched(far, [scan_with(ROBOT)] * 3)
    assert (det.empty.tolist(), det.occupied.tolist()) == ([0], [0])


def _verdicts(det: ChangeDetection, now):
    changes, library = det.report(now)
    return [e["status"] for e in changes["known"]], changes, library


def test_verdicts_unchanged_moved_gone_present_unobserved_and_added():
    bin_, robot, chair, box, lamp = (known(1, 0, 3.0, 0.5), known(2, 1, 3.0, -1.0), known(3, 2, 5.0, 2.0),
                                     known(4, 3, 4.0, -3.0), known(5, 4, -6.0, 0.0))
    det = ChangeDetection([bin_, robot, chair, box, lamp])
    # bin: still there; robot: gone from its place; chair: seen there, not classified; box: gone; lamp: behind.
    scans = [scan_with(ROBOT, boxes=[((3.0, 0.5), 0.15), ((5.0, 2.0), 0.15), ((2.0, 2.5), 0.15)])] * 4
    for s in scans:
        det.observe(s)
    now = [seen_again(bin_, 11), known(12, 1, 2.0, 2.5, "s2"), known(13, 5, 7.0, -2.0, "s2")]
    status, changes, library = _verdicts(det, now)
    assert status == ["unchanged", "moved", "present", "gone", "unobserved"]
    assert changes["known"][1]["now"]["position"] == [2.0, 2.5] and changes["known"][1]["moved_m"] == pytest.approx(
        math.dist((3.0, -1.0), (2.0, 2.5)), abs=1e-4)
    assert [o["id"] for o in changes["added"]] == [13]
    assert (changes["format"], changes["version"]) == ("objectmap-changes", 1)
    assert changes["counts"] == {"unchanged": 1, "moved": 1, "gone": 1, "present": 1, "unobserved": 1, "added": 1}
    # The next session knows: the bin and the robot as seen now, the chair and the lamp as before, the new object.
    assert sorted((o.run_id, o.track_id) for o in library) == [("s1", 3), ("s1", 5), ("s2", 11), ("s2", 12), ("s2", 13)]
    json.dumps(changes, allow_nan=False)


def test_an_object_of_another_category_where_a_known_one_stood_has_replaced_it():
    det = ChangeDetection([known(1, 0, 3.0, 0.5)])
    status, changes, _ = _verdicts(det, [known(7, 3, 3.2, 0.5, "s2")])
    assert status == ["gone"] and [o["id"] for o in changes["added"]] == [7]


def test_a_known_surface_classified_otherwise_is_still_the_object():
    obj = known(1, 0, 3.0, 0.5)
    status, changes, library = _verdicts(ChangeDetection([obj]), [seen_again(obj, 7, category=3)])
    assert status == ["unchanged"] and changes["added"] == [] and changes["known"][0]["now"]["category"] == 3
    assert [(o.run_id, o.track_id, o.category) for o in library] == [("s2", 7, 3)]


def test_a_chair_is_hit_on_its_legs_though_beams_pass_between_them():
    legs = np.array([[3.0, 0.3], [3.0, 0.7], [3.4, 0.3], [3.4, 0.7]])
    chair = KnownObject(1, 0, (3.2, 0.5), legs, legs)
    there = watched(chair, [scan_with(ROBOT, boxes=[(tuple(p), 0.02) for p in legs])] * 3)
    assert (there.empty.tolist(), there.occupied.tolist()) == ([0], [3])
    gone = watched(chair, [scan_with(ROBOT)] * 3)
    assert (gone.empty.tolist(), gone.occupied.tolist()) == ([3], [0])


def test_a_small_object_inside_a_large_ones_outline_is_not_it():
    # The large object's model holds a few points where the small one now stands (a wheelchair's frame, a bin
    # put where it stood): its points explain the small one's, not the other way round.
    inner = _outline(_square(3.0, 0.5, 0.1)) + (0.03, 0.0)
    points = np.concatenate((_outline(_square(3.0, 0.5, 0.5)), inner))
    large = KnownObject(1, 0, (3.0, 0.5), _square(3.0, 0.5, 0.5), points, "s1")
    for category in (0, 3):  # of its category or another
        small = KnownObject(7, category, (3.0, 0.5), _square(3.0, 0.5, 0.1), _outline(_square(3.0, 0.5, 0.1)), "s2")
        assert d_D(small.points, large.points, 0.1) <= 0.5  # one way, it would pass for the large one
        status, changes, _ = _verdicts(ChangeDetection([large]), [small])
        assert status == ["gone"] and [o["id"] for o in changes["added"]] == [7]


def test_two_known_objects_never_claim_one_new_object():
    a, b = known(1, 0, 3.0, 0.5), known(2, 0, 3.05, 0.5)
    status, changes, _ = _verdicts(ChangeDetection([a, b]), [seen_again(a, 7)])
    assert sorted(status) == ["gone", "unchanged"] and changes["added"] == []  # the other's place is taken


def test_min_scans_holds_a_verdict_back():
    obj = known(1, 0, 3.0, 0.5)
    det = ChangeDetection([obj], ChangesConfig(min_scans=5))
    for s in [scan_with(ROBOT)] * 4:
        det.observe(s)
    assert _verdicts(det, [])[0] == ["unobserved"]
    det.observe(scan_with(ROBOT))
    assert _verdicts(det, [])[0] == ["gone"]


def _record(tid: int, category: int | None, x: float, y: float, last: float) -> TrackRecord:
    return TrackRecord(tid, np.array([[0.0, x, y], [last, x, y]]), "classified" if category is not None else "tracking",
                       category=category, shape_points=_square(x, y), ended=True)


def test_trackers_of_one_object_make_one_library_entry():
    records = [_record(3, 0, 1.0, 1.0, 5.0), _record(9, 0, 1.2, 1.0, 9.0), _record(4, 1, 1.1, 1.0, 6.0),
               _record(5, None, 0.0, 0.0, 9.0), _record(6, 0, 4.0, 0.0, 2.0)]
    lib = objects_of(records, 0.5, "run")
    # Tracker 9 saw the object last (3 had ended); 4 is another category there; 5 is not classified.
    assert [(o.track_id, o.category) for o in lib] == [(4, 1), (6, 0), (9, 0)]
    assert all(o.run_id == "run" and len(o.hull) == 4 for o in lib)
    dense = np.random.default_rng(0).uniform(0.0, 0.3, (500, 2))
    kept = objects_of([TrackRecord(1, np.array([[0.0, 0.15, 0.15]]), "classified", category=0, shape_points=dense)],
                      0.5, None)[0].points
    assert len(kept) <= 36 and len(np.unique(np.floor(kept / 0.05), axis=0)) == len(kept)  # one per 5 cm cell


def test_library_round_trips_through_the_saved_state(tmp_path):
    lib = [known(1, 0, 3.0, 0.5), known(2, 1, -1.25, 4.0, None)]
    assert read_library(json.loads(json.dumps(library_json(lib))), "x")[0].points.shape == lib[0].points.shape
    save_state({"kf_keys": np.arange(2)}, tmp_path, objects=library_json(lib))
    back = read_library(load_state(tmp_path).manifest["objects"], tmp_path / "state.json")
    assert [(o.track_id, o.category, o.position, o.run_id) for o in back] == [(1, 0, (3.0, 0.5), "s1"),
                                                                              (2, 1, (-1.25, 4.0), None)]
    assert np.allclose(back[0].hull, lib[0].hull)


@pytest.mark.parametrize("data, words", [
    ({"format": "something-else", "version": 1, "objects": []}, "expected an object library"),
    ({"format": "objectmap-objects", "version": 9, "objects": []}, "library version 9"),
    ({"format": "objectmap-objects", "version": 1, "objects": {}}, "objects.objects: expected a list"),
    ({"format": "objectmap-objects", "version": 1, "objects": [{"id": 1, "category": 0}]}, "objects.objects[0]"),
    ({"format": "objectmap-objects", "version": 1,
      "objects": [{"id": 1, "category": "bin", "position": [0, 0], "hull": [], "points": []}]}, "objects.objects[0]"),
    ({"format": "objectmap-objects", "version": 1,
      "objects": [{"id": 1, "category": 0, "position": [0, None], "hull": [], "points": []}]}, "objects.objects[0]"),
    ({"format": "objectmap-objects", "version": 1,
      "objects": [{"id": 1, "category": 0, "position": [0, 0], "hull": []}]}, "objects.objects[0]"),
])
def test_a_library_that_cannot_be_read_names_the_file_and_the_entry(data, words):
    with pytest.raises(LibraryError, match=r"state\.json") as err:
        read_library(data, "RUN/state.json")
    assert words in str(err.value)


def test_the_report_tables_each_known_object_and_what_was_added(tmp_path):
    from objectmap.viz.report import changes_section
    from objectmap.viz.run_folder import RunFolder

    det = watched(known(1, 0, 3.0, 0.5), [scan_with(ROBOT)] * 3)
    changes, _ = det.report([known(9, 2, 6.0, 1.0, "s2")])
    (tmp_path / "changes.json").write_text(json.dumps(changes))
    html = changes_section(RunFolder(tmp_path))
    assert "<td>gone</td>" in html and "9 (2) at 6.00, 1.00" in html and "1 gone" in html and "1 added" in html
    changes["known"][0]["known"]["position"] = "nowhere"  # shown as "?", the page still drawn
    (tmp_path / "changes.json").write_text(json.dumps(changes))
    assert "<td>?</td>" in changes_section(RunFolder(tmp_path))
