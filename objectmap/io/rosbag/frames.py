"""tf: frame names, quaternions, and the tree of transforms that links the robot's base to its laser."""

from __future__ import annotations

import math
import re

import numpy as np

_ODOM_FRAME = re.compile(r"(^|[/_])odom($|[/_])")
_BASE_FRAME = re.compile(r"(^|[/_])base(_link|_footprint)?$")


def normalize_frame(name: str) -> str:
    """tf frame ids without the leading slash ROS1 (tf1) allowed."""
    return name.lstrip("/")


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a quaternion; scale-invariant, so it needs
    no normalization. Exact for planar rotations, the yaw of the ZYX Euler
    angles otherwise."""
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def _rotation_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-12 or not math.isfinite(n):
        raise ValueError(f"quaternion ({x}, {y}, {z}, {w}) has no direction")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _transform_matrix(tf) -> np.ndarray:
    """4×4 homogeneous matrix of a geometry_msgs/Transform (child in parent)."""
    m = np.eye(4)
    r = tf.rotation
    m[:3, :3] = _rotation_matrix(r.x, r.y, r.z, r.w)
    t = tf.translation
    m[:3, 3] = (t.x, t.y, t.z)
    return m


class _TfTree:
    """The tf tree seen so far: each child frame's pose in its parent."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, transform) -> None:
        parent = normalize_frame(transform.header.frame_id)
        child = normalize_frame(transform.child_frame_id)
        if parent and child and parent != child:
            self.parent[child] = (parent, _transform_matrix(transform.transform))

    def _to_root(self, frame: str) -> dict[str, np.ndarray]:
        """Every ancestor of ``frame`` (itself included) → pose of ``frame`` in it."""
        out = {frame: np.eye(4)}
        pose = np.eye(4)
        while frame in self.parent:
            frame, in_parent = self.parent[frame]
            pose = in_parent @ pose
            if frame in out:  # a cycle: malformed tree, stop climbing
                break
            out[frame] = pose
        return out

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """Pose of ``source`` in ``target`` (4×4), or None if not linked yet."""
        up_source = self._to_root(source)
        up_target = self._to_root(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            return None
        return np.linalg.inv(up_target[common]) @ up_source[common]

    def edges(self) -> list[tuple[str, str]]:
        return sorted((parent, child) for child, (parent, _) in self.parent.items())


def _odometry_pairs(tree: _TfTree, odom_frame: str | None, base_frame: str | None) -> list[tuple[str, str]]:
    """Transforms that look like odometry: the given frames, else a parent
    named like ``odom`` and a child named like ``base_link``/``base_footprint``."""
    return [
        (p, c)
        for p, c in tree.edges()
        if (p == odom_frame if odom_frame else bool(_ODOM_FRAME.search(p)))
        and (c == base_frame if base_frame else bool(_BASE_FRAME.search(c)))
    ]
