"""Per-stage evaluation against ground truth: labels, categories, frames, evaluate_all and the CLI."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from objectmap.cli import main
from objectmap.eval.all import evaluate_all, true_movers
from objectmap.eval.categories import (
    adjusted_rand_index,
    contingency,
    normalized_mutual_information,
    partition_scores,
)
from objectmap.eval.labels import label_scores
from objectmap.eval.runfiles import map_to_world, read_tracks
from objectmap.eval.trajectory import compose_poses
from objectmap.io.tum import write_tum
from objectmap.sim.truth import Entity, Truth, TruthError, write_truth
from objectmap.types import Pose


# ------------------------------------------------------------------ labels
def test_label_scores_on_a_tiny_array():
    # truth: -1 no return, 0 static world, k >= 1 entity; run: -1 no reading, 0 static, 1 dynamic, 2 unlabelled
    truth = np.array([0, 0, 0, 1, 1, 2, 2, -1, 0, 3])
    pred = np.array([0, 1, 2, 1, 1, 1, 2, 1, -1, 0])
    s = label_scores(pred, truth)
    assert (s.readings, s.excluded) == (8, 2)  # beam 7 (no return) and beam 8 (no reading) excluded
    assert (s.true_positives, s.false_positives, s.false_negatives) == (3, 1, 2)
    assert s.precision == pytest.approx(3 / 4) and s.recall == pytest.approx(3 / 5)
    assert s.f1 == pytest.approx(2 * 0.75 * 0.6 / 1.35)
    assert (s.unlabelled, s.unlabelled_dynamic) == (2, 1) and s.unlabelled_rate == pytest.approx(2 / 8)
    assert s.static_precision == pytest.approx(1 / 2) and s.static_recall == pytest.approx(1 / 3)
    assert math.isnan(label_scores(np.zeros(3, int), np.zeros(3, int)).precision)  # nothing labelled dynamic
    with pytest.raises(ValueError, match="must be one of"):
        label_scores(np.array([5]), np.array([0]))


# -------------------------------------------------------------- partitions
def _ari_by_pairs(u, v) -> float:
    """Hubert & Arabie's ARI, counted over explicit pairs of instances."""
    pairs = list(itertools.combinations(range(len(u)), 2))
    both = sum(u[i] == u[j] and v[i] == v[j] for i, j in pairs)
    same_u = sum(u[i] == u[j] for i, j in pairs)
    same_v = sum(v[i] == v[j] for i, j in pairs)
    expected = same_u * same_v / len(pairs)
    return (both - expected) / ((same_u + same_v) / 2 - expected)


def _nmi_by_probabilities(u, v) -> float:
    n = len(u)
    pu = {a: sum(x == a for x in u) / n for a in set(u)}
    pv = {b: sum(y == b for y in v) / n for b in set(v)}
    mi = 0.0
    for a, pa in pu.items():
        for b, pb in pv.items():
            p = sum(x == a and y == b for x, y in zip(u, v)) / n
            if p > 0:
                mi += p * math.log(p / (pa * pb))
    hu = -sum(p * math.log(p) for p in pu.values())
    hv = -sum(p * math.log(p) for p in pv.values())
    return mi / ((hu + hv) / 2)


def test_identical_partitions_score_one_whatever_the_names():
    s = partition_scores(["bin", "bin", "chair", "robot", "chair"], [7, 7, 2, 5, 2])
    assert (s.purity, s.ari, s.nmi) == (1.0, 1.0, pytest.approx(1.0))
    assert (s.instances, s.true_classes, s.clusters) == (5, 3, 3)


def test_independent_partitions_known_values():
    # Each learned category holds one of each class: no information at all.
    s = partition_scores([0, 0, 1, 1], [0, 1, 0, 1])
    assert s.purity == 0.5 and s.ari == pytest.approx(-0.5) and s.nmi == pytest.approx(0.0, abs=1e-12)


def test_ari_and_nmi_match_the_textbook_formulas():
    rng = np.random.default_rng(3)
    structured = np.repeat([0, 1, 2], 8)
    noisy = structured.copy()
    flip = rng.choice(len(noisy), 7, replace=False)
    noisy[flip] = rng.integers(0, 4, len(flip))
    for u, v in ((structured, noisy), (structured, rng.integers(0, 3, 24)), ([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2])):
        u, v = list(u), list(v)
        table = contingency(u, v)
        assert adjusted_rand_index(table) == pytest.approx(_ari_by_pairs(u, v))
        assert normalized_mutual_information(table) == pytest.approx(_nmi_by_probabilities(u, v))
    # A hand-worked case: Σ C(n_ij, 2) = 2, Σ C(a_i, 2) = 6, Σ C(b_j, 2) = 3, C(6, 2) = 15.
    assert adjusted_rand_index(contingency([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2])) == pytest.approx(0.8 / 3.3)


