"""Trajectories: TUM files, stamp association, ATE and RPE in SE(2).

A trajectory here is a pair ``(stamps (n,), poses (n, 3))`` with one pose
``(x, y, θ)`` per stamp, the SE(2) element that maps the robot frame into
the world frame. Two trajectories of the same run, an estimate and a
reference, are compared in two complementary ways (Sturm et al. 2012, *A
benchmark for the evaluation of RGB-D SLAM systems*):

* **ATE**, the absolute trajectory error, asks how far the estimated positions
  are from the reference ones. The two trajectories live in different world
  frames (each starts wherever its own origin was), so the estimate is first
  moved by the single rigid transform that best overlays it on the reference
  (Horn / Umeyama least squares, without scale), then the residual position
  distances are summarised.
* **RPE**, the relative pose error, asks how wrong the *motion* between two
  instants is: ``E_i = (ref_i⁻¹ ref_j)⁻¹ (est_i⁻¹ est_j)``. It needs no
  alignment and measures drift per frame or per metre travelled.

All SE(2) arithmetic is vectorised over arrays of poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from objectmap.geometry import readonly
from objectmap.io.tum import _as_poses, _as_stamps, read_tum, write_tum
from objectmap.types import Pose, wrap_angle

__all__ = [
    "ATEResult",
    "RPEResult",
    "absolute_trajectory_error",
    "align_se2",
    "associate",
    "compose_poses",
    "nearest_stamps",
    "read_tum",
    "relative_pose_error",
    "relative_poses",
    "write_tum",
]


# ------------------------------------------------------------ SE(2) on arrays


def relative_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a_k⁻¹ ∘ b_k``: the pose of ``b_k`` seen from frame ``a_k``.

    With ``a = (x_a, y_a, θ_a)``: translation ``R(θ_a)ᵀ (t_b − t_a)``,
    rotation ``wrap(θ_b − θ_a)``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    return np.stack((c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])), axis=-1)


def compose_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a_k ∘ b_k``: ``b_k`` expressed in frame ``a_k``, lifted to the parent."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        (
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            wrap_angle(a[..., 2] + b[..., 2]),
        ),
        axis=-1,
    )




# ---------------------------------------------------------------- association
def nearest_stamps(query: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each query stamp, the index of the nearest entry of ``stamps``
    (which need not be sorted) and the absolute time difference."""
    query = np.asarray(query, dtype=np.float64)
    stamps = np.asarray(stamps, dtype=np.float64)
    if len(stamps) == 0:
        raise ValueError("cannot associate with an empty list of stamps")
    order = np.argsort(stamps, kind="stable")
    sorted_s = stamps[order]
    # The nearest sorted stamp is either the insertion point or its left neighbour.
    right = np.clip(np.searchsorted(sorted_s, query), 0, len(sorted_s) - 1)
    left = np.clip(right - 1, 0, len(sorted_s) - 1)
    take_left = np.abs(query - sorted_s[left]) <= np.abs(sorted_s[right] - query)
    nearest = np.where(take_left, left, right)
    return order[nearest], np.abs(sorted_s[nearest] - query)


