"""Plane geometry shared by the stages: one tested copy of each helper.

* :func:`as_points` – validate an (n, 2) array of x, y in metres;
* :func:`readonly` – a read-only array (what the frozen dataclasses hold);
* :func:`interpolate_pose` – the pose between two timed poses;
* :func:`covariance_in_frame` – a pose covariance turned from the pose's own
  axes into those of the frame the pose is expressed in;
* :func:`pca_normals` – surface normals of a laser outline and whether each
  neighbourhood is line-like;
* :func:`icp_point_to_line` – 2D point-to-line ICP with its covariance.

Everything is vectorized numpy / scipy except the ICP iterations, which are
compiled (numba): ICP aligns snapshots of tens of points thousands of times
a run, and numpy's per-call overhead was most of its cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from objectmap.compiled import njit_cached

# interpolate_pose lives with Pose, so that reading a log needs neither SciPy nor numba
from objectmap.types import Pose, interpolate_pose, wrap_angle  # noqa: F401 - part of this module's interface

# ICP: correspondences within ICP_GATE_EPSILONS·ε count (wide, then narrow);
# a result needs this many inliers and this much overlap to be usable.
ICP_ITERATIONS = 12
ICP_GATE_EPSILONS = (2.0, 1.0)
ICP_MIN_INLIERS = 6
ICP_MIN_OVERLAP = 0.3
# A step this small has converged: a tenth of a millimetre is far below the
# range noise, and stopping there saves about half the iterations.
ICP_CONVERGED_M = 1e-4
ICP_CONVERGED_RAD = 1e-4
# Laser residuals of neighbouring beams are correlated, so the textbook
# covariance σ²(JᵀJ)⁻¹ is inflated (on σ) by this factor.
ICP_SIGMA_INFLATION = 3.0
ICP_SIGMA_FLOOR_M = 0.003
# A neighbourhood is line-like when its eigenvalue ratio is at most this.
MAX_EIGEN_RATIO = 0.1


# ------------------------------------------------------------ validation
def as_points(a, name: str = "points") -> np.ndarray:
    """`a` as a float64 (n, 2) array of finite x, y, or a ValueError naming `name`.

    Any empty input (``[]``, ``np.empty(0)``) is the empty set of points.
    """
    p = np.asarray(a, dtype=np.float64)
    if p.size == 0:
        return p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected an (n, 2) array of points, got shape {p.shape}")
    if not np.isfinite(p).all():
        bad = int((~np.isfinite(p).all(axis=1)).sum())
        raise ValueError(f"{name}: contains non-finite coordinates ({bad} of {len(p)} rows)")
    return p


def readonly(a, dtype=np.float64, *, copy: bool = True) -> np.ndarray:
    """`a` as a read-only array of `dtype` (None: keep its dtype).

    With ``copy=False`` an array that already has that dtype is frozen in
    place rather than copied: for freshly built arrays nobody else holds.
    """
    out = np.array(a, dtype=dtype) if copy else np.asarray(a, dtype=dtype)
    out.flags.writeable = False
    return out


# --------------------------------------------------------------- normals
def covariance_in_frame(cov_local: np.ndarray, theta: float) -> np.ndarray:
    """(3, 3) covariance of (x, y, θ) in a pose's own axes (GTSAM's tangent)
    expressed in the axes of the frame the pose lives in, for a pose of
    heading ``theta``: ``R Σ Rᵀ`` with ``R = diag(R(θ), 1)``."""
    c, s = math.cos(theta), math.sin(theta)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r @ cov_local @ r.T


def pca_normals(points: np.ndarray, tree: cKDTree | None = None, k: int = 5, *, radius: float = math.inf,
                max_eigen_ratio: float = MAX_EIGEN_RATIO, min_neighbours: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a laser outline by PCA of each point's k nearest
    neighbours (those within `radius`), and whether the neighbourhood is line-like.

    For the 2×2 scatter matrix C of the neighbours, the major axis lies at
    φ = ½·atan2(2C_xy, C_xx − C_yy) and the normal is perpendicular to it.
    The eigenvalues ½(tr C ± √((C_xx − C_yy)² + 4C_xy²)) say how line-like it
    is: where they are alike (a corner, a blob of noise) there is no surface
    direction, and a point with fewer than `min_neighbours` neighbours
    (itself included) is not line-like either.
    """
    pts = as_points(points)
    n = len(pts)
    if n < max(min_neighbours, 3):
        return np.zeros((n, 2)), np.zeros(n, dtype=bool)
    tree = tree if tree is not None else cKDTree(pts)
    kk = min(k, n)
    dist, idx = tree.query(pts, k=kk, distance_upper_bound=radius)
    dist, idx = dist.reshape(n, kk), idx.reshape(n, kk)
    if math.isinf(radius):
        nb = pts[idx]
        x = nb - nb.mean(axis=1, keepdims=True)
        cnt = np.full(n, kk)
    else:
        # Neighbours beyond the radius come back as index n: weight them out.
        w = np.isfinite(dist).astype(np.float64)
        nb = pts[np.where(idx < n, idx, 0)]
        cnt = w.sum(axis=1)
        x = (nb - ((nb * w[..., None]).sum(axis=1) / cnt[:, None])[:, None, :]) * w[..., None]
    # Scatter (not covariance): the angle and the eigenvalue ratio do not need the 1/count.
    cxx, cyy, cxy = (x[..., 0] ** 2).sum(1), (x[..., 1] ** 2).sum(1), (x[..., 0] * x[..., 1]).sum(1)
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.column_stack((-np.sin(phi), np.cos(phi)))
    half_tr, root = 0.5 * (cxx + cyy), np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2)
    lam_max, lam_min = half_tr + root, half_tr - root
    linear = (cnt >= min_neighbours) & (lam_max > 0) & (lam_min <= max_eigen_ratio * lam_max)
    return normals, linear


