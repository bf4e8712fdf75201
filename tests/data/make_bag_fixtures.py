"""Regenerate the trimmed ROS bag fixtures in tests/data/ from the public datasets ($OBJECTMAP_DATA).

Run from the repository root::

    .venv/bin/python tests/data/make_bag_fixtures.py [--data DIR]   # default $OBJECTMAP_DATA

What it writes (existing outputs are replaced):

``leg_tracker_stationary_head.bag``
    ROS1. The first 10 s (by bag receive time) of
    ``rosbag/leg_tracker_demo_stationary.bag``; every message of ``/scan`` and
    of ``/tf``/``/tf_static`` if the bag has them (it has none), raw bytes
    copied unchanged.

``general_tracking_moving_head.bag``
    ROS1. A 10 s window, 40–50 s after the start of the unzipped
    ``rosbag/general_tracking_moving_1.bag`` (unzipped into a temporary
    directory, never into the repository), chosen because people 1000, 1001,
    1003, 1004 and 1005 are annotated in it while the robot drives. Raw bytes,
    unchanged, of:

    * every ``/scan`` and ``/ground_truth_people_tracks`` message received in
      the window;
    * ``/odom`` and ``/tf`` received in the window widened by 0.3 s on each
      side (scan header stamps lag the receive time by ~65 ms, so this makes
      every scan bracketed by odometry), decimated to keep the file small:
      every 10th ``/odom`` message (100 Hz → 10 Hz); every 10th single-transform
      ``/tf`` message (``/odom``→``/base_link``); the first 19-transform
      robot_state_publisher ``/tf`` message of each second (it holds
      ``base_link``→``left_laser``); the 4-transform wheel-joint ``/tf``
      messages are dropped. ``/map``, ``/rosout`` and ``/visualization_marker``
      are dropped.

``general_tracking_moving_head_ros2/`` and ``general_tracking_moving_head_mcap/``
    The moving excerpt above converted to ROS2 (rosbag2 version 9, storage
    sqlite3 and mcap), each message deserialized with the bag's ROS1 types and
    migrated field by field to the ROS2 Humble types with rosbags' converter
    (this drops ``std_msgs/Header.seq``); the custom ``leg_tracker/msg/Person``
    is registered in the ROS2 typestore from the ROS1 bag's own definition, so
    it is kept. Same topics, same receive times.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import zipfile
from collections import Counter
from pathlib import Path

from rosbags.convert.converter import migrate_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from objectmap.datasets import data_root

HERE = Path(__file__).resolve().parent
NS = 1_000_000_000

STATIONARY_SECONDS = 10.0
MOVING_WINDOW_S = (40.0, 50.0)
ODOM_MARGIN_S = 0.3
ODOM_KEEP_EVERY = 10
ODOM_TF_KEEP_EVERY = 10


def _copy_ros1(reader: AnyReader, out: Path, keep) -> Counter:
    """Copy the messages for which ``keep(conn, t_ns, raw, counts)`` is true,
    raw bytes unchanged, into a new ROS1 bag at ``out``."""
    out.unlink(missing_ok=True)
    counts: Counter = Counter()
    seen: Counter = Counter()
    with Writer1(out) as writer:
        conns = {}
        for conn, t_ns, raw in reader.messages():
            seen[conn.topic] += 1
            if not keep(conn, t_ns, raw, seen):
                continue
            if conn.topic not in conns:
                conns[conn.topic] = writer.add_connection(
                    conn.topic,
                    conn.msgtype,
                    msgdef=conn.msgdef.data,
                    md5sum=conn.digest,
                    callerid=conn.ext.callerid,
                    latching=conn.ext.latching,
                )
            writer.write(conns[conn.topic], t_ns, raw)
            counts[conn.topic] += 1
    return counts


def make_stationary(data: Path) -> Counter:
    src = data / "rosbag" / "leg_tracker_demo_stationary.bag"
    with AnyReader([src]) as reader:
        stop = reader.start_time + int(STATIONARY_SECONDS * NS)
        topics = {"/scan", "/tf", "/tf_static"}
        return _copy_ros1(
            reader,
            HERE / "leg_tracker_stationary_head.bag",
            lambda conn, t, raw, seen: conn.topic in topics and t < stop,
        )


def make_moving(data: Path, workdir: Path) -> Counter:
    bag = workdir / "general_tracking_moving_1.bag"
    if not bag.exists():
        with zipfile.ZipFile(data / "rosbag" / "general_tracking_moving_1.bag.zip") as zf:
            zf.extract("general_tracking_moving_1.bag", workdir)
    with AnyReader([bag]) as reader:
        lo = reader.start_time + int(MOVING_WINDOW_S[0] * NS)
        hi = reader.start_time + int(MOVING_WINDOW_S[1] * NS)
        margin = int(ODOM_MARGIN_S * NS)
        state = {"single_tf": 0, "rsp_second": None}

        def keep(conn, t, raw, seen) -> bool:
            if conn.topic in ("/scan", "/ground_truth_people_tracks"):
                return lo <= t < hi
            if not lo - margin <= t < hi + margin:
                return False
            if conn.topic == "/odom":
                return seen[conn.topic] % ODOM_KEEP_EVERY == 0
            if conn.topic in ("/tf", "/tf_static"):
                n = len(reader.deserialize(raw, conn.msgtype).transforms)
                if n == 1:
                    state["single_tf"] += 1
                    return state["single_tf"] % ODOM_TF_KEEP_EVERY == 1
                if n == 19:
                    second = (t - lo + margin) // NS
                    if second != state["rsp_second"]:
                        state["rsp_second"] = second
                        return True
                return False
            return False

        return _copy_ros1(reader, HERE / "general_tracking_moving_head.bag", keep)


def ros2_typestore_for(reader: AnyReader):
    """ROS2 Humble types plus any type of the ROS1 bag that Humble lacks
    (here ``leg_tracker/msg/Person``), parsed from the bag's own definition."""
    dst = get_typestore(Stores.ROS2_HUMBLE)
    for conn in reader.connections:
        if conn.msgtype not in dst.fielddefs:
            typs = get_types_from_msg(conn.msgdef.data, conn.msgtype)
            # ROS1 definitions embed their own Header (with seq); keep ROS2's.
            typs = {k: v for k, v in typs.items() if k not in dst.fielddefs}
            dst.register(typs)
    return dst


