"""Tracking scored against a simulation's truth (objectmap.eval.all.tracking_frames / evaluate_tracking and
``objectmap eval mot --truth``): which true movers are scored (all, or only the walkers), which scans are
frames (all, or the span with a true mover), and in which frame (the world, or each scan's sensor frame).

One small simulation serves every test: a 10 m x 8 m room, the robot driving 2 m, a walker crossing in
front of it from 0.5 s and someone standing still from 0.6 s (3 s, 46 scans). The runs scored are written
by hand from the truth (exact tracks, so every count is known), except one real run of the pipeline on
the simulated log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from objectmap.eval.all import evaluate_tracking, pair_run_with_truth, tracking_frames, true_movers
from objectmap.io.tum import write_tum
from objectmap.sim import read_truth, scenario_from_dict, simulate
from objectmap.types import Pose

DATA = Path(__file__).parent / "data"
WALKER, STANDER = 0, 1  # entity columns (ids 1 and 2)


def _scenario() -> dict:
    return {
        "name": "walk_and_stand",
        "seed": 4,
        "duration_s": 3.0,
        "world": {"walls": [{"points_m": [[-5, -4], [5, -4], [5, 4], [-5, 4]], "closed": True}]},
        # Off round coordinates, as every built-in scenario starts (walls off the cell edges).
        "robot": {"start": {"x_m": -3.013, "y_m": 0.021, "theta_deg": 3.0}, "waypoints": [{"x_m": -1.0, "y_m": 0.3}]},
        "people": [
            {"name": "walker", "appear_s": 0.5, "speed_mps": 1.2,
             "path": [{"x_m": 2.5, "y_m": -3.0}, {"x_m": 2.5, "y_m": 3.0}]},
            {"name": "stander", "appear_s": 0.6, "path": [{"x_m": 1.5, "y_m": 2.0, "pause_s": 100}, {"x_m": 1.6, "y_m": 2.0}]},
        ],
    }


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    simulate(scenario_from_dict(_scenario()), out)
    truth = read_truth(out)
    movers = true_movers(truth)
    # Preconditions of the tests below: both people are true movers on some scans, never on the first
    # few, the walker walks and the stander stands.
    assert movers[:, WALKER].sum() >= 10 and movers[:, STANDER].sum() >= 10 and not movers[:5].any()
    for e, spread in ((WALKER, (2.0, np.inf)), (STANDER, (-1.0, 0.1))):
        xy = truth.entity_poses[movers[:, e], e, :2]
        assert spread[0] < np.hypot(*(xy - xy[0]).T).max() < spread[1]
    return out


def _write_run(folder: Path, sim_dir: Path, *, map_in_world: Pose = Pose(), drift=None, stander=True) -> Path:
    """A run whose movers sit exactly on the true movers of every scan.

    The run's map is the world seen through ``map_in_world``; ``drift(n)`` (a Pose, default identity) is
    an error of scan n's pose that the run's tracks share, as when SLAM drifts and the tracker, which
    works in the map, drifts with it. ``stander=False`` leaves the stander without a track."""
    truth = read_truth(sim_dir)
    movers = true_movers(truth)
    folder.mkdir()
    to_map = map_in_world.inverse()
    poses, lines = [], []
    for n in range(truth.scans):
        d = drift(n) if drift else Pose()
        pose = d.compose(to_map.compose(Pose.from_array(truth.sensor_poses[n])))
        poses.append(pose.as_array())
        tracks = []
        for e in np.flatnonzero(movers[n]):
            if e == STANDER and not stander:
                continue
            x, y = d.transform(to_map.transform(truth.entity_poses[n, e, None, :2]))[0]
            tracks.append({"id": 100 + int(e), "x": float(x), "y": float(y), "radius": 0.2, "moving": True,
                           "state": "moving", "category": None, "kind": "mover", "missed": 0})
        lines.append(json.dumps({"stamp": float(truth.stamps[n]), "pose": [float(v) for v in poses[-1]],
                                 "tracks": tracks}))
    write_tum(folder / "trajectory.tum", truth.stamps, np.array(poses))
    (folder / "tracks.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def _counts(r) -> tuple:
    return (r.frames, r.skipped_frames, r.annotations, r.matches, r.misses, r.false_positives, r.id_switches,
            r.dont_care)


@pytest.fixture(scope="module")
def runs(sim, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    return {
        "perfect": _write_run(root / "perfect", sim),
        "moved": _write_run(root / "moved", sim, map_in_world=Pose(4.0, -7.0, 2.0)),
        # 1.5 cm and 0.4 degrees more per scan: 0.7 m and 18 degrees off by the last scan.
        "drifting": _write_run(root / "drifting", sim, drift=lambda n: Pose(0.015 * n, 0.0, np.radians(0.4) * n)),
        "no_stander_track": _write_run(root / "no_stander_track", sim, stander=False),
    }


# ------------------------------------------------------------------ frames
def test_a_perfect_run_scores_the_same_in_the_sensor_frame_as_in_the_world(sim, runs):
    pair = pair_run_with_truth(runs["perfect"], sim)
    n_movers = int(true_movers(pair.truth).sum())
    world, sensor = (evaluate_tracking(pair, frame=f) for f in ("world", "sensor"))
    assert world.annotations == n_movers and world.matches == n_movers
    assert (world.mota, world.false_positives, world.id_switches) == (1.0, 0, 0)
    assert _counts(sensor) == _counts(world)
    assert world.motp_m < 1e-4 and sensor.motp_m < 1e-4  # truth.tum's 6 decimals


def test_a_run_moved_as_a_whole_scores_the_same_in_either_frame(sim, runs):
    # Its map is the world turned by 2 rad and shifted by metres: the world frame undoes that with the
    # alignment of the trajectories, the sensor frame never needs it.
    pair = pair_run_with_truth(runs["moved"], sim)
    assert pair.ate.rmse_m < 1e-4
    perfect = evaluate_tracking(pair_run_with_truth(runs["perfect"], sim))
    for frame in ("world", "sensor"):
        r = evaluate_tracking(pair, frame=frame)
        assert _counts(r) == _counts(perfect), frame
        assert r.motp_m < 1e-4, frame


def test_a_drifting_map_counts_against_tracking_in_the_world_frame_only(sim, runs):
    # Poses and tracks drift together. The trajectory stays within a few decimetres of the truth after
    # the alignment, but its heading error, seen 4-5 m away where the people are, puts every track
    # metres off them in the world; seen from the pose the run had for that scan, each track is
    # exactly where its person was.
    pair = pair_run_with_truth(runs["drifting"], sim)
    assert pair.ate.rmse_m < 0.3
    world, sensor = (evaluate_tracking(pair, frame=f) for f in ("world", "sensor"))
    assert world.annotations == sensor.annotations > 0
    assert world.matches < world.annotations / 2 and world.false_positives > 0 and world.mota < 0.5
    assert (sensor.mota, sensor.misses, sensor.false_positives) == (1.0, 0, 0)
    assert sensor.motp_m < 1e-4


# ------------------------------------------------------- who is scored
def test_walkers_score_the_walker_and_a_track_on_the_stander_is_dont_care(sim, runs):
    pair = pair_run_with_truth(runs["perfect"], sim)
    movers = true_movers(pair.truth)
    every = evaluate_tracking(pair, annotations="all")
    assert every.annotations == movers.sum() and every.dont_care == 0
    for frame in ("world", "sensor"):
        r = evaluate_tracking(pair, annotations="walkers", frame=frame)
        assert r.annotations == r.matches == movers[:, WALKER].sum(), frame
        # The stander's track is on a don't-care person wherever a walker makes the scan a frame
        # (these rules skip scans without a scored person altogether).
        assert r.false_positives == 0, frame
        assert r.dont_care == (movers[:, WALKER] & movers[:, STANDER]).sum() > 0, frame
        assert r.first_sight.people == 1 and r.first_sight.delays_frames == (0,), frame
    # Without a track on the stander, scoring everyone misses it; scoring the walkers does not.
    pair = pair_run_with_truth(runs["no_stander_track"], sim)
    assert evaluate_tracking(pair).misses == movers[:, STANDER].sum()
    r = evaluate_tracking(pair, annotations="walkers")
    assert (r.misses, r.dont_care, r.mota) == (0, 0, 1.0)


def test_tracking_frames_keep_the_dont_care_positions_in_the_frame_compared_in(sim, runs):
    pair = pair_run_with_truth(runs["moved"], sim)
    truth, movers = pair.truth, true_movers(pair.truth)
    n = int(np.flatnonzero(movers[:, WALKER] & movers[:, STANDER])[0])
    for frame in ("world", "sensor"):
        f = tracking_frames(pair, annotations="walkers", frame=frame)[n]
        assert f.gt_ids.tolist() == [WALKER + 1] and len(f.dc_xy) == 1
        stander = truth.entity_poses[n, STANDER, None, :2]
        if frame == "sensor":
            stander = Pose.from_array(truth.sensor_poses[n]).inverse().transform(stander)
        np.testing.assert_allclose(f.dc_xy, stander, atol=1e-9)
        hyp = dict(zip(f.hyp_ids.tolist(), f.hyp_xy))
        np.testing.assert_allclose(hyp[100 + STANDER], f.dc_xy[0], atol=1e-4)


def test_span_keeps_the_scans_from_the_first_true_mover_to_the_last(sim, runs):
    pair = pair_run_with_truth(runs["perfect"], sim)
    movers = true_movers(pair.truth)
    seen = np.flatnonzero(movers.any(axis=1))
    first, last = int(seen[0]), int(seen[-1])
    assert first > 0  # nobody in sight on the first scans
    assert len(tracking_frames(pair)) == pair.truth.scans
    span = tracking_frames(pair, frames="span")
    assert len(span) == last - first + 1
    assert span[0].stamp == pytest.approx(pair.truth.stamps[first]) and len(span[0].gt_ids) > 0
    # The stander counts for the span even when only walkers are scored: it is in sight before the
    # walker, and the span starts with it.
    assert first < np.flatnonzero(movers[:, WALKER])[0]
    assert len(tracking_frames(pair, frames="span", annotations="walkers")) == last - first + 1
    every, spanned = evaluate_tracking(pair), evaluate_tracking(pair, frames="span")
    assert spanned.skipped_frames == every.skipped_frames - first - (pair.truth.scans - 1 - last)
    assert (spanned.annotations, spanned.matches) == (every.annotations, every.matches)


def test_bad_options_name_the_option(sim, runs):
    pair = pair_run_with_truth(runs["perfect"], sim)
    with pytest.raises(ValueError, match="annotations must be"):
        evaluate_tracking(pair, annotations="standing")
    with pytest.raises(ValueError, match="frames must be"):
        evaluate_tracking(pair, frames="annotated")
    with pytest.raises(ValueError, match="frame must be"):
        evaluate_tracking(pair, frame="laser")


# ------------------------------------------------------------------ CLI
def test_cli_eval_mot_truth_sensor_walkers_span(sim, runs, tmp_path, capsys):
    from objectmap.cli import main

    run = runs["drifting"]
    out = tmp_path / "mot.json"
    assert main(["eval", "mot", str(run), "--truth", str(sim), "--frame", "sensor", "--annotations", "walkers",
                 "--frames", "span", "--json", str(out)]) == 0
    assert "| MOTA | 100.0 % |" in capsys.readouterr().out
    details = json.loads(out.read_text())["tracking"]
    assert details["scored_annotations"] == "walkers" and details["scored_frames"] == "span"
    assert details["compared_in"] == "sensor frame"
    assert details["mota"] == 1.0 and details["false_positives"] == 0 and details["hypotheses_on_dont_care"] > 0
    assert details["first_sight"]["people"] == 1 and details["first_sight"]["median_frames"] == 0.0
    # The same run in the world frame (the default): the drift shows.
    assert main(["eval", "mot", str(run), "--truth", str(sim), "--json", str(out)]) == 0
    capsys.readouterr()
    details = json.loads(out.read_text())["tracking"]
    assert details["compared_in"] == "world frame" and details["scored_annotations"] == "all"
    assert details["mota"] < 0.5


def test_cli_frame_is_only_for_truth(runs, capsys):
    from objectmap.cli import main

    bag = DATA / "general_tracking_moving_head.bag"
    assert main(["eval", "mot", str(runs["perfect"]), "--bag", str(bag), "--frame", "sensor"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("objectmap: error: --frame:") and "only with --truth" in err


# ------------------------------------------------------------ a real run
@pytest.fixture(scope="module")
def real_run(sim, tmp_path_factory) -> Path:
    from objectmap.cli import main

    out = tmp_path_factory.mktemp("real") / "run"
    assert main(["run", str(sim / "log.clf"), "--out", str(out), "--quiet"]) == 0
    return out


def test_a_real_run_whose_map_holds_scores_alike_in_both_frames(sim, real_run):
    pair = pair_run_with_truth(real_run, sim)
    assert pair.ate.rmse_m < 0.05  # a 2 m drive in a plain room: SLAM is near perfect
    movers = true_movers(pair.truth)
    world, sensor = (evaluate_tracking(pair, frame=f) for f in ("world", "sensor"))
    assert world.annotations == sensor.annotations == movers.sum()
    assert world.matches + world.misses == sensor.matches + sensor.misses == world.annotations
    assert abs(world.matches - sensor.matches) <= 1
    if world.matches and sensor.matches:
        assert abs(world.motp_m - sensor.motp_m) < 0.02
    walkers = evaluate_tracking(pair, frame="sensor", annotations="walkers")
    assert walkers.annotations == movers[:, WALKER].sum() < sensor.annotations
