"""The world description (Figure 5(d)): permanent cells as run-length rows,
the kinds of entity, track history, and the JSON documents."""

from __future__ import annotations

import json

import numpy as np
import pytest

from objectmap.objects.categorization import CategoryLibrary
from objectmap.objects.image import StandardImage
from objectmap.objects.scene import (
    StaticEnvironment,
    TrackHistory,
    TrackRecord,
    build_scene,
    categories_json,
    convex_hull,
    objects_json,
    track_kind,
)
from objectmap.objects.shape import ModelStatus
from objectmap.types import CellLabel, Pose, Snapshot, TrackingStep, TrackObservation

P, T, U = int(CellLabel.PERMANENT), int(CellLabel.TRANSIENT), int(CellLabel.UNKNOWN)


def test_permanent_cells_as_run_length_rows_by_hand():
    labels = np.array([
        [U, P, P, T, U],
        [T, T, T, T, T],
        [P, U, U, P, P],
    ])
    env = StaticEnvironment.from_labels(labels, origin=(-1.0, 2.0), resolution_m=0.5)
    np.testing.assert_array_equal(env.runs, [[0, 1, 2], [2, 0, 1], [2, 3, 2]])
    assert env.n_cells == 5
    # Cell (row, col) centre: (ox + (col + ½)·res, oy + (row + ½)·res).
    np.testing.assert_allclose(env.cell_centres(), [[-0.25, 2.25], [0.25, 2.25], [-0.75, 3.25],
                                                   [0.75, 3.25], [1.25, 3.25]])
    assert env.to_json() == {"origin": [-1.0, 2.0], "resolution_m": 0.5, "rows": 3, "cols": 5, "cells": 5,
                             "permanent_runs": [[0, 1, 2], [2, 0, 1], [2, 3, 2]]}
    empty = StaticEnvironment.from_labels(np.zeros((2, 2), dtype=np.int8), (0, 0), 0.1)
    assert empty.n_cells == 0 and empty.cell_centres().shape == (0, 2)
    with pytest.raises(ValueError, match="2D grid"):
        StaticEnvironment.from_labels(np.zeros(4), (0, 0), 0.1)
    with pytest.raises(ValueError, match="resolution_m"):
        StaticEnvironment.from_labels(labels, (0, 0), 0.0)


def test_convex_hull_and_its_degenerate_cases():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.7]], dtype=float)
    hull = convex_hull(square)
    assert len(hull) == 4 and {tuple(p) for p in hull} == {(0, 0), (1, 0), (1, 1), (0, 1)}
    np.testing.assert_allclose(convex_hull(np.array([[0, 0], [1, 1], [2, 2.0]])), [[0, 0], [2, 2]])
    np.testing.assert_allclose(convex_hull(np.array([[3.0, 4.0]])), [[3.0, 4.0]])


def _traj(*xy, t0=0.0):
    return np.array([[t0 + k, x, y] for k, (x, y) in enumerate(xy)])