def test_partition_of_nothing_is_undefined():
    s = partition_scores([], [])
    assert s.instances == 0 and math.isnan(s.purity) and math.isnan(s.ari) and math.isnan(s.nmi)


# ------------------------------------------------------- a tiny world + run
N, B = 20, 12
STAMPS = 100.0 + 0.1 * np.arange(N)
MAP_IN_WORLD = Pose(1.0, -2.0, 0.5)  # the run's map frame, seen from the world


def _truth() -> Truth:
    """A person walking (beams 2-4), bin 1 (beams 5-6), a chair that appears at
    scan 5 (beams 7-8; static world before), bin 2 (beams 9-10); beam 11 no return."""
    k = np.arange(N)
    sensor = np.column_stack((0.1 * k, np.zeros(N), np.zeros(N)))
    poses = np.full((N, 4, 3), np.nan)
    poses[:, 0] = np.column_stack((2 + 0.1 * k, np.ones(N), np.zeros(N)))
    poses[:, 1] = (3.0, -1.0, 0.0)
    poses[5:, 2] = (5.0, 2.0, 0.0)
    poses[:, 3] = (6.0, -2.0, 0.0)
    beams = np.tile(np.array([0, 0, 1, 1, 1, 2, 2, 3, 3, 4, 4, -1], dtype=np.int32), (N, 1))
    beams[:5, 7:9] = 0
    moving = np.zeros((N, 4), dtype=bool)
    moving[:, 0] = True
    entities = (Entity(1, "alice", "person", "person"), Entity(2, "bin1", "object", "bin"),
                Entity(3, "chair1", "object", "chair"), Entity(4, "bin2", "object", "bin"))
    return Truth(STAMPS, sensor, beams, poses, moving, entities, scenario="tiny", seed=1)


def _to_map(xy) -> tuple[float, float]:
    x, y = MAP_IN_WORLD.inverse().transform(np.array([xy]))[0]
    return float(x), float(y)


def _write_run(folder: Path, truth: Truth) -> None:
    folder.mkdir()
    run_poses = compose_poses(np.tile(MAP_IN_WORLD.inverse().as_array(), (N, 1)), truth.sensor_poses)
    write_tum(folder / "trajectory.tum", STAMPS, run_poses)
    labels = np.tile(np.array([0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, -1], dtype=np.int8), (N, 1))
    labels[:5, 7:9] = 0  # the chair's place is static wall before it appears: right
    labels[0, 2:5] = 2  # the person unlabelled on the first scan
    labels[10, 1] = 1  # one wall reading wrongly dynamic
    np.savez(folder / "labels.npz", labels=labels.ravel(), offsets=np.arange(N + 1) * B, stamps=STAMPS)

    def track(tid, xy, moving, state, cat=None, missed=0):
        x, y = _to_map(xy)
        return {"id": tid, "x": x, "y": y, "radius": 0.2, "moving": moving, "state": state, "category": cat,
                "missed": missed}

    lines = []
    for k in range(N):
        person = truth.entity_poses[k, 0, :2] + (0.1, 0.0)  # every estimate 0.1 m off: MOTP 0.1
        tracks = [track(7 if k < 10 else 8, person, True, "moving")]  # one id switch at scan 10
        if k == 3:
            tracks.append(track(9, (20.0, 20.0), True, "moving", missed=1))  # one false positive, coasting
        tracks.append(track(20, (3.05, -1.0), False, "modelling" if k < 8 else "complete" if k < 10 else "classified",
                            0 if k >= 10 else None))
        if k >= 5:
            tracks.append(track(21, (5.0, 2.1), False, "modelling" if k < 12 else "uncertain" if k < 15 else "classified",
                                1 if k >= 15 else None))
        if k >= 6:
            tracks.append(track(22, (6.0, -2.0), False, "modelling" if k < 10 else "classified", 0 if k >= 10 else None))
        if k >= 15:
            tracks.append(track(23, (3.0, -0.9), False, "uncertain"))  # a second tracker on bin 1, undecided
        pose = [float(v) for v in run_poses[k]]
        lines.append(json.dumps({"stamp": float(STAMPS[k]), "pose": pose, "tracks": tracks}))
    (folder / "tracks.jsonl").write_text("\n".join(lines) + "\n")
    objects = [(7, "moving", None), (8, "moving", None), (9, "moving", None), (20, "classified", 0),
               (21, "classified", 1), (22, "classified", 0), (23, "uncertain", None)]
    (folder / "objects.json").write_text(json.dumps({"objects": [
        {"id": i, "first_stamp": 0, "last_stamp": 0, "state": "ended", "last_state": s, "moving": s == "moving",
         "category": c, "trajectory": [], "shape_model": None} for i, s, c in objects]}))
    (folder / "categories.json").write_text(json.dumps({"epsilon_m": 0.1, "delta_C": 0.33,
                                                        "categories": [{"id": 0}, {"id": 1}]}))


