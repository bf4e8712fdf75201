"""TUM trajectory files: ``stamp tx ty tz qx qy qz qw`` per line (planar
poses: tz = qx = qy = 0, qz = sin θ/2, qw = cos θ/2)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from objectmap.io.atomic import atomic_open
from objectmap.io.errors import LineError
from objectmap.io.table import number_rows

_TUM_FIELDS = ("stamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
from objectmap.types import wrap_angle


def _as_poses(poses, name: str) -> np.ndarray:
    a = np.asarray(poses, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be an (n, 3) array of x, y, theta; got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
        raise ValueError(f"{name} has a non-finite pose at row {bad}: {a[bad].tolist()}")
    return a


def _as_stamps(stamps, n: int | None, name: str) -> np.ndarray:
    s = np.asarray(stamps, dtype=np.float64)
    if s.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of stamps; got shape {s.shape}")
    if n is not None and len(s) != n:
        raise ValueError(f"{name} has {len(s)} stamps but there are {n} poses")
    if not np.all(np.isfinite(s)):
        bad = int(np.flatnonzero(~np.isfinite(s))[0])
        raise ValueError(f"{name} has a non-finite stamp at index {bad}")
    return s

def _yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    # Yaw of the ZYX Euler decomposition; for a planar pose (qx = qy = 0) this
    # reduces to 2·atan2(qz, qw).
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


#: Farther than any map (the Earth's circumference is 4e7 m); squares of larger values overflow.
MAX_COORDINATE_M = 1e9


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file: one ``stamp tx ty tz qx qy qz qw`` per line.

    Blank lines and ``#`` comments are skipped; ``tz`` is ignored and θ is the
    yaw of the (normalised) quaternion. Returns ``(stamps (n,), poses (n, 3))``
    in file order. A malformed line raises :class:`LineError` naming
    ``file:line``; an unreadable or pose-less file a :class:`FormatError`.
    """
    path = str(path)
    stamps: list[float] = []
    poses: list[tuple[float, float, float]] = []
    for lineno, (stamp, tx, ty, _tz, qx, qy, qz, qw) in number_rows(path, _TUM_FIELDS, "TUM trajectory"):
        if not (abs(tx) <= MAX_COORDINATE_M and abs(ty) <= MAX_COORDINATE_M):
            raise LineError(path, f"position ({tx:g}, {ty:g}) beyond ±{MAX_COORDINATE_M:g} m: not a robot's "
                            "trajectory (errors of such poses overflow)", where=str(lineno))
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not math.isfinite(norm) or norm > 1e150:
            raise LineError(path, "quaternion (qx qy qz qw) is not finite", where=str(lineno))
        if norm < 1e-9:
            raise LineError(path, "quaternion (qx qy qz qw) has zero norm", where=str(lineno))
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
        stamps.append(stamp)
        poses.append((tx, ty, _yaw_from_quaternion(qx, qy, qz, qw)))
    return np.array(stamps), np.array(poses)


def write_tum(path: str | os.PathLike, stamps: np.ndarray, poses: np.ndarray) -> None:
    """Write ``(stamps (n,), poses (n, 3) x, y, θ)`` as a TUM trajectory file.

    Each line is ``stamp tx ty 0 0 0 qz qw`` with ``qz = sin(θ/2)``,
    ``qw = cos(θ/2)`` (a rotation about z). Stamps keep 6 decimals (1 µs; a
    float64 Unix stamp holds no more), positions 6 (1 µm), quaternions 9.
    The file is written to a temporary sibling and moved into place with
    ``os.replace`` (:func:`objectmap.io.atomic.atomic_open`), so a reader
    never sees a half-written trajectory. Same line format as
    :func:`objectmap.io.tum.write_tum`.
    """
    p = _as_poses(poses, "poses")
    s = _as_stamps(stamps, len(p), "stamps")
    theta = wrap_angle(p[:, 2])
    table = np.column_stack(
        (s, p[:, 0], p[:, 1], np.zeros(len(p)), np.zeros(len(p)), np.zeros(len(p)), np.sin(theta / 2), np.cos(theta / 2))
    )
    with atomic_open(Path(path)) as fh:
        np.savetxt(fh, table, fmt=["%.6f", "%.6f", "%.6f", "%d", "%d", "%d", "%.9f", "%.9f"])

