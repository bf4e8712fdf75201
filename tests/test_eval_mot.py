"""CLEAR MOT (objectmap.eval.mot) on hand-made frames, and on the annotated leg_tracker bag excerpt."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from objectmap.eval.bag import BagEvalError, evaluate_bag_mot
from objectmap.io.bagzip import BagZipError
from objectmap.eval.mot import MOTFrame, clear_mot
from objectmap.io.rosbag import read_messages
from objectmap.io.tum import write_tum
from objectmap.types import Pose

DATA = Path(__file__).parent / "data"
BAG = DATA / "general_tracking_moving_head.bag"
# This project's earlier protocol, which these hand-made runs (tracks on the nearest scan stamp) follow;
# the benchmark's protocol is tested in test_eval_bag_benchmark.py.
OLD = {"protocol": "objectmap", "people": "moving"}


def _walk(n: int, start, step) -> np.ndarray:
    return np.asarray(start, float) + np.arange(n)[:, None] * np.asarray(step, float)


def _frames(gt: dict[int, np.ndarray], hyp: dict[int, np.ndarray]) -> list[tuple]:
    """Frames from per-id position arrays (NaN rows: absent at that frame)."""
    n = len(next(iter(gt.values())))
    out = []
    for k in range(n):
        g = [(i, p[k]) for i, p in gt.items() if np.isfinite(p[k]).all()]
        h = [(i, p[k]) for i, p in hyp.items() if np.isfinite(p[k]).all()]
        out.append(([i for i, _ in g], [p for _, p in g], [i for i, _ in h], [p for _, p in h]))
    return out


# ------------------------------------------------------------------ metric
def test_perfect_tracker_scores_mota_one_motp_zero():
    a, b = _walk(10, (0, 0), (0.2, 0)), _walk(10, (3, 1), (0, -0.2))
    r = clear_mot(_frames({1: a, 2: b}, {10: a.copy(), 11: b.copy()}))
    assert (r.mota, r.motp_m) == (1.0, 0.0)
    assert (r.annotations, r.matches, r.misses, r.false_positives, r.id_switches, r.frames) == (20, 20, 0, 0, 0, 10)


def test_empty_tracker_scores_zero_all_misses():
    a = _walk(8, (0, 0), (0.3, 0.1))
    r = clear_mot(_frames({1: a}, {}))
    assert r.mota == 0.0 and r.misses == 8 and r.matches == 0 and math.isnan(r.motp_m)


def test_one_id_switch_is_counted_once():
    a = _walk(10, (0, 0), (0.2, 0))
    h5, h6 = a.copy(), a.copy()
    h5[5:] = np.nan  # hypothesis 5 loses the person at frame 5, hypothesis 6 takes over
    h6[:5] = np.nan
    r = clear_mot(_frames({1: a}, {5: h5, 6: h6}))
    assert r.id_switches == 1 and r.matches == 10 and r.false_positives == 0
    assert r.mota == pytest.approx(1 - 1 / 10)


def test_switch_is_judged_against_the_last_match_even_after_a_gap():
    a = _walk(9, (0, 0), (0.2, 0))
    h5 = a.copy()
    h5[3:6] = np.nan  # the person goes untracked for three frames ...
    back_same = clear_mot(_frames({1: a}, {5: h5}))
    assert (back_same.misses, back_same.id_switches) == (3, 0)  # ... and the same id comes back: no switch
    h6 = a.copy()
    h6[:6] = np.nan
    h5[6:] = np.nan
    back_other = clear_mot(_frames({1: a}, {5: h5, 6: h6}))
    assert (back_other.misses, back_other.id_switches) == (3, 1)


def test_false_positive_counted():
    a = _walk(6, (0, 0), (0.2, 0))
    ghost = np.full((6, 2), np.nan)
    ghost[2:5] = (10.0, 10.0)
    r = clear_mot(_frames({1: a}, {1: a.copy(), 2: ghost}))
    assert r.false_positives == 3 and r.misses == 0 and r.hypotheses == 9
    assert r.mota == pytest.approx(1 - 3 / 6)


def test_gate_is_075_m():
    inside = clear_mot([([1], [(0, 0)], [7], [(0.74, 0)])])
    outside = clear_mot([([1], [(0, 0)], [7], [(0.76, 0)])])
    assert (inside.matches, inside.motp_m) == (1, pytest.approx(0.74))
    assert (outside.matches, outside.misses, outside.false_positives, outside.mota) == (0, 1, 1, -1.0)
    wide = clear_mot([([1], [(0, 0)], [7], [(0.76, 0)])], gate_m=1.0)
    assert wide.matches == 1


def test_continuity_beats_a_closer_newcomer():
    frames = [
        ([1], [(0, 0)], [3], [(0.5, 0)]),  # hypothesis 3 takes the person
        ([1], [(0, 0)], [3, 4], [(0.5, 0), (0.05, 0)]),  # 4 is closer, but 3 is still within the gate
        ([1], [(0, 0)], [4], [(0.05, 0)]),  # 3 gone: now 4, a switch
    ]
    r = clear_mot(frames)
    assert (r.matches, r.false_positives, r.id_switches) == (3, 1, 1)
    assert r.distances_m.tolist() == pytest.approx([0.5, 0.5, 0.05])
    # Without history (each frame alone) the Hungarian step picks the closer one.
    assert clear_mot(frames[1:2]).distances_m.tolist() == pytest.approx([0.05])


def test_hungarian_maximises_matches_before_distance():
    # Greedy nearest-first would pair (1, A) at 0.45 m and leave 2 with B at 1.7 m.
    r = clear_mot([([1, 2], [(0, 0), (1, 0)], [10, 11], [(0.45, 0), (-0.7, 0)])])
    assert (r.matches, r.misses, r.false_positives) == (2, 0, 0)
    assert r.motp_m == pytest.approx((0.7 + 0.55) / 2)


def test_frames_without_annotation_are_skipped_and_bad_frames_rejected():
    r = clear_mot([([], [], [1], [(0, 0)]), ([1], [(0, 0)], [1], [(0, 0)])])
    assert (r.frames, r.skipped_frames, r.false_positives, r.mota) == (1, 1, 0, 1.0)
    assert math.isnan(clear_mot([]).mota)
    with pytest.raises(ValueError, match="not unique"):
        MOTFrame([1, 1], [(0, 0), (1, 1)], [], [])
    with pytest.raises(ValueError, match="2 ids but 1 positions"):
        MOTFrame([1, 2], [(0, 0)], [], [])


def test_result_tables_and_metrics():
    r = clear_mot([([1], [(0, 0)], [2], [(0.3, 0.4)])])
    assert r.metrics()["tracking.motp_m"] == pytest.approx(0.5)
    assert "| MOTA | 100.0 % |" in r.to_markdown()
    assert json.dumps(r.to_dict())


# --------------------------------------------------------------------- bag
def _bag_truth():
    ann = [(s, m.id, m.pose.position.x, m.pose.position.y) for s, m in read_messages(BAG, "/ground_truth_people_tracks")]
    scans = np.array([s for s, _ in read_messages(BAG, "/scan")])
    return ann, scans


def _hand_run(folder: Path, drop_scan: int | None = None, online_offset: Pose | None = None) -> Path:
    """A run folder whose moving tracks sit exactly on the annotated people.

    Sensor poses drive a curve in the map frame; each track is the annotation
    mapped into the map with the pose recorded in tracks.jsonl, which is the
    trajectory.tum pose composed with ``online_offset``."""
    ann, scans = _bag_truth()
    online_offset = online_offset or Pose()
    folder.mkdir()
    k = np.arange(len(scans))
    poses = np.column_stack((0.1 * k, 0.02 * k**1.5, 0.03 * k))
    keep = k != drop_scan
    write_tum(folder / "trajectory.tum", scans[keep], poses[keep])
    lines = []
    for i in np.flatnonzero(keep):
        online = Pose.from_array(poses[i]).compose(online_offset)
        mine = [(pid, x, y) for s, pid, x, y in ann if abs(s - scans[i]) < 0.03]
        tracks = []
        for pid, x, y in mine:
            mx, my = online.transform(np.array([[x, y]]))[0]
            tracks.append({"id": int(pid) + 1, "x": mx, "y": my, "radius": 0.2, "moving": True,
                           "state": "moving", "category": None})
        lines.append(json.dumps({"stamp": float(scans[i]), "pose": list(online.as_array()), "tracks": tracks}))
    (folder / "tracks.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def test_bag_mot_perfect_hand_made_run(tmp_path):
    run = _hand_run(tmp_path / "run")
    r = evaluate_bag_mot(run, BAG, **OLD)
    assert r.annotations == 62 and r.frames == 49
    assert (r.mota, r.id_switches, r.false_positives) == (1.0, 0, 0)
    assert r.motp_m < 1e-6
    assert r.extra["annotations between scans (left out)"] == 0


def test_bag_mot_pose_source(tmp_path):
    # tracks.jsonl recorded poses 0.5 m off the final trajectory: only the
    # online pose undoes the track positions exactly.
    run = _hand_run(tmp_path / "run", online_offset=Pose(0.5, 0.0, 0.0))
    assert evaluate_bag_mot(run, BAG, **OLD, pose_source="online").motp_m < 1e-6
    assert evaluate_bag_mot(run, BAG, **OLD, pose_source="trajectory").motp_m == pytest.approx(0.5, abs=1e-6)


def test_bag_mot_scan_missing_from_run_counts_as_misses(tmp_path):
    ann, scans = _bag_truth()
    i = int(np.argmin(np.abs(scans - ann[0][0])))
    run = _hand_run(tmp_path / "run", drop_scan=i)
    r = evaluate_bag_mot(run, BAG, **OLD)
    lost = sum(abs(s - scans[i]) < 0.03 for s, *_ in ann)
    assert lost >= 1 and r.misses == lost and r.matches == 62 - lost
    assert r.extra["annotated scans missing from the run"] == 1


def test_bag_zip_is_extracted_and_unsafe_members_refused(tmp_path):
    run = _hand_run(tmp_path / "run")
    good = tmp_path / "b.bag.zip"
    with zipfile.ZipFile(good, "w") as zf:
        zf.write(BAG, "folder/general_tracking_moving_head.bag")
    assert evaluate_bag_mot(run, good, **OLD).mota == 1.0
    evil = tmp_path / "evil.bag.zip"
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("../../evil.bag", b"x")
    with pytest.raises(BagZipError, match="unsafe member"):
        evaluate_bag_mot(run, evil, **OLD)
    empty = tmp_path / "none.zip"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", b"x")
    with pytest.raises(BagZipError, match="exactly one .bag"):
        evaluate_bag_mot(run, empty, **OLD)
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(BagZipError, match="not a readable zip"):
        evaluate_bag_mot(run, tmp_path / "junk.zip", **OLD)


def test_bag_mot_on_a_real_run_of_the_excerpt(tmp_path, capsys):
    """The pipeline on the excerpt, then `objectmap eval mot --bag`: every
    annotation is accounted for as a match or a miss."""
    from objectmap.cli import main

    out = tmp_path / "run"
    assert main(["run", str(BAG), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", "mot", str(out), "--bag", str(BAG), "--protocol", "objectmap",
                 "--csv", str(tmp_path / "m.csv")]) == 0
    text = capsys.readouterr().out
    assert "| annotations | 62 |" in text and "does NOT match the paper's numbers" in text
    rows = dict(line.split(",") for line in (tmp_path / "m.csv").read_text().splitlines()[1:])
    assert float(rows["tracking.matches"]) + float(rows["tracking.misses"]) == 62
    assert float(rows["tracking.frames"]) == 49
    n_scans = sum(1 for _ in read_messages(BAG, "/scan"))
    assert main(["eval", "mot", str(out), "--bag", str(BAG), "--sector", "-80", "12",
                 "--json", str(tmp_path / "m.json")]) == 0
    text = capsys.readouterr().out
    assert "protocol of the published numbers" in text and "sector -80…12°" in text
    details = json.loads((tmp_path / "m.json").read_text())
    assert details["tracking"]["frames"] == n_scans and details["tracking"]["protocol"] == "benchmark"
    assert details["tracking"]["matches"] + details["tracking"]["misses"] == details["tracking"]["annotations"]
    # Scored only at the scans that saw each track: a subset of the hypotheses, the same annotations.
    assert main(["eval", "mot", str(out), "--bag", str(BAG), "--sector", "-80", "12", "--seen-only",
                 "--json", str(tmp_path / "seen.json")]) == 0
    assert "people = mover seen in the scan" in capsys.readouterr().out
    seen = json.loads((tmp_path / "seen.json").read_text())["tracking"]
    assert seen["seen_only"] is True and details["tracking"]["seen_only"] is False
    assert seen["annotations"] == details["tracking"]["annotations"]
    assert seen["hypotheses"] <= details["tracking"]["hypotheses"]


def test_bag_mot_errors(tmp_path, capsys):
    from objectmap.cli import main

    assert main(["eval", "mot", str(tmp_path / "nope"), "--bag", str(BAG)]) == 2
    assert "no such run folder" in capsys.readouterr().err
    run = _hand_run(tmp_path / "run")
    assert main(["eval", "mot", str(run), "--bag", str(tmp_path / "missing.bag")]) == 2
    assert "missing.bag: no such file" in capsys.readouterr().err
    (run / "tracks.jsonl").write_text('{"stamp": 1, "pose": [0, 0], "tracks": []}\n')
    assert main(["eval", "mot", str(run), "--bag", str(BAG)]) == 2
    assert "tracks.jsonl:1" in capsys.readouterr().err


# -------------------------------------------------------------- don't-care
@pytest.mark.parametrize("rules", ["benchmark", "objectmap"])
def test_a_hypothesis_on_a_dont_care_person_is_neither_a_match_nor_a_false_positive(rules):
    # Person 1 is scored; someone stands at (3, 0) unscored (dc_xy). Hypothesis 6 sits on the stander
    # (0.2 m), 7 just outside the gate of it (0.76 m), 8 far from everyone.
    f = MOTFrame([1], [(0.0, 0.0)], [5, 6, 7, 8], [(0.1, 0.0), (3.0, 0.2), (3.76, 0.0), (8.0, 8.0)],
                 stamp=1.0, dc_xy=[(3.0, 0.0)])
    r = clear_mot([f], rules=rules)
    assert (r.matches, r.misses, r.false_positives, r.dont_care) == (1, 0, 2, 1)
    assert r.hypotheses == 4 and r.mota == pytest.approx(1 - 2 / 1)
    # Without the don't-care position the stander's hypothesis is one more false positive.
    plain = clear_mot([MOTFrame(f.gt_ids, f.gt_xy, f.hyp_ids, f.hyp_xy, 1.0)], rules=rules)
    assert (plain.false_positives, plain.dont_care) == (3, 0)
    assert r.to_dict()["hypotheses_on_dont_care"] == 1
    assert "| hypotheses on don't-care people | 1 |" in r.to_markdown()


@pytest.mark.parametrize("rules", ["benchmark", "objectmap"])
def test_a_dont_care_person_never_takes_a_hypothesis_a_scored_person_can_match(rules):
    # One hypothesis between a scored person (0.2 m) and a stander (0.1 m): it is the scored
    # person's match, and counts only once. Two hypotheses on one stander are both don't-care.
    frames = [MOTFrame([1], [(0.0, 0.0)], [5], [(0.2, 0.0)], 0.0, dc_xy=[(0.3, 0.0)]),
              MOTFrame([1], [(0.0, 0.0)], [5, 6, 7], [(0.2, 0.0), (4.0, 0.1), (4.1, -0.1)], 0.1, dc_xy=[(4.0, 0.0)])]
    r = clear_mot(frames, rules=rules)
    assert (r.matches, r.false_positives, r.dont_care) == (2, 0, 2)
    assert r.distances_m.tolist() == pytest.approx([0.2, 0.2])


def test_a_frame_with_only_dont_care_people_counts_under_the_benchmark_rules_only():
    # The benchmark scores every frame: there a hypothesis on a stander is don't-care, one elsewhere a
    # false positive. The earlier rules skip a frame without scored annotation altogether.
    frames = [MOTFrame([], [], [5, 6], [(1.0, 1.1), (5.0, 5.0)], 0.0, dc_xy=[(1.0, 1.0)])]
    bench = clear_mot(frames, rules="benchmark")
    assert (bench.frames, bench.false_positives, bench.dont_care, bench.hypotheses) == (1, 1, 1, 2)
    ours = clear_mot(frames, rules="objectmap")
    assert (ours.frames, ours.skipped_frames, ours.false_positives, ours.dont_care) == (0, 1, 0, 0)


def test_dont_care_positions_must_be_finite():
    with pytest.raises(ValueError, match="don't-care position is not finite"):
        MOTFrame([1], [(0.0, 0.0)], [], [], 2.0, dc_xy=[(np.nan, 0.0)])
    assert MOTFrame([1], [(0.0, 0.0)], [], []).dc_xy.shape == (0, 2)  # none by default


# -------------------------------------------------------------- first sight
def _sight_frames() -> list[MOTFrame]:
    """Person 1 annotated from frame 0, first matched at frame 2; person 2 from frame 1, matched at once;
    person 3 annotated in frames 1-3, never matched. Frames 0.1 s apart."""
    far = (50.0, 50.0)
    rows = [
        ([1], [(0, 0)], [], []),
        ([1, 2, 3], [(0, 0), (2, 0), (-3, 0)], [20], [(2.1, 0)]),
        ([1, 2, 3], [(0, 0), (2, 0), (-3, 0)], [10, 20, 30], [(0.1, 0), (2.1, 0), far]),
        ([1, 3], [(0, 0), (-3, 0)], [10], [(0.1, 0)]),
    ]
    return [MOTFrame(*row, stamp=100.0 + 0.1 * k) for k, row in enumerate(rows)]


@pytest.mark.parametrize("rules", ["benchmark", "objectmap"])
def test_first_sight_delay_per_person_in_frames_and_seconds(rules):
    fs = clear_mot(_sight_frames(), rules=rules).first_sight
    assert (fs.people, fs.never) == (3, 1)
    assert sorted(fs.delays_frames) == [0, 2]
    assert sorted(fs.delays_s) == pytest.approx([0.0, 0.2])
    # Nearest rank over 3 people, the never-found one last: [0, 2, never].
    assert fs.quantile(0.5) == 2.0 and fs.quantile(0.5, seconds=True) == pytest.approx(0.2)
    assert fs.quantile(0.3) == 0.0
    assert fs.quantile(0.9) is None  # falls on the person never found


def test_first_sight_quantiles_rank_never_found_people_last():
    from objectmap.eval.mot import FirstSight

    half = FirstSight(people=4, never=2, delays_frames=(3, 1), delays_s=(0.3, 0.1))
    assert half.quantile(0.5) == 3.0  # nearest rank 2 of [1, 3, never, never]
    assert half.quantile(0.75) is None
    most = FirstSight(people=3, never=2, delays_frames=(1,), delays_s=(0.1,))
    assert most.quantile(0.5) is None and most.quantile(0.1) == 1.0
    assert FirstSight(0, 0, (), ()).quantile(0.5) is None
    assert FirstSight(0, 0, (), ()).to_dict() == {"people": 0, "never_found": 0, "median_frames": None,
                                                   "p90_frames": None, "median_s": None, "p90_s": None}


def test_first_sight_without_stamps_is_strict_json():
    # Tuples carry no stamp (NaN): the delay in seconds is unknown, never NaN or inf in the JSON.
    a = _walk(4, (0, 0), (0.2, 0))
    h = a.copy()
    h[:2] = np.nan  # found at its third frame
    r = clear_mot(_frames({1: a, 2: a + (0, 5)}, {7: h}))
    fs = r.first_sight
    assert (fs.people, fs.never, fs.delays_frames) == (2, 1, (2,))
    assert fs.quantile(0.5) == 2.0 and fs.quantile(0.5, seconds=True) is None
    d = r.to_dict()
    assert d["first_sight"] == {"people": 2, "never_found": 1, "median_frames": 2.0, "p90_frames": None,
                                "median_s": None, "p90_s": None}
    assert json.loads(json.dumps(d, allow_nan=False)) == json.loads(json.dumps(d))
    empty = clear_mot([])
    assert json.dumps(empty.to_dict(), allow_nan=False)  # MOTA and MOTP undefined: null, not NaN
    assert "first sight → first match, median / p90 | 2 frames / never" in r.to_markdown()