@pytest.fixture
def world(tmp_path):
    truth = _truth()
    sim, run = tmp_path / "sim", tmp_path / "run"
    sim.mkdir()
    write_truth(sim, truth)
    write_tum(sim / "truth.tum", truth.stamps, truth.sensor_poses)
    _write_run(run, truth)
    return run, sim


def test_frame_alignment_recovers_the_map_to_world_transform(world):
    run, _ = world
    truth = _truth()
    from objectmap.io.tum import read_tum

    ate = map_to_world(*read_tum(run / "trajectory.tum"), truth.stamps, truth.sensor_poses)
    T = ate.alignment
    assert (T.x, T.y, T.theta) == pytest.approx((MAP_IN_WORLD.x, MAP_IN_WORLD.y, MAP_IN_WORLD.theta), abs=1e-5)
    assert ate.rmse_m < 1e-5
    world_xy = read_tracks(run / "tracks.jsonl").transformed(T).xy
    assert world_xy[0] == pytest.approx(truth.entity_poses[0, 0, :2] + (0.1, 0.0), abs=1e-5)


def test_true_movers_need_three_beams():
    truth = _truth()
    m = true_movers(truth)
    assert m[:, 0].all() and not m[:, 1:].any()  # the person; the still objects are no movers
    assert not true_movers(truth, min_beams=4).any()  # the person is hit by exactly 3 beams


def test_evaluate_all_on_a_tiny_hand_made_run(world):
    run, sim = world
    ev = evaluate_all(run, sim)
    m = ev.metrics
    assert m["slam.ate_rmse_m"] < 1e-5 and m["slam.poses"] == N
    # labels: 11 readings per scan evaluated (beam 11 has no return): person 3, bin1 2, chair 2 (from scan 5), bin2 2
    assert m["individuation.readings"] == 11 * N
    assert m["individuation.true_dynamic"] == 60 + 40 + 30 + 40
    assert m["individuation.dynamic_precision"] == pytest.approx(167 / 168)
    assert m["individuation.dynamic_recall"] == pytest.approx(167 / 170)
    assert m["individuation.unlabelled_rate"] == pytest.approx(3 / 220)
    # tracking: 20 annotations, one switch, one false positive, every match 0.1 m off
    assert (m["tracking.annotations"], m["tracking.matches"], m["tracking.id_switches"], m["tracking.false_positives"]) == (20, 20, 1, 1)
    assert m["tracking.mota"] == pytest.approx(0.9) and m["tracking.motp_m"] == pytest.approx(0.1, abs=1e-5)
    # categories: bins → 0, chair → 1: a perfect partition; tracker 23 is undecided
    assert (m["categories.purity"], m["categories.ari"], m["categories.nmi"]) == (1.0, 1.0, pytest.approx(1.0))
    assert (m["categories.instances"], m["categories.learned"], m["categories.true_classes"]) == (3, 2, 2)
    assert m["categories.uncertain_rate"] == pytest.approx(1 / 4)
    times = {o.name: (o.complete_after_s, o.classified_after_s) for o in ev.categories.objects}
    assert times["bin1"] == pytest.approx((0.8, 1.0))
    assert times["chair1"] == pytest.approx((0.7, 1.0))  # seen from scan 5; uncertain counts as complete
    assert times["bin2"] == pytest.approx((1.0, 1.0))
    assert m["categories.time_to_complete_mean_s"] == pytest.approx(2.5 / 3)
    # files
    rows = list(csv.reader((run / "eval.csv").read_text().splitlines()))
    assert rows[0] == ["metric", "value"] and [r[0] for r in rows[1:]] == list(m)
    data = json.loads((run / "eval.json").read_text())
    assert data["metrics"]["tracking.mota"] == pytest.approx(0.9)
    text = (run / "eval.md").read_text()
    assert "| `tracking.mota` | 0.9000 |" in text and "| chair1 | chair |" in text