def associate(
    stamps_a: np.ndarray, stamps_b: np.ndarray, tolerance_s: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Pair stamps of two trajectories one-to-one by nearest time.

    Each stamp of ``a`` is matched to its nearest stamp of ``b`` if they are
    within ``tolerance_s``; when several ``a`` stamps pick the same ``b`` stamp
    only the closest keeps it, so no reference pose is counted twice.
    Returns index arrays ``(ia, ib)`` sorted by ``ia``.
    """
    if not tolerance_s >= 0:
        raise ValueError(f"tolerance_s must be ≥ 0, got {tolerance_s}")
    a = _as_stamps(stamps_a, None, "stamps_a")
    b = _as_stamps(stamps_b, None, "stamps_b")
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    ib, dt = nearest_stamps(a, b)
    ia = np.flatnonzero(dt <= tolerance_s)
    ib, dt = ib[ia], dt[ia]
    # Keep, per b index, the candidate with the smallest time difference.
    order = np.lexsort((dt, ib))
    first = np.ones(len(order), dtype=bool)
    first[1:] = ib[order][1:] != ib[order][:-1]
    keep = np.sort(order[first])
    return ia[keep].astype(np.int64), ib[keep].astype(np.int64)


def _associated(ref_stamps, ref_poses, est_stamps, est_poses, tolerance_s):
    ref = _as_poses(ref_poses, "reference poses")
    est = _as_poses(est_poses, "estimated poses")
    rs = _as_stamps(ref_stamps, len(ref), "reference stamps")
    es = _as_stamps(est_stamps, len(est), "estimated stamps")
    ir, ie = associate(rs, es, tolerance_s)
    if len(ir) == 0:
        raise ValueError(f"no estimated stamp lies within {tolerance_s} s of a reference stamp")
    # Order the pairs by time so that RPE's "frame delta" and path length are meaningful.
    order = np.argsort(rs[ir], kind="stable")
    ir, ie = ir[order], ie[order]
    return rs[ir], ref[ir], est[ie], len(rs) - len(ir)


# ------------------------------------------------------------------------ ATE
def align_se2(source: np.ndarray, target: np.ndarray) -> Pose:
    """The rigid motion ``T`` minimising ``Σ ‖T(source_k) − target_k‖²``.

    Horn's / Umeyama's closed form, in 2D and without scale: with both point
    sets centred on their means (``s'``, ``t'``), the best rotation is
    ``θ = atan2(Σ s'×t', Σ s'·t')`` (the angle of the summed cross-covariance,
    which cannot be a reflection in 2D) and the translation carries the
    rotated source mean onto the target mean."""
    src = np.asarray(source, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(target, dtype=np.float64).reshape(-1, 2)
    if src.shape != dst.shape or len(src) == 0:
        raise ValueError(f"align_se2 needs two equal, non-empty (n, 2) point sets; got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    s, d = src - mu_s, dst - mu_d
    theta = math.atan2(float(np.sum(s[:, 0] * d[:, 1] - s[:, 1] * d[:, 0])), float(np.sum(s[:, 0] * d[:, 0] + s[:, 1] * d[:, 1])))
    c, si = math.cos(theta), math.sin(theta)
    tx = mu_d[0] - (c * mu_s[0] - si * mu_s[1])
    ty = mu_d[1] - (si * mu_s[0] + c * mu_s[1])
    return Pose(float(tx), float(ty), theta)


@dataclass(frozen=True, eq=False)
class ATEResult:
    """Absolute trajectory error over the associated poses.

    ``errors_m[k]`` is the position distance of pair ``k`` after applying
    ``alignment`` (the estimate-to-reference transform; identity when
    alignment was off); ``rot_errors_deg`` the heading differences after the
    same rotation. ``unmatched`` counts reference poses with no estimate.
    """

    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    rot_rmse_deg: float
    count: int
    unmatched: int
    aligned: bool
    alignment: Pose
    errors_m: np.ndarray
    rot_errors_deg: np.ndarray

    def to_dict(self) -> dict:
        return {
            "rmse_m": self.rmse_m,
            "mean_m": self.mean_m,
            "median_m": self.median_m,
            "max_m": self.max_m,
            "rot_rmse_deg": self.rot_rmse_deg,
            "count": self.count,
            "unmatched": self.unmatched,
            "aligned": self.aligned,
            "alignment": {"x": self.alignment.x, "y": self.alignment.y, "theta": self.alignment.theta},
        }

    def to_markdown(self) -> str:
        how = "after SE(2) alignment" if self.aligned else "without alignment"
        return (
            f"| ATE ({how}) | value |\n| --- | --- |\n"
            f"| RMSE | {self.rmse_m:.4f} m |\n| mean | {self.mean_m:.4f} m |\n"
            f"| median | {self.median_m:.4f} m |\n| max | {self.max_m:.4f} m |\n"
            f"| heading RMSE | {self.rot_rmse_deg:.3f}° |\n"
            f"| poses | {self.count} (unmatched {self.unmatched}) |\n"
        )


def absolute_trajectory_error(
    ref_stamps: np.ndarray,
    ref_poses: np.ndarray,
    est_stamps: np.ndarray,
    est_poses: np.ndarray,
    *,
    align: bool = True,
    tolerance_s: float = 1e-3,
) -> ATEResult:
    """ATE of an estimated trajectory against a reference, associated by stamp.

    With ``align`` the estimate is first moved by :func:`align_se2` of its
    positions onto the reference positions; otherwise both are assumed to
    share one world frame."""
    _, ref, est, unmatched = _associated(ref_stamps, ref_poses, est_stamps, est_poses, tolerance_s)
    T = align_se2(est[:, :2], ref[:, :2]) if align else Pose()
    moved = compose_poses(np.broadcast_to(T.as_array(), est.shape), est)
    err = np.hypot(moved[:, 0] - ref[:, 0], moved[:, 1] - ref[:, 1])
    rot = np.degrees(np.abs(wrap_angle(moved[:, 2] - ref[:, 2])))
    return ATEResult(
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mean_m=float(np.mean(err)),
        median_m=float(np.median(err)),
        max_m=float(np.max(err)),
        rot_rmse_deg=float(np.sqrt(np.mean(rot**2))),
        count=len(err),
        unmatched=unmatched,
        aligned=align,
        alignment=T,
        errors_m=readonly(err),
        rot_errors_deg=readonly(rot),
    )


# ------------------------------------------------------------------------ RPE
@dataclass(frozen=True, eq=False)
class RPEResult:
    """Relative pose error over pose pairs ``(i, j)`` a fixed step apart.

    The step is ``delta`` frames (``unit == "frames"``) or ``delta`` metres of
    reference path (``unit == "m"``). Per pair, ``E = (ref_i⁻¹ ref_j)⁻¹
    (est_i⁻¹ est_j)``; ``trans_errors_m`` holds ‖t(E)‖ and ``rot_errors_deg``
    |θ(E)|.
    """

    delta: float
    unit: str
    count: int
    trans_rmse_m: float
    trans_mean_m: float
    trans_median_m: float
    trans_max_m: float
    rot_rmse_deg: float
    rot_mean_deg: float
    rot_median_deg: float
    rot_max_deg: float
    trans_errors_m: np.ndarray
    rot_errors_deg: np.ndarray

    def to_dict(self) -> dict:
        return {
            k: getattr(self, k)
            for k in (
                "delta", "unit", "count", "trans_rmse_m", "trans_mean_m", "trans_median_m", "trans_max_m",
                "rot_rmse_deg", "rot_mean_deg", "rot_median_deg", "rot_max_deg",
            )
        }

    def to_markdown(self) -> str:
        return (
            f"| RPE over {self.delta:g} {self.unit} ({self.count} pairs) | translation | rotation |\n"
            f"| --- | --- | --- |\n"
            f"| RMSE | {self.trans_rmse_m:.4f} m | {self.rot_rmse_deg:.3f}° |\n"
            f"| mean | {self.trans_mean_m:.4f} m | {self.rot_mean_deg:.3f}° |\n"
            f"| median | {self.trans_median_m:.4f} m | {self.rot_median_deg:.3f}° |\n"
            f"| max | {self.trans_max_m:.4f} m | {self.rot_max_deg:.3f}° |\n"
        )


def relative_pose_error(
    ref_stamps: np.ndarray,
    ref_poses: np.ndarray,
    est_stamps: np.ndarray,
    est_poses: np.ndarray,
    *,
    delta_frames: int | None = None,
    delta_m: float | None = None,
    tolerance_s: float = 1e-3,
) -> RPEResult:
    """RPE between two trajectories associated by stamp.

    Give exactly one of ``delta_frames`` (pair each associated pose with the
    one that many associated poses later) or ``delta_m`` (pair it with the
    first later pose at least that much reference path length further on).
    """
    if (delta_frames is None) == (delta_m is None):
        raise ValueError("give exactly one of delta_frames or delta_m")
    _, ref, est, _ = _associated(ref_stamps, ref_poses, est_stamps, est_poses, tolerance_s)
    n = len(ref)
    if delta_frames is not None:
        if int(delta_frames) != delta_frames or delta_frames < 1:
            raise ValueError(f"delta_frames must be a positive integer, got {delta_frames}")
        i = np.arange(max(n - int(delta_frames), 0))
        j = i + int(delta_frames)
        delta, unit = float(delta_frames), "frames"
    else:
        if not (delta_m > 0 and math.isfinite(delta_m)):
            raise ValueError(f"delta_m must be a positive distance in metres, got {delta_m}")
        path = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(ref[:, :2], axis=0).T))))
        j_all = np.searchsorted(path, path + delta_m, side="left")
        i = np.flatnonzero(j_all < n)
        j = j_all[i]
        delta, unit = float(delta_m), "m"
    if len(i) == 0:
        raise ValueError(f"no pose pair is {delta:g} {unit} apart among the {n} associated poses")
    E = relative_poses(relative_poses(ref[i], ref[j]), relative_poses(est[i], est[j]))
    t = np.hypot(E[:, 0], E[:, 1])
    r = np.degrees(np.abs(E[:, 2]))
    return RPEResult(
        delta=delta,
        unit=unit,
        count=len(t),
        trans_rmse_m=float(np.sqrt(np.mean(t**2))),
        trans_mean_m=float(np.mean(t)),
        trans_median_m=float(np.median(t)),
        trans_max_m=float(np.max(t)),
        rot_rmse_deg=float(np.sqrt(np.mean(r**2))),
        rot_mean_deg=float(np.mean(r)),
        rot_median_deg=float(np.median(r)),
        rot_max_deg=float(np.max(r)),
        trans_errors_m=readonly(t),
        rot_errors_deg=readonly(r),
    )
