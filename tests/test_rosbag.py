"""Tests of the ROS bag reader, on the vendored excerpts of the leg_tracker bags
(tests/data, see README there) and on small synthetic bags written here with
rosbags' own writer."""

from __future__ import annotations

import itertools
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from objectmap.io.errors import FormatError, LineError
from objectmap.io.rosbag import (
    BagFormatError,
    BagMessageError,
    BagReader,
    normalize_frame,
    quaternion_yaw,
    read_messages,
)
from objectmap.types import Pose, wrap_angle

DATA = Path(__file__).parent / "data"
STATIONARY = DATA / "leg_tracker_stationary_head.bag"
MOVING_ROS1 = DATA / "general_tracking_moving_head.bag"
MOVING_SQLITE = DATA / "general_tracking_moving_head_ros2"
MOVING_MCAP = DATA / "general_tracking_moving_head_mcap"
MOVING = [MOVING_ROS1, MOVING_SQLITE, MOVING_MCAP]

TS = get_typestore(Stores.ROS1_NOETIC)
# Noetic's store lacks tf2_msgs; its definition is one line.
TS.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
T = TS.types


# ------------------------------------------------------------ synthetic bags


def _time(t: float):
    sec = math.floor(t)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))


def _header(t: float, frame: str):
    return T["std_msgs/msg/Header"](seq=0, stamp=_time(t), frame_id=frame)


def _quat(yaw: float, roll: float = 0.0):
    # q = q_z(yaw) * q_x(roll)
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return T["geometry_msgs/msg/Quaternion"](x=cy * sr, y=sy * sr, z=sy * cr, w=cy * cr)


def laser(
    t: float,
    ranges,
    frame: str = "laser",
    angle_min: float = -1.0,
    inc: float = 0.01,
    range_max: float = 10.0,
    range_min: float = 0.0,
):
    ranges = np.asarray(ranges, dtype=np.float32)
    return T["sensor_msgs/msg/LaserScan"](
        header=_header(t, frame),
        angle_min=angle_min,
        angle_max=angle_min + inc * (len(ranges) - 1),
        angle_increment=inc,
        time_increment=0.0,
        scan_time=0.1,
        range_min=range_min,
        range_max=range_max,
        ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32),
    )


def odometry(t: float, x: float, y: float, yaw: float, frame: str = "odom", child: str = "base_link"):
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=_quat(yaw))
    vec = T["geometry_msgs/msg/Vector3"]
    return T["nav_msgs/msg/Odometry"](
        header=_header(t, frame),
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36),
        ),
    )


def transform(t: float, parent: str, child: str, x: float, y: float, yaw: float, roll: float = 0.0, z: float = 0.0):
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(t, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z), rotation=_quat(yaw, roll)
        ),
    )


def tf(*transforms):
    return T["tf2_msgs/msg/TFMessage"](transforms=list(transforms))


MSGTYPES = {
    "sensor_msgs__msg__LaserScan": "sensor_msgs/msg/LaserScan",
    "nav_msgs__msg__Odometry": "nav_msgs/msg/Odometry",
    "tf2_msgs__msg__TFMessage": "tf2_msgs/msg/TFMessage",
}


def write_bag(path: Path, messages, *, bz2_chunks_of: int | None = None) -> Path:
    """``messages``: (topic, receive time in s, message), in any order;
    optionally in bz2-compressed chunks of about that many bytes."""
    writer = Writer1(path)
    if bz2_chunks_of:
        writer.set_compression(Writer1.CompressionFormat.BZ2)
        writer.chunk_threshold = bz2_chunks_of
    with writer:
        conns = {}
        for topic, t, msg in sorted(messages, key=lambda m: m[1]):
            msgtype = MSGTYPES[type(msg).__name__]
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
            writer.write(conns[topic], round(t * 1e9), TS.serialize_ros1(msg, msgtype))
    return path


def circle_pose(t: float) -> tuple[float, float, float]:
    """A robot driving a circle of radius 2 m at 1 rad/s, heading tangent;
    its heading crosses ±π at t ≈ π/2."""
    return 2.0 * math.cos(t), 2.0 * math.sin(t), float(wrap_angle(t + math.pi / 2))


# ------------------------------------------------------------------ fixtures