def test_scene_sorts_trackers_into_the_kinds_of_entity():
    box = np.array([[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4], [0.2, 0.2]], dtype=float)
    tracks = [
        TrackRecord(1, _traj((0, 0), (0.5, 0), (1.0, 0.1)), "moving", moving=True),  # pedestrian
        TrackRecord(2, _traj((3, 3), (3, 3)), "classified", category=0, shape_points=box + 3),
        TrackRecord(3, _traj((5, 1)), "modelling", snapshot_points=np.array([[5.0, 1.0], [5.1, 1.0]])),
        TrackRecord(4, _traj((7, 7)), "tracking", ended=True),  # gone: history only
        TrackRecord(5, _traj((9, 9)), "classified", ended=True, category=1, shape_points=box),  # known, out of sight
    ]
    labels = np.full((4, 4), T)
    labels[0] = P
    scene = build_scene(labels, (0.0, 0.0), 0.1, Pose(1.0, 2.0, 0.5), tracks, stamp=12.5)
    assert [r.track_id for r in scene.moving] == [1]
    assert [r.track_id for r in scene.classified] == [2, 5]
    assert [r.track_id for r in scene.other] == [3]
    doc = scene.to_json()
    json.dumps(doc)  # plain data all the way down
    assert set(doc) == {"stamp", "robot", "static", "moving_objects", "classified_objects", "other_objects"}
    assert doc["robot"] == {"x": 1.0, "y": 2.0, "theta": 0.5}
    assert doc["static"]["permanent_runs"] == [[0, 0, 4]]
    assert doc["moving_objects"][0]["trajectory"] == [[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [2.0, 1.0, 0.1]]
    known = doc["classified_objects"][0]
    assert known["category"] == 0 and not known["ended"] and len(known["hull"]) == 4
    assert doc["classified_objects"][1]["ended"]
    assert doc["other_objects"][0] == {"id": 3, "state": "modelling", "position": [5.0, 1.0],
                                       "snapshot": [[5.0, 1.0], [5.1, 1.0]]}
    with pytest.raises(ValueError, match="trajectory"):
        TrackRecord(9, np.zeros((0, 3)), "tracking")


def _snap(x, y):
    pts = np.array([[x, y], [x + 0.1, y]])
    return Snapshot(0.0, 0, pts, pts, pts.mean(axis=0), 0.05, np.zeros(2))


def test_track_history_feeds_objects_json():
    hist = TrackHistory()
    model = ModelStatus(2, "classified", "frozen", (np.array([[1.0, 1.0], [1.2, 1.0]]),), (1, 0), False, False,
                        category=4)
    for k in range(3):
        obs = [TrackObservation(1, _snap(0.5 * k, 0.0), True, np.array([0.5 * k, 0.0])),
               TrackObservation(2, _snap(1.0, 1.0) if k != 1 else None, False, np.array([1.0, 1.0]))]
        hist.update(TrackingStep(float(k), k, tuple(obs)), {2: model})
    hist.update(TrackingStep(3.0, 3, (), ended=(1,)))
    recs = {r.track_id: r for r in hist.records()}
    assert recs[1].ended and recs[1].moving and recs[1].state == "moving"
    assert (recs[1].first_stamp, recs[1].last_stamp) == (0.0, 2.0)
    np.testing.assert_allclose(recs[1].snapshot_points, [[1.0, 0.0], [1.1, 0.0]])
    assert recs[2].category == 4 and recs[2].state == "classified" and not recs[2].ended
    doc = objects_json(hist.records())
    json.dumps(doc)
    by_id = {o["id"]: o for o in doc["objects"]}
    assert by_id[1]["state"] == "ended" and by_id[1]["last_state"] == "moving" and by_id[1]["shape_model"] is None
    assert by_id[2]["shape_model"] == [[1.0, 1.0], [1.2, 1.0]] and by_id[2]["category"] == 4
    assert by_id[2]["trajectory"] == [[0.0, 1.0, 1.0], [1.0, 1.0, 1.0], [2.0, 1.0, 1.0]]


def test_categories_json():
    lib = CategoryLibrary(epsilon_m=0.1)
    sq = np.array([[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]])
    lib.add(StandardImage((sq[:2], sq[2:]), 0.25, np.array([1.0, -2.0]), 0.2828), members=(7,))
    doc = categories_json(lib)
    json.dumps(doc)
    (cat,) = doc["categories"]
    assert cat["id"] == 0 and cat["members"] == [7] and cat["rotation_rad"] == 0.25
    assert cat["snapshots"] == [[[-0.2, -0.2], [0.2, -0.2]], [[0.2, 0.2], [-0.2, 0.2]]]
    assert len(cat["hull"]) == 4 and doc["epsilon_m"] == 0.1 and doc["delta_C"] == 0.33


def test_track_kind_follows_the_papers_ontology():
    # (mover, young, category, complete model) -> kind
    assert track_kind(False, True, None, False) == "unknown"  # too young to say
    assert track_kind(False, False, None, False) == "object"  # still for a whole window
    assert track_kind(True, True, None, False) == "mover"
    assert track_kind(True, False, None, False) == "mover"  # stays a mover while it stands
    assert track_kind(True, False, 3, False) == "object"  # classified into a shape category
    assert track_kind(True, False, None, True) == "object"  # a stable (complete) shape model


def test_a_mover_that_stands_is_still_in_the_scene_as_a_mover():
    hist = TrackHistory()
    for k in range(4):
        hist.update(TrackingStep(float(k), k, (TrackObservation(1, _snap(1.0, 0.0), k == 1, np.array([1.0, 0.0]),
                                                                mover=k >= 1, young=k < 2),)))
        assert hist.kind_of(1) == ("unknown" if k == 0 else "mover")
    (rec,) = hist.records()
    assert rec.kind == "mover" and not rec.moving
    scene = build_scene(np.full((2, 2), T), (0.0, 0.0), 0.1, Pose(), [rec])
    assert [r.track_id for r in scene.moving] == [1] and not scene.other
    assert objects_json([rec])["objects"][0]["kind"] == "mover"