def make_ros2(src: Path, out: Path, plugin: StoragePlugin) -> Counter:
    if out.exists():
        shutil.rmtree(out)
    counts: Counter = Counter()
    with AnyReader([src]) as reader:
        dst = ros2_typestore_for(reader)
        cache: dict = {}
        with Writer2(out, version=9, storage_plugin=plugin) as writer:
            conns = {}
            for conn, t_ns, raw in reader.messages():
                if conn.topic not in conns:
                    conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype, typestore=dst)
                msg = reader.deserialize(raw, conn.msgtype)
                ros2_msg = migrate_message(reader.typestore, dst, conn.msgtype, conn.msgtype, cache, msg)
                writer.write(conns[conn.topic], t_ns, dst.serialize_cdr(ros2_msg, conn.msgtype))
                counts[conn.topic] += 1
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=data_root(), help="the public datasets' folder (default $OBJECTMAP_DATA)")
    args = parser.parse_args()
    print("stationary:", dict(make_stationary(args.data)))
    with tempfile.TemporaryDirectory(prefix="objectmap_bags_") as tmp:
        print("moving ROS1:", dict(make_moving(args.data, Path(tmp))))
    moving = HERE / "general_tracking_moving_head.bag"
    print("moving sqlite3:", dict(make_ros2(moving, HERE / "general_tracking_moving_head_ros2", StoragePlugin.SQLITE3)))
    print("moving mcap:", dict(make_ros2(moving, HERE / "general_tracking_moving_head_mcap", StoragePlugin.MCAP)))
    for path in sorted(HERE.glob("*general_tracking*")) + [HERE / "leg_tracker_stationary_head.bag"]:
        size = sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size
        print(f"{path.name}: {size} bytes")


if __name__ == "__main__":
    main()
