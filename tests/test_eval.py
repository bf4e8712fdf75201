"""Tests of the trajectory evaluation: Kümmerle relations, TUM I/O, ATE/RPE, synthetic odometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from objectmap.eval import (
    Relations,
    absolute_trajectory_error,
    align_se2,
    associate,
    compose_poses,
    evaluate_relations,
    perturb_odometry,
    perturb_scans,
    read_relations,
    read_tum,
    relation_errors,
    relative_pose_error,
    relative_poses,
    write_tum,
)
from objectmap.io.errors import FormatError, LineError
from objectmap.types import Pose

DATA = Path(__file__).parent / "data"


def _write_relations(path: Path, rows) -> Path:
    path.write_text("".join(f"{t1:.6f} {t2:.6f} {x} {y} 0 0 0 {yaw}\n" for t1, t2, x, y, yaw in rows))
    return path


def _random_walk(n: int, seed: int) -> np.ndarray:
    """A smooth random trajectory: forward steps of ~0.2 m with gentle turns."""
    rng = np.random.default_rng(seed)
    steps = np.column_stack((rng.uniform(0.1, 0.3, n - 1), rng.normal(0, 0.01, n - 1), rng.normal(0, 0.1, n - 1)))
    poses = np.zeros((n, 3))
    for k, u in enumerate(steps):
        poses[k + 1] = compose_poses(poses[k], u)
    return poses


def _self_relations(stamps, poses, pairs) -> Relations:
    i, j = np.array(pairs).T
    return Relations(stamps[i], stamps[j], relative_poses(poses[i], poses[j]))


# ----------------------------------------------------------------- relations
def test_relation_errors_hand_computed(tmp_path):
    stamps = np.array([10.0, 11.0, 12.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [1.0, 1.0, math.pi / 2]])
    # Estimated relations: 0→1 = (1, 0, 90°), 1→2 = (1, 0, 0), 0→2 = (1, 1, 90°).
    rel = _write_relations(
        tmp_path / "r.relations",
        [
            (10.0, 11.0, 1.1, 0.0, math.pi / 2),  # 0.1 m too short, heading right
            (11.0, 12.0, 1.0, 0.2, 0.1),  # 0.2 m sideways, 0.1 rad
            (10.0, 12.0, 1.0, 1.0, math.pi / 2 - 0.2),  # 0.2 rad
        ],
    )
    e = relation_errors(read_relations(rel), stamps, poses)
    t = np.array([0.1, 0.2, 0.0])
    r = np.degrees([0.0, 0.1, 0.2])
    np.testing.assert_allclose(e.trans_errors_m, t, atol=1e-9)
    np.testing.assert_allclose(e.rot_errors_deg, r, atol=1e-7)
    assert (e.count, e.unmatched) == (3, 0)
    assert e.trans_mean_m == pytest.approx(0.1)
    assert e.trans_std_m == pytest.approx(math.sqrt(0.02 / 3))
    assert e.trans_sq_mean_m2 == pytest.approx(0.05 / 3)
    assert e.trans_sq_std_m2 == pytest.approx(np.std(t**2))
    assert e.rot_mean_deg == pytest.approx(math.degrees(0.1))
    assert e.rot_sq_mean_deg2 == pytest.approx(np.mean(r**2))
    assert e.rot_sq_std_deg2 == pytest.approx(np.std(r**2))
    assert e.trans_max_m == pytest.approx(0.2) and e.rot_max_deg == pytest.approx(math.degrees(0.2))
    d = e.to_dict()
    assert d["count"] == 3 and d["trans_mean_m"] == pytest.approx(0.1)
    md = e.to_markdown()
    assert "translation² (m²)" in md and "rotation (deg)" in md and "3 of 3" in md


def test_identity_trajectory_gives_zero_error():
    poses = _random_walk(60, seed=1)
    stamps = 100.0 + 0.2 * np.arange(60)
    rel = _self_relations(stamps, poses, [(i, i + 1) for i in range(59)] + [(0, 59), (5, 40)])
    e = relation_errors(rel, stamps, poses)
    assert e.count == 61
    assert e.trans_mean_m < 1e-12 and e.rot_mean_deg < 1e-10


def test_global_offset_leaves_relations_unchanged():
    poses = _random_walk(50, seed=2)
    stamps = 0.1 * np.arange(50)
    rel = _self_relations(stamps, poses, [(i, i + 3) for i in range(47)] + [(0, 49)])
    moved = compose_poses(np.broadcast_to([12.0, -7.5, 2.4], poses.shape), poses)
    e = relation_errors(rel, stamps, moved)
    assert e.trans_max_m < 1e-9 and e.rot_max_deg < 1e-9


def test_rotation_error_wraps_at_pi():
    stamps = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi - 0.01]])
    rel = Relations(np.array([0.0]), np.array([1.0]), np.array([[0.0, 0.0, -math.pi + 0.01]]))
    e = relation_errors(rel, stamps, poses)
    assert e.rot_errors_deg[0] == pytest.approx(math.degrees(0.02), abs=1e-9)


def test_unmatched_relations_are_counted_not_dropped():
    stamps = np.array([0.0, 1.0, 2.0, 3.0])
    poses = np.column_stack((np.arange(4.0), np.zeros(4), np.zeros(4)))
    rel = Relations(
        np.array([0.0, 1.0, 2.005, 0.0]),
        np.array([1.0, 2.0, 3.0, 7.0]),
        np.array([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [7.0, 0, 0]]),
    )
    e = relation_errors(rel, stamps, poses)  # 5 ms off and a stamp past the end
    assert (e.count, e.unmatched, e.total) == (2, 2, 4)
    np.testing.assert_array_equal(e.used, [0, 1])
    assert "2 unmatched" in e.to_markdown()
    assert relation_errors(rel, stamps, poses, tolerance_s=0.01).count == 3
    with pytest.raises(ValueError, match="none of the 1 relations"):
        relation_errors(Relations([50.0], [51.0], [[1.0, 0, 0]]), stamps, poses)


def test_relation_stamps_match_unsorted_trajectory():
    poses = _random_walk(20, seed=3)
    stamps = np.arange(20.0)
    rel = _self_relations(stamps, poses, [(2, 9), (15, 4)])
    perm = np.random.default_rng(0).permutation(20)
    e = relation_errors(rel, stamps[perm] + 2e-4, poses[perm])
    assert e.count == 2 and e.trans_max_m < 1e-12


@pytest.mark.parametrize(
    "line, message",
    [
        ("1.0 2.0 0.1 0.2 0 0 0", "expected 8 fields"),
        ("1.0 2.0 0.1 abc 0 0 0 0.3", "y 'abc' is not a number"),
        ("1.0 2.0 0.1 0.2 0 0 0 nan", "yaw is 'nan'"),
    ],
)
def test_malformed_relations_line_names_file_and_line(tmp_path, line, message):
    f = tmp_path / "bad.relations"
    f.write_text("# comment\n1.0 2.0 0.1 0.2 0 0 0 0.3\n" + line + "\n")
    with pytest.raises(LineError, match=rf"bad\.relations:3: {message}"):
        read_relations(f)


def test_missing_or_empty_relations_file(tmp_path):
    with pytest.raises(FormatError, match="cannot read relations"):
        read_relations(tmp_path / "absent.relations")
    (tmp_path / "empty.relations").write_text("# nothing\n\n")
    with pytest.raises(FormatError, match="holds no data lines"):
        read_relations(tmp_path / "empty.relations")


def test_evaluate_relations_from_files(tmp_path):
    poses = _random_walk(30, seed=4)
    stamps = 1134864629.895182 + 0.2 * np.arange(30)  # absolute Unix stamps survive the 6-decimal file
    write_tum(tmp_path / "t.tum", stamps, poses)
    rel = _self_relations(stamps, poses, [(i, i + 1) for i in range(29)])
    _write_relations(tmp_path / "r.relations", np.column_stack((rel.t1, rel.t2, rel.deltas)))
    e = evaluate_relations(tmp_path / "r.relations", tmp_path / "t.tum")
    assert e.count == 29 and e.unmatched == 0
    assert e.trans_max_m < 1e-5 and e.rot_max_deg < 1e-5


# ----------------------------------------------------------------------- TUM
def test_tum_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    stamps = 1134864629.0 + np.sort(rng.uniform(0, 400, 50))
    poses = np.column_stack((rng.uniform(-50, 50, 50), rng.uniform(-50, 50, 50), rng.uniform(-math.pi, math.pi, 50)))
    path = tmp_path / "traj.tum"
    write_tum(path, stamps, poses)
    assert [p.name for p in tmp_path.iterdir()] == ["traj.tum"]  # no temporary file left behind
    first = path.read_text().splitlines()[0].split()
    assert len(first[0].split(".")[1]) >= 6
    assert float(first[6]) == pytest.approx(math.sin(poses[0, 2] / 2), abs=1e-9)
    assert float(first[7]) == pytest.approx(math.cos(poses[0, 2] / 2), abs=1e-9)
    s, p = read_tum(path)
    np.testing.assert_allclose(s, stamps, atol=1e-6, rtol=0)
    np.testing.assert_allclose(p[:, :2], poses[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (p[:, 2] - poses[:, 2]))), 0, atol=1e-8)


def test_tum_reads_yaw_of_a_general_quaternion(tmp_path):
    # Yaw 30° composed with a small roll: the yaw must still come out as 30°.
    yaw, roll = math.radians(30), math.radians(5)
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    qw, qx, qy, qz = cy * cr, cy * sr, sy * sr, sy * cr  # q_yaw ⊗ q_roll, then scaled
    (tmp_path / "q.tum").write_text(f"1.5 1 2 3 {2 * qx} {2 * qy} {2 * qz} {2 * qw}\n")
    _, p = read_tum(tmp_path / "q.tum")
    assert p[0, 2] == pytest.approx(yaw, abs=1e-9)


@pytest.mark.parametrize(
    "line, message",
    [("1.0 0 0 0 0 0 0", "expected 8 fields"), ("1.0 0 0 0 0 0 x 1", "'x' is not a number"),
     ("1.0 0 0 0 0 0 0 0", "zero norm"), ("1.0 inf 0 0 0 0 0 1", "tx is .inf., not a finite number")],
)
def test_malformed_tum_line_names_file_and_line(tmp_path, line, message):
    f = tmp_path / "bad.tum"
    f.write_text("0.5 0 0 0 0 0 0 1\n\n" + line + "\n")
    with pytest.raises(LineError, match=rf"bad\.tum:3: .*{message}"):
        read_tum(f)


def test_write_tum_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        write_tum(tmp_path / "x.tum", np.zeros(3), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="2 stamps but there are 3 poses"):
        write_tum(tmp_path / "x.tum", np.zeros(2), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-finite pose at row 1"):
        write_tum(tmp_path / "x.tum", np.zeros(2), np.array([[0, 0, 0], [np.nan, 0, 0]]))
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------- ATE/RPE
def test_associate_is_one_to_one_within_tolerance():
    a = np.array([0.0, 1.0, 1.0004, 2.0, 5.0])
    b = np.array([2.0003, 1.0001, 0.0])
    ia, ib = associate(a, b, tolerance_s=1e-3)
    np.testing.assert_array_equal(ia, [0, 1, 3])
    np.testing.assert_array_equal(ib, [2, 1, 0])


def test_align_se2_recovers_a_rigid_transform():
    rng = np.random.default_rng(6)
    pts = rng.uniform(-10, 10, (40, 2))
    T_true = np.array([3.0, -1.0, 2.5])
    moved = compose_poses(np.broadcast_to(T_true, (40, 3)), np.column_stack((pts, np.zeros(40))))[:, :2]
    T = align_se2(pts, moved)
    np.testing.assert_allclose(T.as_array(), T_true, atol=1e-10)


def test_ate_zero_after_alignment_of_rigid_copy():
    poses = _random_walk(80, seed=7)
    stamps = np.arange(80.0)
    est = compose_poses(np.broadcast_to([5.0, 2.0, -1.2], poses.shape), poses)
    ate = absolute_trajectory_error(stamps, poses, stamps, est)
    assert ate.rmse_m < 1e-9 and ate.max_m < 1e-9 and ate.rot_rmse_deg < 1e-7
    assert ate.count == 80 and ate.unmatched == 0
    raw = absolute_trajectory_error(stamps, poses, stamps, est, align=False)
    assert raw.rmse_m > 1.0 and not raw.aligned


def test_ate_of_known_perturbation():
    # Reference on a circle of radius 2; estimate on radius 2.1, then moved
    # rigidly. By symmetry the best alignment undoes the rigid move exactly,
    # leaving every point 0.1 m off.
    ang = np.linspace(0, 2 * math.pi, 36, endpoint=False)
    ref = np.column_stack((2.0 * np.cos(ang), 2.0 * np.sin(ang), ang + math.pi / 2))
    est = np.column_stack((2.1 * np.cos(ang), 2.1 * np.sin(ang), ang + math.pi / 2))
    est = compose_poses(np.broadcast_to([-4.0, 1.0, 0.7], est.shape), est)
    stamps = np.arange(36.0)
    ate = absolute_trajectory_error(stamps, ref, stamps + 1e-4, est)
    assert ate.rmse_m == pytest.approx(0.1, abs=1e-9)
    assert ate.mean_m == pytest.approx(0.1, abs=1e-9) and ate.median_m == pytest.approx(0.1, abs=1e-9)
    assert ate.max_m == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(ate.alignment.inverse().as_array(), [-4.0, 1.0, 0.7], atol=1e-9)
    # Without alignment a pure offset is measured as is.
    off = absolute_trajectory_error(stamps, ref, stamps, ref + [0.3, 0.4, 0.0], align=False)
    assert off.rmse_m == pytest.approx(0.5) and off.to_dict()["count"] == 36
    assert "RMSE" in off.to_markdown()


def test_rpe_frames_and_distance():
    n = 21
    ref = np.column_stack((np.arange(n, dtype=float), np.zeros(n), np.zeros(n)))
    est = ref * [1.1, 0, 0]  # odometer reads 10 % long
    stamps = np.arange(n, dtype=float)
    by_frame = relative_pose_error(stamps, ref, stamps, est, delta_frames=1)
    assert by_frame.count == 20 and by_frame.trans_rmse_m == pytest.approx(0.1)
    by_dist = relative_pose_error(stamps, ref, stamps, est, delta_m=2.0)
    assert by_dist.count == 19 and by_dist.unit == "m"
    np.testing.assert_allclose(by_dist.trans_errors_m, 0.2)
    assert by_dist.rot_max_deg == 0.0
    moved = compose_poses(np.broadcast_to([1.0, 2.0, 0.5], ref.shape), ref)
    assert relative_pose_error(stamps, ref, stamps, moved, delta_frames=3).trans_max_m < 1e-12
    with pytest.raises(ValueError, match="exactly one"):
        relative_pose_error(stamps, ref, stamps, est)
    with pytest.raises(ValueError, match="no pose pair"):
        relative_pose_error(stamps, ref, stamps, est, delta_m=100.0)


# ------------------------------------------------------------------- perturb
def _square_laps(laps: int, side_m: float = 10.0, step_m: float = 0.25) -> np.ndarray:
    per_side = int(side_m / step_m)
    u = np.tile([step_m, 0.0, 0.0], (per_side * 4 * laps, 1))
    u[per_side - 1 :: per_side, 2] = math.pi / 2  # turn at each corner
    poses = np.zeros((len(u) + 1, 3))
    for k, step in enumerate(u):
        poses[k + 1] = compose_poses(poses[k], step)
    return poses


def test_perturb_is_deterministic_for_a_seed():
    truth = _random_walk(200, seed=8)
    a = perturb_odometry(truth, seed=42)
    b = perturb_odometry(truth, seed=42)
    c = perturb_odometry(truth, seed=43)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(a[0], truth[0])


def test_perturb_without_noise_or_bias_is_the_truth():
    truth = _random_walk(100, seed=9)
    out = perturb_odometry(
        truth, seed=0, trans_sigma_per_m=0, rot_sigma_per_rad=0, rot_sigma_per_m_deg=0, scale_bias=0, yaw_bias_deg_per_m=0
    )
    np.testing.assert_allclose(out[:, :2], truth[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (out[:, 2] - truth[:, 2]))), 0, atol=1e-9)


def test_perturb_drift_grows_with_distance():
    truth = _square_laps(3)  # 120 m
    path = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))))
    errs = np.array([np.hypot(*(perturb_odometry(truth, seed=s)[:, :2] - truth[:, :2]).T) for s in range(20)]).mean(0)
    near, mid, far = (errs[np.searchsorted(path, d)] for d in (10.0, 40.0, 120.0))
    assert 0 < near < mid < far
    # Relative motions stay close to the truth step by step: odometry is locally good.
    odo = perturb_odometry(truth, seed=0)
    step_error = relative_poses(odo[:-1], odo[1:]) - relative_poses(truth[:-1], truth[1:])
    assert np.max(np.abs(step_error[:, :2])) < 0.1


def test_perturb_of_a_robot_at_rest_does_not_drift():
    truth = np.tile([1.0, 2.0, 0.3], (50, 1))
    np.testing.assert_allclose(perturb_odometry(truth, seed=1), truth, atol=1e-12)


def test_perturb_scans_perturbs_the_base_and_reports_the_sensor():
    """A corrected log's scans: odometry is the base pose drifted, the truth and
    the perturbed poses are sensor poses (through each scan's own offset)."""
    import dataclasses

    from objectmap.io import open_log

    with open_log(Path(__file__).parent / "data" / "intel-head.log") as reader:
        scans = [s for _, s in zip(range(30), reader)]
    offset = Pose(0.1, -0.05, 0.2)  # a laser off the base, so base and sensor differ
    scans = [dataclasses.replace(s, sensor_offset=offset) for s in scans]
    zero = dict(trans_sigma_per_m=0, rot_sigma_per_rad=0, rot_sigma_per_m_deg=0, scale_bias=0, yaw_bias_deg_per_m=0)
    out, truth, sensor = perturb_scans(scans, seed=3, **zero)
    np.testing.assert_allclose(truth, [s.logged_pose.as_array() for s in scans])
    np.testing.assert_allclose(sensor[:, :2], truth[:, :2], atol=1e-9)
    base = [s.logged_pose.compose(offset.inverse()).as_array() for s in scans]
    np.testing.assert_allclose([s.odometry.as_array()[:2] for s in out], np.array(base)[:, :2], atol=1e-9)
    drifted, truth2, sensor2 = perturb_scans(scans, seed=3)
    np.testing.assert_array_equal(truth2, truth)
    assert np.max(np.hypot(*(sensor2 - truth)[:, :2].T)) > 1e-3
    np.testing.assert_allclose([s.odometry.compose(offset).as_array()[:2] for s in drifted], sensor2[:, :2])
    with pytest.raises(ValueError, match="state their pose"):
        perturb_scans([dataclasses.replace(scans[0], logged_pose=None)], seed=0)


def test_perturb_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        perturb_odometry(np.zeros((4, 2)), seed=0)
    with pytest.raises(ValueError, match="trans_sigma_per_m"):
        perturb_odometry(np.zeros((4, 3)), seed=0, trans_sigma_per_m=-1)
    with pytest.raises(ValueError, match="empty"):
        perturb_odometry(np.zeros((0, 3)), seed=0)


# ------------------------------------------------------- real data (vendored)
def _flaser_odometry(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Minimal CARMEN parse: ``FLASER n r1..rn x y θ odom_x odom_y odom_θ ipc_stamp host logger_stamp``;
    returns the ipc stamps (which the relations use) and the raw odometry poses."""
    import gzip

    stamps, poses = [], []
    with gzip.open(path, "rt") as fh:
        for line in fh:
            fields = line.split()
            if not fields or fields[0] != "FLASER":
                continue
            rest = fields[2 + int(fields[1]) :]
            poses.append([float(v) for v in rest[3:6]])
            stamps.append(float(rest[6]))
    return np.array(stamps), np.array(poses)


@pytest.mark.skipif(
    not (DATA / "mit-csail-head.relations").exists() or not (DATA / "mit-csail-head.clf.gz").exists(),
    reason="vendored MIT CSAIL excerpt not present",
)
def test_raw_odometry_on_mit_csail_excerpt_has_finite_nonzero_error():
    stamps, poses = _flaser_odometry(DATA / "mit-csail-head.clf.gz")
    e = relation_errors(read_relations(DATA / "mit-csail-head.relations"), stamps, poses)
    # Every relation of the excerpt falls inside its 300 scans (matched to < 0.1 ms).
    assert e.count == 154 and e.unmatched == 0
    assert math.isfinite(e.trans_mean_m) and math.isfinite(e.rot_mean_deg)
    assert 0.01 < e.trans_mean_m < 1.0 and 0.5 < e.rot_mean_deg < 20.0  # measured: 0.053 m, 4.30°
    # Cross-check against the scalar Pose algebra of objectmap.types, relation by relation.
    rel = read_relations(DATA / "mit-csail-head.relations")
    for k in range(0, len(rel), 10):
        a, b = (Pose.from_array(poses[np.argmin(np.abs(stamps - t))]) for t in (rel.t1[k], rel.t2[k]))
        eps = Pose.from_array(rel.deltas[k]).between(a.between(b))
        assert e.trans_errors_m[k] == pytest.approx(eps.translation_norm(), abs=1e-9)
        assert e.rot_errors_deg[k] == pytest.approx(abs(math.degrees(eps.theta)), abs=1e-7)