def test_stationary_fixture_scans():
    with BagReader(STATIONARY) as reader:
        scans = list(reader)
        summary = reader.summary()
    assert len(scans) == 101
    assert {s.num_beams for s in scans} == {512}
    assert [s.index for s in scans] == list(range(101))
    stamps = np.array([s.stamp for s in scans])
    assert np.all(np.diff(stamps) > 0)
    assert stamps[0] == pytest.approx(1403201183.698857, abs=1e-6)
    assert math.degrees(scans[0].field_of_view) == pytest.approx(180.0, abs=0.01)
    assert scans[0].max_range == pytest.approx(5.6, abs=1e-6)
    assert all(s.odometry is None for s in scans)
    assert scans[0].sensor_offset == Pose()
    assert reader.odometry is None and reader.laser_frame == "laser"
    assert summary.scans == 101 and summary.beams == {512} and not summary.has_odometry
    assert summary.field_of_view_deg == pytest.approx(180.0, abs=0.01)
    assert summary.max_range_m == pytest.approx(5.6, abs=1e-6)
    assert summary.duration_s == pytest.approx(stamps[-1] - stamps[0])
    assert summary.messages == {"/scan (sensor_msgs/msg/LaserScan)": 101}
    assert summary.format == "rosbag1"


def test_zero_readings_are_invalid_not_returns():
    with BagReader(STATIONARY) as reader:
        for scan in reader:
            zero = scan.ranges == 0.0
            assert not scan.valid[zero].any() and not scan.no_return[zero].any()
            assert np.all(scan.ranges[scan.valid] > 0.05)
            assert np.all(scan.ranges[scan.no_return] >= scan.max_range - 1e-3)


@pytest.mark.parametrize("path", MOVING, ids=lambda p: p.name)
def test_moving_fixture_scans_and_offset(path):
    with BagReader(path) as reader:
        scans = list(reader)
        summary = reader.summary()
    assert len(scans) == 75
    assert {s.num_beams for s in scans} == {768}
    assert math.degrees(scans[0].field_of_view) == pytest.approx(270.0, abs=0.01)
    assert np.all(np.diff([s.stamp for s in scans]) > 0)
    assert all(s.odometry is not None for s in scans)
    assert reader.laser_frame == "left_laser"
    assert (reader.odometry.topic, reader.odometry.odom_frame, reader.odometry.base_frame) == (
        "/odom",
        "odom",
        "base_link",
    )
    # base_link -> left_laser as the bag's /tf states it (a pure yaw).
    expected = Pose(0.850326, 0.235214, 2.0 * math.atan2(0.35919389439271154, 0.9332629566370871))
    for scan in (scans[0], scans[-1]):
        assert scan.sensor_offset.as_array() == pytest.approx(expected.as_array(), abs=1e-9)
    assert summary.has_odometry and summary.scans == 75 and summary.max_range_m == pytest.approx(11.0)
    assert summary.messages["/odom (nav_msgs/msg/Odometry)"] == 104
    assert summary.messages["/ground_truth_people_tracks (leg_tracker/msg/Person)"] == 62


def test_ros1_ros2_and_mcap_give_the_same_scans():
    runs = []
    for path in MOVING:
        with BagReader(path) as reader:
            runs.append(list(reader))
    reference = runs[0]
    for other in runs[1:]:
        assert len(other) == len(reference)
        for a, b in zip(reference, other):
            assert a.stamp == b.stamp and a.index == b.index
            np.testing.assert_array_equal(a.ranges, b.ranges)
            np.testing.assert_array_equal(a.angles, b.angles)
            np.testing.assert_array_equal(a.valid, b.valid)
            assert a.odometry == b.odometry and a.sensor_offset == b.sensor_offset


def test_odometry_is_interpolated_between_neighbouring_messages():
    odom = [
        (
            t,
            m.pose.pose.position.x,
            m.pose.pose.position.y,
            2.0 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w),
        )
        for t, m in read_messages(MOVING_ROS1, "/odom")
    ]
    t_odom = np.array([o[0] for o in odom])
    with BagReader(MOVING_ROS1) as reader:
        scans = list(reader)
    moved = 0.0
    for scan in scans:
        i = int(np.searchsorted(t_odom, scan.stamp))
        assert 0 < i < len(odom), "the excerpt brackets every scan with odometry"
        (t0, x0, y0, a0), (t1, x1, y1, a1) = odom[i - 1], odom[i]
        f = (scan.stamp - t0) / (t1 - t0)
        assert 0.0 <= f <= 1.0
        p = scan.odometry
        assert p.x == pytest.approx(x0 + f * (x1 - x0), abs=1e-9)
        assert p.y == pytest.approx(y0 + f * (y1 - y0), abs=1e-9)
        assert float(wrap_angle(p.theta - (a0 + f * float(wrap_angle(a1 - a0))))) == pytest.approx(0.0, abs=1e-9)
        # It lies between its neighbours, not at either of them.
        assert min(x0, x1) - 1e-9 <= p.x <= max(x0, x1) + 1e-9
        assert min(y0, y1) - 1e-9 <= p.y <= max(y0, y1) + 1e-9
        moved = max(moved, math.hypot(x1 - x0, y1 - y0))
    assert moved > 0.05, "the robot moves in this excerpt"
    travelled = sum(a.odometry.between(b.odometry).translation_norm() for a, b in itertools.pairwise(scans))
    assert 5.0 < travelled < 15.0  # ~1 m/s for 10 s