# ------------------------------------------------------------------- ICP
@dataclass(frozen=True, eq=False)
class IcpResult:
    """A rigid map-frame correction T (p ↦ R p + t) taking source onto target.

    ``covariance`` is that of the small motion (δx, δy, δθ) about the
    inlier ``centroid`` (map-aligned axes), GTSAM's Pose2 tangent order.
    ``overlap`` is the fraction of source points with a target point within ε.
    """

    correction: Pose
    inliers: int
    overlap: float
    rms_m: float
    centroid: np.ndarray
    covariance: np.ndarray

    @property
    def ok(self) -> bool:
        return self.inliers >= ICP_MIN_INLIERS and self.overlap >= ICP_MIN_OVERLAP


def icp_point_to_line(source: np.ndarray, target: np.ndarray, epsilon_m: float,
                      target_tree: cKDTree | None = None,
                      target_normals: tuple[np.ndarray, np.ndarray] | None = None,
                      iterations: int = ICP_ITERATIONS) -> IcpResult:
    """Point-to-line ICP in 2D (Gauss–Newton on the distance to the target's
    local tangent line).

    Each iteration pairs every moved source point p with its nearest target
    point q within a gate (2ε until the steps converge or half the iterations
    are spent, then ε), and linearises the residual r = n·(p − q) in a small
    motion (δx, δy, δθ) about the centroid c: ∂r/∂ξ = (n_x, n_y, n·perp(p − c)).
    Solving JᵀJ ξ = −Jᵀr moves the points along the normals only, so a
    surface can slide along itself — and JᵀJ says so: its inverse (scaled by
    the residual variance) is the covariance, large along any direction the
    overlap does not pin down (a single straight face). A very weak prior
    (1 m, 1 rad) keeps it invertible. Only line-like target points (see
    :func:`pca_normals`) take part.
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    if not epsilon_m > 0:
        raise ValueError(f"icp_point_to_line: epsilon_m must be > 0, got {epsilon_m}")
    if target_normals is None:
        target_normals = pca_normals(tgt, target_tree if target_tree is not None else cKDTree(tgt))
    normals, linear = target_normals
    # A miss comes back as index m: one extra "not line-like" slot makes the
    # gate and the line test a single lookup.
    usable = np.append(linear, False)
    offset = np.append(np.einsum("ij,ij->i", normals, tgt), 0.0)
    nrm_ext = np.vstack((normals, np.zeros((1, 2))))
    # One compiled variant: numba types a read-only array (snapshots hold them) apart from a writable one.
    src, tgt = (np.require(x, np.float64, ["C", "W"]) for x in (src, tgt))
    R, t, near_fraction, J, r, c = _icp_iterate(
        src, tgt, nrm_ext, usable, offset, ICP_GATE_EPSILONS[0] * epsilon_m, ICP_GATE_EPSILONS[1] * epsilon_m,
        iterations, ICP_CONVERGED_RAD, ICP_CONVERGED_M,
    )  # fmt: skip
    n = len(r)
    var = max(float(r @ r) / max(n - 3, 1), ICP_SIGMA_FLOOR_M**2) if n else 1.0
    info = J.T @ J / var + np.eye(3)  # + the weak (1 m, 1 rad) prior
    cov = ICP_SIGMA_INFLATION**2 * np.linalg.inv(info)
    rms = float(np.sqrt(np.mean(r**2))) if n else float("inf")
    corr = Pose(float(t[0]), float(t[1]), math.atan2(R[1, 0], R[0, 0]))
    return IcpResult(corr, n, near_fraction, rms, c, cov)


@njit_cached(nogil=True)
def _icp_pairs(src, tgt, nrm_ext, usable, offset, R, t, gate):
    """Move the source by (R, t), pair each point with its nearest target
    point if nearer than ``gate`` and keep the pairs whose target is
    line-like: the Jacobian rows about their centroid, the residuals, the
    centroid and the fraction of points with any target within the gate.
    Brute force: snapshots hold tens of points, and a compiled double loop
    beats a KD-tree query's call overhead by far."""
    n, m = src.shape[0], tgt.shape[0]
    moved = np.empty((n, 2))
    j = np.empty(n, dtype=np.int64)
    near = 0
    for i in range(n):
        x = R[0, 0] * src[i, 0] + R[0, 1] * src[i, 1] + t[0]
        y = R[1, 0] * src[i, 0] + R[1, 1] * src[i, 1] + t[1]
        moved[i, 0], moved[i, 1] = x, y
        best, arg = gate * gate, m
        for k in range(m):
            dx, dy = tgt[k, 0] - x, tgt[k, 1] - y
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, arg = d2, k
        j[i] = arg
        if arg < m:
            near += 1
    keep = np.zeros(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        if usable[j[i]]:
            keep[i] = True
            count += 1
    c = np.zeros(2)
    if count:
        for i in range(n):
            if keep[i]:
                c += moved[i]
        c /= count
    elif n:
        for i in range(n):
            c += moved[i]
        c /= n
    J = np.empty((count, 3))
    r = np.empty(count)
    q = 0
    for i in range(n):
        if keep[i]:
            nx, ny = nrm_ext[j[i], 0], nrm_ext[j[i], 1]
            px, py = moved[i, 0], moved[i, 1]
            J[q, 0], J[q, 1] = nx, ny
            J[q, 2] = ny * (px - c[0]) - nx * (py - c[1])
            r[q] = nx * px + ny * py - offset[j[i]]
            q += 1
    return J, r, c, near / n if n else 0.0


@njit_cached(nogil=True)
def _icp_iterate(src, tgt, nrm_ext, usable, offset, gate_wide, gate_narrow, iterations, conv_rad, conv_m):
    """The iterations of :func:`icp_point_to_line`: Gauss–Newton steps about
    the pairs' centroid, the wide gate until a step converges (or half the
    iterations are spent), then the narrow one; the final pairing is at the
    narrow gate."""
    R = np.eye(2)
    t = np.zeros(2)
    phase_end = max(1, iterations // 2)
    for it in range(iterations):
        J, r, c, _ = _icp_pairs(src, tgt, nrm_ext, usable, offset, R, t, gate_wide if it < phase_end else gate_narrow)
        if r.shape[0] < 3:
            break
        xi = -np.linalg.solve(J.T @ J + 1e-9 * np.eye(3), J.T @ r)
        ct, st = math.cos(xi[2]), math.sin(xi[2])
        dR = np.array([[ct, -st], [st, ct]])
        dt = c + xi[:2] - dR @ c  # p -> dR (p - c) + c + delta
        R, t = dR @ R, dR @ t + dt
        if abs(xi[2]) < conv_rad and math.hypot(xi[0], xi[1]) < conv_m:
            if it >= phase_end:
                break
            phase_end = it + 1  # converged within the wide gate: go on with the narrow one
    J, r, c, near = _icp_pairs(src, tgt, nrm_ext, usable, offset, R, t, gate_narrow)
    return R, t, near, J, r, c


def warm_up() -> None:
    """Load (or compile) the ICP kernels now, so the first scan that aligns a
    snapshot does not pay for it (about 0.4 s from numba's cache)."""
    line = np.column_stack((np.linspace(0.0, 1.0, 8), np.zeros(8)))
    icp_point_to_line(line, line + (0.0, 0.01), 0.1)