def test_metric_names_are_the_documented_ones(world):
    import objectmap.eval.all as all_module

    run, sim = world
    names = tuple(evaluate_all(run, sim, write=False).metrics)
    assert names == all_module.METRIC_NAMES
    doc = all_module.__doc__
    table = doc[doc.index("=====") : doc.rindex("=====")]  # the docstring's table of names
    assert all(f"``{n}``" in table for n in names)
    assert not (run / "eval.md").exists()


def test_evaluate_all_without_movers_or_objects_is_nan_not_an_error(tmp_path):
    truth = _truth()
    empty = Truth(truth.stamps, truth.sensor_poses, np.where(truth.beam_entity > 0, 0, truth.beam_entity),
                  np.zeros((N, 0, 3)), np.zeros((N, 0), bool), ())
    sim = tmp_path / "sim"
    sim.mkdir()
    write_truth(sim, empty)  # no truth.tum: the poses of truth.npz stand in
    _write_run(tmp_path / "run", truth)
    m = evaluate_all(tmp_path / "run", sim).metrics
    assert math.isnan(m["tracking.mota"]) and math.isnan(m["categories.ari"]) and math.isnan(m["individuation.dynamic_recall"])
    assert m["slam.ate_rmse_m"] < 1e-5 and m["tracking.annotations"] == 0


# --------------------------------------------------------------------- CLI
def test_cli_eval_all_labels_and_mot_truth(world, capsys):
    run, sim = world
    assert main(["eval", "all", str(run), str(sim), "--csv", str(run / "x.csv")]) == 0
    out = capsys.readouterr().out
    assert "| `categories.ari` | 1 |" in out and (run / "eval.json").exists() and (run / "x.csv").exists()
    assert main(["eval", "labels", str(run), str(sim), "--json", str(run / "l.json")]) == 0
    assert "dynamic precision | 99.4 %" in capsys.readouterr().out
    assert json.loads((run / "l.json").read_text())["metrics"]["individuation.readings"] == 220
    assert main(["eval", "mot", str(run), "--truth", str(sim)]) == 0
    assert "| MOTA | 90.0 % |" in capsys.readouterr().out
    for flag, name in (([], "all.json"), (["--seen-only"], "seen.json")):
        assert main(["eval", "mot", str(run), "--truth", str(sim), *flag, "--json", str(run / name)]) == 0
    capsys.readouterr()
    every, seen = (json.loads((run / n).read_text())["tracking"] for n in ("all.json", "seen.json"))
    # Track 9 coasts through scan 3 (no snapshot of it there): scored only where seen, it is no false positive.
    assert seen["annotations"] == every["annotations"] and seen["hypotheses"] == every["hypotheses"] - 1
    assert seen["false_positives"] == every["false_positives"] - 1 == 0
    assert main(["eval", "mot", str(run), "--truth", str(sim), "--sector", "-80", "12"]) == 2
    assert "--sector: only for an annotated bag" in capsys.readouterr().err


def test_cli_missing_truth_folder_is_exit_2_with_a_clear_message(world, tmp_path, capsys):
    run, sim = world
    assert main(["eval", "all", str(run), str(tmp_path / "nosim")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("objectmap: error:") and "nosim: no such truth folder" in err
    (sim / "truth.npz").unlink()
    assert main(["eval", "labels", str(run), str(sim)]) == 2
    assert "truth.npz: no such file" in capsys.readouterr().err
    (run / "labels.npz").unlink()
    write_truth(sim, _truth())
    assert main(["eval", "all", str(run), str(sim)]) == 2
    assert "labels.npz: no such file" in capsys.readouterr().err


def test_labels_of_another_log_are_refused(world):
    from objectmap.eval.labels import evaluate_labels
    from objectmap.eval.runfiles import RunFileError

    run, _ = world
    truth = _truth()
    shifted = Truth(truth.stamps + 50.0, truth.sensor_poses, truth.beam_entity, truth.entity_poses,
                    truth.entity_moving, truth.entities)
    with pytest.raises(RunFileError, match="no scan stamp lies within"):
        evaluate_labels(run, shifted)
    wide = Truth(truth.stamps, truth.sensor_poses, np.zeros((N, B + 1), np.int32), truth.entity_poses,
                 truth.entity_moving, truth.entities)
    with pytest.raises(RunFileError, match="has 12 beams, the truth has 13"):
        evaluate_labels(run, wide)


def test_truth_error_is_an_input_error():
    from objectmap.errors import InputError

    assert issubclass(TruthError, InputError)