def test_odometry_from_tf_matches_odometry_topic():
    with BagReader(MOVING_ROS1) as a, BagReader(MOVING_ROS1, odom_topic="/tf") as b:
        assert b.odometry.topic == "/tf" and (b.odometry.odom_frame, b.odometry.base_frame) == ("odom", "base_link")
        for sa, sb in zip(a, b):
            assert sa.stamp == sb.stamp
            assert sa.odometry.between(sb.odometry).translation_norm() < 0.005
            assert abs(sa.odometry.between(sb.odometry).theta) < 0.005


@pytest.mark.parametrize("path", MOVING, ids=lambda p: p.name)
def test_read_messages_ground_truth_people(path):
    people = list(read_messages(path, "/ground_truth_people_tracks"))
    assert len(people) == 62
    assert {m.id for _, m in people} == {1000, 1001, 1003, 1004, 1005}
    with BagReader(path) as reader:
        scan_stamps = np.array([s.stamp for s in reader])
    stamps = np.array([t for t, _ in people])
    assert np.all(np.diff(stamps) >= 0)
    # Header-less: the receive time, which sits on the annotated scan's stamp.
    assert np.abs(stamps[:, None] - scan_stamps[None, :]).min(axis=1).max() < 0.01
    xy = np.array([(m.pose.position.x, m.pose.position.y) for _, m in people])
    assert np.all(np.hypot(xy[:, 0], xy[:, 1]) < 11.0) and np.all(xy[:, 0] > 0.0)


def test_read_messages_header_stamp_and_missing_topic():
    odom = list(read_messages(MOVING_SQLITE, "/odom"))
    assert odom[0][0] == pytest.approx(1403024514.166741, abs=1e-6)  # the header stamp
    with pytest.raises(BagFormatError, match="/scan"):
        next(read_messages(MOVING_ROS1, "/map"))


def test_lone_mcap_and_db3_files(tmp_path):
    with BagReader(MOVING_ROS1) as reader:
        reference = [s.stamp for s in reader]
    for src in (next(MOVING_MCAP.glob("*.mcap")), next(MOVING_SQLITE.glob("*.db3"))):
        lone = shutil.copy(src, tmp_path / src.name)
        with BagReader(lone) as reader:
            assert [s.stamp for s in reader] == reference
            assert reader.format.startswith("rosbag2/")


def test_scans_stream_with_a_small_odometry_window():
    reader = BagReader(MOVING_ROS1)
    consumed = 0
    real_messages = reader._reader.messages

    def counting(*args, **kwargs):
        nonlocal consumed
        for item in real_messages(*args, **kwargs):
            consumed += 1
            yield item

    window: list[int] = []
    real_pose_at = reader._pose_at

    def spying(stamps, samples, t):
        window.append(len(samples))
        return real_pose_at(stamps, samples, t)

    reader._reader.messages = counting
    reader._pose_at = spying
    scans = iter(reader)
    assert next(scans).index == 0 and consumed < 20  # of 179 scan + odometry messages
    assert sum(1 for _ in scans) == 74
    assert max(window) <= 4  # odometry samples held, out of 104
    reader.close()


# -------------------------------------------------------------- topic choice


def test_topic_auto_choice_and_ambiguity(tmp_path):
    bag = write_bag(
        tmp_path / "two.bag",
        [("/front/scan", 0.1 * i, laser(0.1 * i, [1.0, 2.0], frame="front")) for i in range(1, 4)]
        + [("/rear/scan", 0.1 * i + 0.05, laser(0.1 * i + 0.05, [3.0, 4.0, 5.0], frame="rear")) for i in range(1, 4)],
    )
    with pytest.raises(BagFormatError, match="scan_topic") as err:
        BagReader(bag)
    assert "/front/scan" in str(err.value) and "/rear/scan" in str(err.value)
    with BagReader(bag, scan_topic="/rear/scan") as reader:
        scans = list(reader)
    assert [s.num_beams for s in scans] == [3, 3, 3] and reader.laser_frame == "rear"
    with pytest.raises(BagFormatError, match="/front/scan"):
        BagReader(bag, scan_topic="/scan")


