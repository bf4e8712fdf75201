"""TUM trajectory files: ``stamp tx ty tz qx qy qz qw`` per line (planar poses:
tz = qx = qy = 0, qz = sin θ/2, qw = cos θ/2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from objectmap.io.atomic import atomic_open
from objectmap.io.errors import FormatError, LineError


class TumError(LineError):
    """A malformed line in a TUM trajectory file."""


def format_tum_line(stamp: float, x: float, y: float, theta: float) -> str:
    return f"{stamp:.6f} {x:.6f} {y:.6f} 0 0 0 {np.sin(theta / 2):.9f} {np.cos(theta / 2):.9f}\n"


def write_tum(path: str | Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    """Write (n,) stamps and (n,3) x, y, θ poses atomically."""
    stamps = np.asarray(stamps, dtype=float)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(stamps) != len(poses):
        raise ValueError(f"{len(stamps)} stamps but {len(poses)} poses")
    with atomic_open(path) as fh:
        fh.writelines(format_tum_line(t, *p) for t, p in zip(stamps, poses))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file into (n,) stamps and (n,3) x, y, yaw poses."""
    path = Path(path)
    stamps, poses = [], []
    try:
        fh = path.open()
    except OSError as exc:
        raise FormatError(str(path), f"cannot read: {exc.strerror or exc}") from None
    with fh:
        for lineno, line in enumerate(fh, 1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.split()
            if len(fields) != 8:
                raise TumError(str(path), f"expected 8 fields 'stamp tx ty tz qx qy qz qw', got {len(fields)}", str(lineno))
            try:
                t, x, y, _z, qx, qy, qz, qw = (float(f) for f in fields)
            except ValueError:
                raise TumError(str(path), f"non-numeric field in {text[:60]!r}", str(lineno)) from None
            yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            stamps.append(t)
            poses.append((x, y, yaw))
    return np.array(stamps), np.array(poses).reshape(-1, 3)
