"""Individuation: clustering the dynamic readings of one scan into snapshots.

Paper §Individuation. Each range reading whose endpoint falls in a
*transient* grid cell (one that has ever been seen free) is *dynamic*; the
rest of the scan is background and ignored here. Two dynamic endpoints are
close when

    close(x_i, x_j) ≡ ‖x_i − x_j‖ < δ_I          (strict),

and the clusters are the connected components of ``close`` — the
equivalence classes of its transitive closure, so a chain of readings each
within δ_I of the next is one cluster even if its ends are far apart. Each
cluster of a frame is an *object snapshot* S_{i,t}, summarised for tracking
by its centre of mass μ and its radius r, the distance from μ to its
farthest reading.

Endpoints are in the fixed frame of the occupancy grid (the map), so
snapshots of successive scans are directly comparable while the robot moves.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from objectmap.config import IndividuationConfig
from objectmap.types import LocalizedScan, PoseQuality, ReadingLabel, Snapshot

# cKDTree compares squared distances, which can round a pair lying a hair
# under δ away from ``query_pairs``; query slightly wider, then apply the
# strict test on exact distances.
_QUERY_SLACK = 1e-9


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    return pts


def cluster(points, delta: float) -> np.ndarray:
    """Connected components of ``‖x_i − x_j‖ < delta`` over the rows of ``points``.

    Returns an (N,) int array of cluster labels 0..K−1, numbered in order of
    each cluster's first (lowest-index) point, so the numbering is
    deterministic and follows beam order when the points do.
    """
    pts = _as_points(points)
    delta = float(delta)
    if not delta > 0.0:
        raise ValueError(f"delta must be > 0, got {delta!r}")
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(pts).query_pairs(delta * (1.0 + _QUERY_SLACK), output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)
        pairs = pairs[d < delta]
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, raw = connected_components(graph, directed=False)
    # Renumber so that labels follow the first point of each component.
    _, first = np.unique(raw, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[raw]


def snapshot_extent(points) -> tuple[np.ndarray, float]:
    """The paper's ⟨μ, r⟩ of a snapshot: centre of mass and farthest-reading distance."""
    pts = _as_points(points)
    if len(pts) == 0:
        raise ValueError("a snapshot needs at least one point")
    centre = pts.mean(axis=0)
    radius = float(np.sqrt(((pts - centre) ** 2).sum(axis=1).max()))
    return centre, radius


def cluster_extents(points, labels) -> tuple[np.ndarray, np.ndarray]:
    """⟨μ, r⟩ of every cluster at once: (K, 2) centres and (K,) radii.

    The vectorized form of :func:`snapshot_extent` for labels 0..K−1 (as
    :func:`cluster` returns them): sums by ``bincount``, farthest reading by
    ``np.maximum.at``, so a frame with many snapshots costs no Python loop.
    """
    pts = _as_points(points)
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (len(pts),):
        raise ValueError(f"labels must have shape ({len(pts)},), got {labels.shape}")
    k = int(labels.max()) + 1 if len(labels) else 0
    counts = np.bincount(labels, minlength=k).astype(np.float64)
    if np.any(counts == 0):
        raise ValueError("labels must number the clusters 0..K-1 without gaps")
    centres = np.column_stack(
        (np.bincount(labels, pts[:, 0], k) / counts, np.bincount(labels, pts[:, 1], k) / counts)
    )
    d2 = ((pts - centres[labels]) ** 2).sum(axis=1)
    r2 = np.zeros(k)
    np.maximum.at(r2, labels, d2)
    return centres, np.sqrt(r2)


class Individuation:
    """Turns each localized scan into its object snapshots (paper §Individuation)."""

    def __init__(self, cfg: IndividuationConfig) -> None:
        self.cfg = cfg

    def trusts(self, scan: LocalizedScan) -> bool:
        """Whether the scan's readings may count as dynamic evidence: always,
        or with ``pose_aware`` only where SLAM pinned the pose."""
        return not self.cfg.pose_aware or scan.pose_quality == PoseQuality.CONSTRAINED

    def step(self, scan: LocalizedScan) -> tuple[Snapshot, ...]:
        """Snapshots of the scan's dynamic readings, ordered by their first
        beam; none for a scan it does not :meth:`trust <trusts>`."""
        n = len(scan.labels)
        if scan.endpoints.shape != (n, 2) or scan.beams.shape != (n,):
            raise ValueError(
                f"LocalizedScan of scan {scan.scan.index}: endpoints {scan.endpoints.shape}, "
                f"beams {scan.beams.shape} and labels {scan.labels.shape} must describe the same readings"
            )
        dynamic = np.flatnonzero(scan.labels == ReadingLabel.DYNAMIC)
        if len(dynamic) == 0 or not self.trusts(scan):
            return ()
        # Order the readings by beam so that cluster numbering — and hence the
        # snapshot order — is by the smallest beam index in each cluster.
        dynamic = dynamic[np.argsort(scan.beams[dynamic], kind="stable")]
        world = scan.endpoints[dynamic]
        sensor = scan.points_sensor()[dynamic]
        labels = cluster(world, self.cfg.delta_I_m)

        centres, radii = cluster_extents(world, labels)

        # Group rows by label with one sort instead of a mask per cluster.
        order = np.argsort(labels, kind="stable")
        bounds = np.flatnonzero(np.diff(labels[order])) + 1
        viewpoint = np.array([scan.pose.x, scan.pose.y])
        stamp = float(scan.scan.stamp)
        snapshots = []
        for i, rows in enumerate(np.split(order, bounds)):
            snapshots.append(
                Snapshot(
                    stamp=stamp,
                    scan_index=scan.scan.index,
                    points=world[rows],
                    points_sensor=sensor[rows],
                    centre=centres[i],
                    radius=float(radii[i]),
                    viewpoint=viewpoint,
                    key=scan.key,
                    relative=scan.relative,
                )
            )
        return tuple(snapshots)