def test_bag_without_laserscan_names_its_topics(tmp_path):
    bag = write_bag(
        tmp_path / "odom_only.bag", [("/odom", 0.1 * i, odometry(0.1 * i, i, 0.0, 0.0)) for i in range(1, 4)]
    )
    with pytest.raises(BagFormatError) as err:
        BagReader(bag)
    assert "LaserScan" in str(err.value) and "/odom (nav_msgs/msg/Odometry)" in str(err.value)
    assert str(bag) in str(err.value)


def test_several_odometry_topics_need_a_choice(tmp_path):
    msgs = [("/scan", 0.1 * i, laser(0.1 * i, [1.0])) for i in range(1, 5)]
    msgs += [("/odom", 0.05 * i, odometry(0.05 * i, 0.05 * i, 0.0, 0.0, child="laser")) for i in range(1, 11)]
    msgs += [
        ("/odometry/filtered", 0.05 * i, odometry(0.05 * i, -0.05 * i, 0.0, 0.0, child="laser")) for i in range(1, 11)
    ]
    bag = write_bag(tmp_path / "odoms.bag", msgs)
    with pytest.raises(BagFormatError, match="/odometry/filtered"):
        BagReader(bag)
    with BagReader(bag, odom_topic="/odometry/filtered") as reader:
        assert [round(s.odometry.x, 9) for s in reader] == [-0.1, -0.2, -0.3, -0.4]


# ------------------------------------------------------------ frames and tf


def _tf_robot_bag(path: Path, *, laser_roll: float = 0.0, odometry_from: float = 0.0, duration: float = 3.0) -> Path:
    """Scans at 10 Hz (stamped 60 ms before receipt, like the real bag),
    odom -> base_link on /tf at 50 Hz along :func:`circle_pose`, and the laser
    mounted through an intermediate frame on /tf_static, published only after
    the first scans."""
    msgs = []
    for k in range(1, int(duration * 10)):
        t = 0.1 * k
        msgs.append(("/scan", t + 0.06, laser(t, np.linspace(1.0, 3.0, 50), frame="laser")))
    for k in range(int(odometry_from * 50), int(duration * 50) + 5):
        t = 0.02 * k
        msgs.append(("/tf", t + 0.001, tf(transform(t, "/odom", "/base_link", *circle_pose(t)))))
    static = tf(
        transform(0.0, "base_link", "laser_mount", 0.3, 0.0, math.pi / 2, z=0.4),
        transform(0.0, "laser_mount", "laser", 0.1, 0.0, -math.pi / 4, roll=laser_roll),
    )
    msgs.append(("/tf_static", 0.35, static))
    return write_bag(path, msgs)


def test_tf_odometry_and_offset_through_an_intermediate_frame(tmp_path):
    with BagReader(_tf_robot_bag(tmp_path / "tf.bag")) as reader:
        scans = list(reader)
        assert reader.odometry.topic == "/tf"
        assert (reader.odometry.odom_frame, reader.odometry.base_frame) == ("odom", "base_link")
    expected = Pose(0.3, 0.0, math.pi / 2).compose(Pose(0.1, 0.0, -math.pi / 4))
    assert scans[0].sensor_offset.as_array() == pytest.approx(expected.as_array(), abs=1e-9)
    assert len(scans) == 29
    for scan in scans:
        x, y, theta = circle_pose(scan.stamp)
        # Chord of a 2 m circle over 20 ms: within 0.1 mm of the arc.
        assert math.hypot(scan.odometry.x - x, scan.odometry.y - y) < 1e-4
        assert abs(float(wrap_angle(scan.odometry.theta - theta))) < 1e-6


