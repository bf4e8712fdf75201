"""End to end on the vendored MIT CSAIL excerpt (tests/data/README.md)."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from objectmap import Pipeline, load_config, open_log
from objectmap.eval import read_relations, relation_errors
from objectmap.eval.relations import Relations
from objectmap.io.tum import read_tum
from objectmap.run import execute
from objectmap.types import ReadingLabel

DATA = Path(__file__).parent / "data"
LOG = DATA / "mit-csail-head.clf.gz"
N_SCANS = 150


def _scans(n=N_SCANS):
    with open_log(LOG) as log:
        return list(itertools.islice(log, n))


@pytest.fixture(scope="module")
def slam_run():
    pipe = Pipeline(load_config(overrides=["objects.enabled=false"]))
    results = [pipe.step(s) for s in _scans()]
    pipe.finish()
    return pipe, results


def test_relation_error_on_real_excerpt_beats_odometry(slam_run):
    pipe, _ = slam_run
    stamps, poses = pipe.slam.poses()
    rel = read_relations(DATA / "mit-csail-head.relations")
    inside = rel.t2 <= stamps[-1] + 1e-3
    rel = Relations(rel.t1[inside], rel.t2[inside], rel.deltas[inside], rel.source)
    ours = relation_errors(rel, stamps, poses)
    odom = np.array([s.sensor_odometry().as_array() for s in _scans()])
    raw = relation_errors(rel, stamps, odom)
    assert ours.count == raw.count >= 50
    # Measured 0.02 m / 0.4°; raw odometry scores ~0.05 m / 4° on this excerpt.
    assert ours.trans_mean_m < 0.04
    assert ours.rot_mean_deg < 1.0
    assert ours.rot_mean_deg < raw.rot_mean_deg / 3


def test_every_scan_has_a_pose_and_labels(slam_run):
    pipe, results = slam_run
    stamps, poses = pipe.slam.poses()
    assert len(stamps) == len(results) == N_SCANS
    assert np.all(np.diff(stamps) > 0)
    for r in results:
        assert len(r.localized.labels) == int(r.localized.scan.valid.sum())
    labels = np.concatenate([r.localized.labels for r in results[20:]])
    static = np.mean(labels == ReadingLabel.STATIC)
    assert static > 0.5, "walls of an office corridor must come out static"
    c = pipe.slam.counts
    assert c.readings_static + c.readings_dynamic + c.readings_unlabelled == sum(len(r.localized.labels) for r in results)
    assert pipe.slam.counts.keyframes < N_SCANS


def test_run_outputs_contract(tmp_path):
    pipe = Pipeline(load_config(overrides=["slam.loop_closure.enabled=false"]))
    summary = execute(pipe, _scans(60), tmp_path, input_path=str(LOG))
    for name in ("trajectory.tum", "map.pgm", "map.yaml", "graph.g2o", "tracks.jsonl", "scene.json",
                 "objects.json", "categories.json", "config.yaml", "run.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    stamps, poses = read_tum(tmp_path / "trajectory.tum")
    assert len(stamps) == 60 == summary.scans
    line = (tmp_path / "trajectory.tum").read_text().splitlines()[0].split()
    assert len(line) == 8 and len(line[0].split(".")[1]) >= 6
    def strict(token):
        raise AssertionError(f"tracks.jsonl is not strict JSON: {token}")

    records = [json.loads(x, parse_constant=strict) for x in (tmp_path / "tracks.jsonl").read_text().splitlines()]
    assert len(records) == 60
    np.testing.assert_allclose([r["stamp"] for r in records], stamps, atol=1e-6)
    last_missed: dict[int, int] = {}
    for r in records:
        assert set(r) == {"stamp", "pose", "tracks"} and len(r["pose"]) == 3
        for t in r["tracks"]:
            assert {"id", "x", "y", "radius", "moving", "state", "category", "kind", "missed"} <= set(t)
            assert t["kind"] in ("mover", "object", "unknown") and t["radius"] is not None
            # Scans in a row without a snapshot of the track: 0 when seen, else one more than the scan before.
            assert type(t["missed"]) is int and t["missed"] in (0, last_missed.get(t["id"], 0) + 1)
            last_missed[t["id"]] = t["missed"]
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["status"] == "ok" and run["counts"]["scans"] == 60
    assert len(run["input"]["sha256"]) == 64 and run["versions"]["gtsam"] != "not installed"
    assert {"slam.matching", "slam.grid", "objects.tracking"} <= set(run["stage_seconds"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no temporary files left"


def test_failed_run_keeps_no_partial_outputs(tmp_path):
    def scans():
        yield from _scans(5)
        raise RuntimeError("sensor unplugged")

    with pytest.raises(RuntimeError):
        execute(Pipeline(), scans(), tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["status"] == "error" and "sensor unplugged" in run["error"]
    assert not (tmp_path / "tracks.jsonl").exists() and not (tmp_path / "trajectory.tum").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_same_config_twice_gives_identical_outputs(tmp_path):
    outs = []
    for k in range(2):
        pipe = Pipeline(load_config(overrides=["slam.loop_closure.enabled=false"]))
        execute(pipe, _scans(40), tmp_path / str(k))
        outs.append([(tmp_path / str(k) / n).read_bytes() for n in ("tracks.jsonl", "trajectory.tum", "objects.json", "map.pgm")])
    assert outs[0] == outs[1]


def test_slam_without_odometry_on_a_stationary_laser():
    """The leg_tracker demo laser never moves and the bag has no odometry:
    the motion prior and the matcher must keep every pose at the origin."""
    pipe = Pipeline(load_config(overrides=["objects.enabled=false"]))
    with open_log(DATA / "leg_tracker_stationary_head.bag") as log:
        scans = list(log)
    assert all(s.odometry is None for s in scans)
    for s in scans:
        pipe.step(s)
    pipe.finish()
    _, poses = pipe.slam.poses()
    assert len(poses) == len(scans) == 101
    assert np.abs(poses[:, :2]).max() < 0.05 and np.abs(poses[:, 2]).max() < np.radians(1.0)
    assert pipe.slam.counts.keyframes <= 5  # only the time threshold makes keyframes


def test_a_kidnapped_robot_does_not_break_slam():
    """Odometry that jumps 600 m mid-log (a kidnap, or timing gone wrong) leaves
    the last keyframes far apart; SLAM must carry on, not fail building its
    local map over all of them."""
    from dataclasses import replace

    from objectmap.types import Pose

    scans = _scans(60)
    jumped = [s if k < 30 else replace(s, odometry=Pose(s.odometry.x + 600.0, s.odometry.y, s.odometry.theta))
              for k, s in enumerate(scans)]
    pipe = Pipeline(load_config(None, ["objects.enabled=false"]))
    for scan in jumped:
        pipe.step(scan)
    pipe.finish()
    stamps, poses = pipe.slam.poses()
    assert len(stamps) == 60 and np.isfinite(poses).all()


def test_stamp_jitter_does_not_throw_the_motion_prior():
    """Without odometry the constant-velocity prior seeds each match. Host
    stamps that alternate 2 ms and 400 ms apart (a live sensor, a fast replay)
    must not turn a few centimetres into a metres-long prediction."""
    from dataclasses import replace

    scans, t, jittered = _scans(150), 0.0, []
    for k, s in enumerate(scans):
        t += 0.002 if k % 2 else 0.4
        jittered.append(replace(s, stamp=scans[0].stamp + t, odometry=None))
    pipe = Pipeline(load_config(None, ["objects.enabled=false"]))
    for scan in jittered:
        pipe.step(scan)
    assert pipe.slam.counts.matches_failed == 0
