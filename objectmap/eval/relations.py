"""The relation-based SLAM metric of Kümmerle et al. 2009.

*On measuring the accuracy of SLAM algorithms* (Autonomous Robots 27(4))
argues that a map's quality is best judged not by absolute positions — which
depend on an arbitrary world frame and let one early error poison every later
pose — but by the *relative* motions between pairs of poses. A benchmark
therefore ships a list of relations ``δ*_ij``: the pose of the robot at
stamp ``t_j`` expressed in its own frame at stamp ``t_i``, obtained by a human
checking scan alignments. For an estimated trajectory ``x`` the estimated
relation is ``δ_ij = x_i⁻¹ ∘ x_j`` and the error of one relation is

    ε_ij = δ_ij ⊖ δ*_ij = δ*_ij⁻¹ ∘ δ_ij,

whose translation norm ``‖t(ε)‖`` (metres) and wrapped angle ``|θ(ε)|``
(degrees) are reported separately, each as mean ± standard deviation of the
absolute values and of their squares — the four numbers Kümmerle's
``metricEvaluator`` prints for translation and for rotation.

Because every term is relative, moving the whole trajectory by one rigid
transform changes nothing: no alignment step is needed.

Relations are tied to the trajectory by time: each relation stamp is matched
to the nearest trajectory stamp within a tolerance (1 ms by default; the MIT
CSAIL relations match their scans to 0.1 ms). A relation either of whose
stamps finds no pose is *unmatched*: it is counted and reported, never
silently dropped, because an estimator that loses poses must not look better
for it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from objectmap.eval.trajectory import (
    _as_poses,
    _as_stamps,
    nearest_stamps,
    read_tum,
    relative_poses,
)
from objectmap.geometry import readonly
from objectmap.io.table import number_rows
from objectmap.types import wrap_angle

__all__ = ["RelationErrors", "Relations", "evaluate_relations", "read_relations", "relation_errors"]


@dataclass(frozen=True, eq=False)
class Relations:
    """Reference relations: ``deltas[k] = (x, y, θ)`` is the pose of the robot
    at ``t2[k]`` in its frame at ``t1[k]``."""

    t1: np.ndarray
    t2: np.ndarray
    deltas: np.ndarray
    source: str = "<memory>"

    def __post_init__(self) -> None:
        deltas = _as_poses(self.deltas, f"{self.source}: relation deltas")
        t1 = _as_stamps(self.t1, len(deltas), f"{self.source}: t1")
        t2 = _as_stamps(self.t2, len(deltas), f"{self.source}: t2")
        for name, value in (("t1", t1), ("t2", t2), ("deltas", deltas)):
            object.__setattr__(self, name, readonly(value))

    def __len__(self) -> int:
        return len(self.deltas)


def read_relations(path: str | os.PathLike) -> Relations:
    """Read a relations file: one ``t1 t2 x y z roll pitch yaw`` per line.

    Blank lines and ``#`` comments are skipped. ``z``, ``roll`` and ``pitch``
    are parsed (so a corrupt value is still caught) but unused: the metric is
    planar. A malformed line raises :class:`LineError` naming ``file:line``.
    """
    path = str(path)
    names = ("t1", "t2", "x", "y", "z", "roll", "pitch", "yaw")
    rows = [(t1, t2, x, y, yaw) for _, (t1, t2, x, y, _z, _r, _p, yaw) in number_rows(path, names, "relations file")]
    a = np.array(rows)
    return Relations(a[:, 0], a[:, 1], a[:, 2:5], source=path)


@dataclass(frozen=True, eq=False)
class RelationErrors:
    """Kümmerle et al. relation errors of one trajectory.

    Means and standard deviations (population, ``ddof = 0``) run over the
    ``count`` matched relations. ``trans_*`` are ‖t(ε)‖ in metres and their
    squares in m²; ``rot_*`` are |θ(ε)| in degrees and their squares in deg².
    ``unmatched`` relations had a stamp with no pose within ``tolerance_s``;
    ``used`` indexes the matched relations in the input order, aligned with
    the per-relation ``trans_errors_m`` / ``rot_errors_deg``.
    """

    count: int
    unmatched: int
    tolerance_s: float
    trans_mean_m: float
    trans_std_m: float
    trans_sq_mean_m2: float
    trans_sq_std_m2: float
    trans_max_m: float
    rot_mean_deg: float
    rot_std_deg: float
    rot_sq_mean_deg2: float
    rot_sq_std_deg2: float
    rot_max_deg: float
    used: np.ndarray
    trans_errors_m: np.ndarray
    rot_errors_deg: np.ndarray

    @property
    def total(self) -> int:
        return self.count + self.unmatched

    def to_dict(self) -> dict:
        """Summary numbers only (JSON-ready); the per-relation arrays stay on the object."""
        keys = (
            "count", "unmatched", "tolerance_s",
            "trans_mean_m", "trans_std_m", "trans_sq_mean_m2", "trans_sq_std_m2", "trans_max_m",
            "rot_mean_deg", "rot_std_deg", "rot_sq_mean_deg2", "rot_sq_std_deg2", "rot_max_deg",
        )
        return {k: getattr(self, k) for k in keys}

    def to_markdown(self) -> str:
        return (
            f"Relation error (Kümmerle et al. 2009): {self.count} of {self.total} relations used, "
            f"{self.unmatched} unmatched (tolerance {self.tolerance_s * 1e3:g} ms)\n\n"
            "| error | mean | std | max |\n| --- | --- | --- | --- |\n"
            f"| translation (m) | {self.trans_mean_m:.4f} | {self.trans_std_m:.4f} | {self.trans_max_m:.4f} |\n"
            f"| translation² (m²) | {self.trans_sq_mean_m2:.4f} | {self.trans_sq_std_m2:.4f} | {self.trans_max_m ** 2:.4f} |\n"
            f"| rotation (deg) | {self.rot_mean_deg:.3f} | {self.rot_std_deg:.3f} | {self.rot_max_deg:.3f} |\n"
            f"| rotation² (deg²) | {self.rot_sq_mean_deg2:.3f} | {self.rot_sq_std_deg2:.3f} | {self.rot_max_deg ** 2:.3f} |\n"
        )


def relation_errors(
    relations: Relations, stamps: np.ndarray, poses: np.ndarray, *, tolerance_s: float = 1e-3
) -> RelationErrors:
    """Score a trajectory ``(stamps (n,), poses (n, 3))`` against ``relations``.

    Raises ``ValueError`` when no relation can be matched at all (the metric
    is then undefined, and an empty report would read as a perfect score).
    """
    if not (tolerance_s >= 0 and math.isfinite(tolerance_s)):
        raise ValueError(f"tolerance_s must be a finite time ≥ 0 in seconds, got {tolerance_s}")
    poses = _as_poses(poses, "trajectory poses")
    stamps = _as_stamps(stamps, len(poses), "trajectory stamps")
    i1, dt1 = nearest_stamps(relations.t1, stamps)
    i2, dt2 = nearest_stamps(relations.t2, stamps)
    used = np.flatnonzero((dt1 <= tolerance_s) & (dt2 <= tolerance_s))
    unmatched = len(relations) - len(used)
    if len(used) == 0:
        raise ValueError(
            f"none of the {len(relations)} relations of {relations.source} has both stamps within "
            f"{tolerance_s} s of a trajectory stamp (trajectory spans {stamps.min():.6f}–{stamps.max():.6f})"
        )
    estimated = relative_poses(poses[i1[used]], poses[i2[used]])
    eps = relative_poses(relations.deltas[used], estimated)  # δ*⁻¹ ∘ δ
    t = np.hypot(eps[:, 0], eps[:, 1])
    r = np.degrees(np.abs(wrap_angle(eps[:, 2])))
    t2, r2 = t**2, r**2
    return RelationErrors(
        count=len(used),
        unmatched=unmatched,
        tolerance_s=float(tolerance_s),
        trans_mean_m=float(t.mean()),
        trans_std_m=float(t.std()),
        trans_sq_mean_m2=float(t2.mean()),
        trans_sq_std_m2=float(t2.std()),
        trans_max_m=float(t.max()),
        rot_mean_deg=float(r.mean()),
        rot_std_deg=float(r.std()),
        rot_sq_mean_deg2=float(r2.mean()),
        rot_sq_std_deg2=float(r2.std()),
        rot_max_deg=float(r.max()),
        used=readonly(used, np.int64),
        trans_errors_m=readonly(t),
        rot_errors_deg=readonly(r),
    )


def evaluate_relations(
    relations_path: str | os.PathLike, trajectory_path: str | os.PathLike, *, tolerance_s: float = 1e-3
) -> RelationErrors:
    """Read a relations file and a TUM trajectory and score one against the other."""
    stamps, poses = read_tum(trajectory_path)
    return relation_errors(read_relations(relations_path), stamps, poses, tolerance_s=tolerance_s)