def test_interpolated_heading_takes_the_short_way_round(tmp_path):
    bag = write_bag(
        tmp_path / "wrap.bag",
        [("/scan", 1.05, laser(1.05, [1.0])), ("/scan", 1.1, laser(1.1, [1.0]))]
        + [("/odom", t, odometry(t, 0.0, 0.0, yaw, child="laser")) for t, yaw in ((1.0, 3.1), (1.2, -3.1))],
    )
    with BagReader(bag) as reader:
        scans = list(reader)
    # From 3.1 to -3.1 through pi: a quarter and half of the way.
    assert scans[0].odometry.theta == pytest.approx(float(wrap_angle(3.1 + 0.25 * (2 * math.pi - 6.2))), abs=1e-6)
    assert abs(scans[1].odometry.theta) == pytest.approx(math.pi, abs=1e-6)


def test_upside_down_laser_negates_beam_angles(tmp_path):
    with BagReader(_tf_robot_bag(tmp_path / "flip.bag", laser_roll=math.pi)) as reader:
        scan = next(iter(reader))
        assert any("upside down" in w for w in reader.warnings)
    assert scan.angles[0] == pytest.approx(1.0) and scan.angles[1] == pytest.approx(0.99)
    # The laser's x axis still points where the chain says.
    assert scan.sensor_offset.theta == pytest.approx(math.pi / 4, abs=1e-9)


def test_scans_without_nearby_odometry_are_dropped(tmp_path):
    # Odometry only from t = 1.5 s: scans stamped before ~1.25 s get none.
    with BagReader(_tf_robot_bag(tmp_path / "late.bag", odometry_from=1.5)) as reader:
        scans = list(reader)
        assert reader.dropped_no_odometry == 12
        assert any("dropped" in w for w in reader.warnings)
    assert scans[0].stamp == pytest.approx(1.3) and scans[0].index == 0
    assert [s.index for s in scans] == list(range(len(scans)))
    x, y, _theta = circle_pose(1.5)  # held from the first sample, 0.2 s later
    assert (scans[0].odometry.x, scans[0].odometry.y) == pytest.approx((x, y), abs=1e-9)


def test_missing_laser_transform_leaves_identity_with_a_warning(tmp_path):
    msgs = [("/scan", 0.1 * i, laser(0.1 * i, [1.0], frame="laser")) for i in range(1, 4)]
    msgs += [("/odom", 0.05 * i, odometry(0.05 * i, 0.0, 0.0, 0.0)) for i in range(10)]
    with BagReader(write_bag(tmp_path / "nolink.bag", msgs)) as reader:
        scans = list(reader)
        assert scans[0].sensor_offset == Pose()
        assert any("no transform links base_link" in w for w in reader.warnings)


def test_explicit_missing_tf_odometry_is_an_error(tmp_path):
    bag = _tf_robot_bag(tmp_path / "tf.bag")
    with pytest.raises(BagFormatError, match="odometry transform map -> "):
        BagReader(bag, odom_frame="map")


# ------------------------------------------------------------ range handling


def test_reading_classification_and_range_options(tmp_path):
    ranges = [0.0, np.nan, np.inf, -np.inf, 10.0, 5.0, 0.03, -1.0, 9.9995]
    bag = write_bag(tmp_path / "ranges.bag", [("/scan", 1.0, laser(1.0, ranges, range_min=0.02))])
    with BagReader(bag) as reader:
        scan = next(iter(reader))
    assert scan.valid.tolist() == [False, False, False, False, False, True, False, False, False]
    assert scan.no_return.tolist() == [False, False, True, False, True, False, False, False, True]
    assert scan.min_range == pytest.approx(0.05) and scan.max_range == pytest.approx(10.0)
    with BagReader(bag, min_range=0.0, max_range=4.0) as reader:
        scan = next(iter(reader))
    assert scan.min_range == pytest.approx(0.02) and scan.max_range == 4.0
    assert scan.valid.tolist() == [False, False, False, False, False, False, True, False, False]
    assert scan.no_return.tolist() == [False, False, True, False, True, True, False, False, True]
    with pytest.raises(ValueError, match="max_range"):
        BagReader(bag, max_range=-1.0)


def test_bad_scan_message_raises_or_is_skipped(tmp_path):
    msgs = [("/scan", 0.1 * i, laser(0.1 * i, [1.0, 2.0])) for i in range(1, 5)]
    msgs[1] = ("/scan", 0.2, laser(0.2, [1.0, 2.0], inc=0.0))
    msgs[2] = ("/scan", 0.3, laser(0.3, []))
    bag = write_bag(tmp_path / "bad.bag", msgs)
    with pytest.raises(BagMessageError) as err:
        list(BagReader(bag))
    assert isinstance(err.value, LineError) and err.value.where == "/scan#1"
    assert "angle_increment=0.0" in str(err.value) and str(bag) in str(err.value)
    with BagReader(bag, skip_bad_lines=True) as reader:
        scans = list(reader)
        assert reader.skipped == 2 and len(reader.warnings) == 2
        assert "/scan#2" in reader.warnings[1]
    assert [s.index for s in scans] == [0, 1]
    assert [round(s.stamp, 6) for s in scans] == [0.1, 0.4]


def test_scan_stamp_going_back_is_a_message_error(tmp_path):
    msgs = [("/scan", 0.1, laser(0.5, [1.0])), ("/scan", 0.2, laser(0.4, [1.0])), ("/scan", 0.3, laser(0.6, [1.0]))]
    bag = write_bag(tmp_path / "back.bag", msgs)
    with pytest.raises(BagMessageError, match="back in time"):
        list(BagReader(bag))
    with BagReader(bag, skip_bad_lines=True) as reader:
        assert [round(s.stamp, 6) for s in reader] == [0.5, 0.6]


# ------------------------------------------------------------- broken input


def test_truncated_and_corrupt_bags_raise_format_errors(tmp_path):
    data = MOVING_ROS1.read_bytes()
    (tmp_path / "half.bag").write_bytes(data[: len(data) // 2])
    (tmp_path / "header_only.bag").write_bytes(data[:100])
    rng = np.random.default_rng(7)
    (tmp_path / "noise.bag").write_bytes(rng.bytes(4096))
    mcap = next(MOVING_MCAP.glob("*.mcap")).read_bytes()
    (tmp_path / "half.mcap").write_bytes(mcap[: len(mcap) // 2])
    broken_dir = tmp_path / "broken_ros2"
    broken_dir.mkdir()
    shutil.copy(MOVING_SQLITE / "metadata.yaml", broken_dir)
    db3 = next(MOVING_SQLITE.glob("*.db3"))
    (broken_dir / db3.name).write_bytes(db3.read_bytes()[:20000])
    for name in ("half.bag", "header_only.bag", "noise.bag", "half.mcap", "broken_ros2"):
        with pytest.raises(BagFormatError) as err:
            BagReader(tmp_path / name)
        assert isinstance(err.value, FormatError) and str(tmp_path / name) in str(err.value)


def test_damage_inside_a_chunk_is_a_format_error_while_streaming(tmp_path):
    rng = np.random.default_rng(3)
    msgs = [("/scan", 0.1 * i, laser(0.1 * i, rng.uniform(1.0, 5.0, 500))) for i in range(1, 60)]
    bag = write_bag(tmp_path / "chunks.bag", msgs, bz2_chunks_of=20000)
    data = bytearray(bag.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 300] = bytes(300)
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(bytes(data))
    assert len(list(BagReader(bag))) == 59
    reader = BagReader(damaged)  # the index at the end is intact
    with pytest.raises(BagFormatError, match="cannot read the bag beyond this message") as err:
        list(reader)
    assert err.value.where.startswith("/scan#")
    with pytest.raises(BagFormatError):
        list(BagReader(damaged, skip_bad_lines=True))  # not a skippable message error


def test_paths_that_are_not_bags(tmp_path):
    for path, reason in (
        (tmp_path / "missing.bag", "no such file"),
        (tmp_path, "no metadata.yaml"),
        (Path(__file__), "unrecognised bag file suffix"),
    ):
        with pytest.raises(BagFormatError, match=reason):
            BagReader(path)
    with pytest.raises(BagFormatError, match="no such file"):
        next(read_messages(tmp_path / "missing.bag", "/scan"))


# ------------------------------------------------------------------ helpers


def test_quaternion_yaw_and_frame_names():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        q = _quat(yaw)
        assert quaternion_yaw(q.x, q.y, q.z, q.w) == pytest.approx(yaw)
        assert quaternion_yaw(2 * q.x, 2 * q.y, 2 * q.z, 2 * q.w) == pytest.approx(yaw)  # scale-free
    q = _quat(0.7, roll=math.pi)
    assert quaternion_yaw(q.x, q.y, q.z, q.w) == pytest.approx(0.7)
    assert normalize_frame("/odom") == "odom" and normalize_frame("base_link") == "base_link"


def test_open_log_facade_reads_bags():
    from objectmap.io import open_log

    with open_log(MOVING_MCAP, scan_topic="/scan") as log:
        assert sum(1 for _ in log) == 75
        assert log.summary().format == "rosbag2/mcap"
