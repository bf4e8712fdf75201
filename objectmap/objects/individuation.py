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

Tracking feeds individuation
----------------------------
The paper's future work names "using tracking to aid in individuation"; on
a real robot it decides whether people are seen at all. Two extensions, each
a switch of :class:`~objectmap.config.IndividuationConfig`:

*Claims.* A confirmed mover hands in a :class:`~objectmap.types.Claim`
before the scan: its centre predicted to the scan's stamp and a gate (its
extent plus a margin). It gets the readings within the gate, whatever their
label: a person who stops, or walks on floor the grid never saw free, stays
individuated. The claim is bounded, so a mover cannot swallow a wall or a
neighbour: readings on cells the grid holds occupied (more hit than free
evidence) are never claimed unless they are dynamic; a reading lying nearer
another tracker's last snapshot than the mover's predicted extent is left to
that tracker; a δ_I-cluster of claimable readings that reaches outside every
gate (but for readings another tracker explains) is not claimed at all (a
wall turned dynamic); of the readings in the gate only the δ_I-connected
part reaching deepest into the predicted extent is kept; and a claim needs
``min_points`` readings on a surface. Where two movers' gates overlap, each
reading goes to the mover whose extent it lies deepest in, which separates
people walking side by side. What is left within δ_I of a claimed reading
(a leg the gate missed) is one δ_I-cluster with the claim and makes no
snapshot of its own, unless another tracker's last snapshot explains it: a
mover's fragments would otherwise start a second tracker on the same person.

*First sight.* A person walking away from the robot walks on floor that lay
in their own shadow; one coming towards it walks on floor seen free only a
few times, not enough to turn transient. Their readings land on cells the
grid does not hold occupied, and none is dynamic. Such readings, where they
lie on a surface (a lone return is a leaf or a mixed pixel), are clustered
with the dynamic ones; a cluster without a dynamic reading is a snapshot
only when it is alone (no other reading within δ_I), stands in front of what
lies behind it (the beams on either side reach farther by a jump, or return
nothing) and is no wider than a person-sized radius, so a wall coming into
view is not one. Its readings turn dynamic once its tracker shows motion
(:mod:`objectmap.objects.tracking`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from objectmap.config import IndividuationConfig
from objectmap.types import Claim, LocalizedScan, PoseQuality, ReadingLabel, Snapshot, surface_joins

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
    # Each component's label is its smallest (first) point, so sorting the labels numbers the components
    # in the order of their first points.
    _, numbered = np.unique(_components(n, pairs), return_inverse=True)
    return numbered.astype(np.int64).reshape(-1)


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected components of the graph on 0..n−1 with edges ``pairs`` (E, 2): each node labelled with
    the smallest node of its component. Label propagation with pointer jumping, all in numpy: a scan has
    a few hundred readings, and scipy's sparse graph costs more to build than this to run."""
    label = np.arange(n)
    if len(pairs) == 0:
        return label
    i, j = pairs[:, 0], pairs[:, 1]
    while True:
        low = np.minimum(label[i], label[j])
        new = label.copy()
        np.minimum.at(new, i, low)
        np.minimum.at(new, j, low)
        while True:  # point every node at its label's label until nothing changes
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, label):
            return label
        label = new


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


@dataclass(frozen=True, eq=False)
class Individuated:
    """One scan's snapshots, and each reading's label as individuation left
    it: a reading in a claimed snapshot, or in a cluster with dynamic
    readings, is dynamic (it belongs to an object); a first sight's readings
    keep the grid's label until its tracker shows motion."""

    snapshots: tuple[Snapshot, ...]
    labels: np.ndarray


#: A body shows on at least this many neighbouring beams at nearly one range (Scan.on_surface); scattered returns
#: (leaves, grass, dust) do not.
MIN_SURFACE = 2
#: Beams looked at on either side of a first-sight cluster: one may be a mixed pixel between it and the background.
_FLANK_BEAMS = 2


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
        return self.individuate(scan).snapshots

    def individuate(self, scan: LocalizedScan, claims: Sequence[Claim] = (),
                    others: np.ndarray | None = None) -> Individuated:
        """The claimed snapshots (one per claim that got readings, in claim
        order), then the clusters of the rest, ordered by their first beam.
        ``others`` (M, 2) are the last snapshot points of the live trackers
        that hand in no claim (module doc)."""
        n = len(scan.labels)
        if scan.endpoints.shape != (n, 2) or scan.beams.shape != (n,):
            raise ValueError(
                f"LocalizedScan of scan {scan.scan.index}: endpoints {scan.endpoints.shape}, "
                f"beams {scan.beams.shape} and labels {scan.labels.shape} must describe the same readings"
            )
        labels = np.array(scan.labels, dtype=np.int8)
        if n == 0 or not self.trusts(scan):
            return Individuated((), labels)
        cfg = self.cfg
        dynamic = labels == ReadingLabel.DYNAMIC
        claimable = claimable_readings(scan)
        unheld = claimable & ~dynamic
        # Readings the grid does not hold occupied may make a first sight, if they lie on a surface: a lone
        # return (a leaf, a mixed pixel) on unknown floor is no body.
        free_floor = unheld & scan.scan.on_surface() if cfg.first_sight else np.zeros(n, dtype=bool)
        snapshots: list[Snapshot] = []
        taken = np.zeros(n, dtype=bool)
        known = None  # the other trackers' last snapshot points, for the claims and their fragments
        if cfg.claims and len(claims) > 0:
            if others is not None and len(others):
                known = cKDTree(np.asarray(others, dtype=np.float64).reshape(-1, 2))
            for claim, rows in self._claims(scan, claims, known, claimable):
                taken[rows] = True
                snapshots.append(self._snapshot(scan, rows, claimant=claim.track_id))
        pool = ~taken & (dynamic | free_floor)
        rows = np.flatnonzero(pool)
        if len(rows):
            # Ordered by beam, so that cluster numbering — and hence the
            # snapshot order — is by the smallest beam index in each cluster.
            rows = rows[np.argsort(scan.beams[rows], kind="stable")]
            everything = None  # every reading, for the first sights' isolation test; built when one needs it
            claimed = cKDTree(scan.endpoints[taken]) if taken.any() else None
            for members in _groups(cluster(scan.endpoints[rows], cfg.delta_I_m)):
                part = rows[members]
                if (claimed is not None and _touches(claimed, scan.endpoints[part], cfg.delta_I_m)
                        and (known is None or not _touches(known, scan.endpoints[part], cfg.claim_margin_m))):
                    # Within δ_I of a mover's claimed readings and no other tracker's: one δ_I-cluster with
                    # them, the rest of that mover (a leg its gate missed), not a new object.
                    continue
                if dynamic[part].any():
                    snapshots.append(self._snapshot(scan, part))
                elif self._first_sight(scan, part):
                    if everything is None:
                        everything = cKDTree(scan.endpoints)
                    if _alone(everything, scan.endpoints[part], len(part), cfg.delta_I_m):
                        snapshots.append(self._snapshot(scan, part, first_sight=True))
        for snap in snapshots:
            if not snap.first_sight:  # a first sight is dynamic once its tracker shows it moved (tracking)
                labels[snap.readings] = ReadingLabel.DYNAMIC
        return Individuated(tuple(snapshots), labels)

    # ------------------------------------------------------------ internals
    def _claims(self, scan: LocalizedScan, claims: Sequence[Claim], known: cKDTree | None, claimable: np.ndarray):
        """(claim, reading rows) for every claim that gets readings (module doc); ``known``: the other
        trackers' last snapshot points."""
        rows = np.flatnonzero(claimable)
        if len(rows) == 0:
            return []
        pts = scan.endpoints[rows]
        centres = np.array([c.centre for c in claims], dtype=np.float64).reshape(-1, 2)
        gates = np.array([c.radius for c in claims], dtype=np.float64)
        margin = self.cfg.claim_margin_m
        # How far outside its claimant's predicted extent (gate less the margin) each reading lies, for the
        # claimant it lies deepest in; inf outside every gate.
        d = np.hypot(pts[:, None, 0] - centres[None, :, 0], pts[:, None, 1] - centres[None, :, 1])
        excess = np.where(d <= gates[None, :], d - (gates[None, :] - margin), np.inf)
        owner = np.argmin(excess, axis=1)
        depth = excess[np.arange(len(pts)), owner]
        nearest = np.full(len(pts), np.inf)  # to another tracker's last snapshot
        if known is not None:
            nearest, _ = known.query(pts)
        # A claim takes whole δ_I-clusters of the claimable readings, but for the readings another tracker
        # explains (within the margin of its last snapshot): a cluster that reaches farther, outside every gate,
        # is a wall turned dynamic, and none of it is the mover's. (Readings the grid holds occupied are no part
        # of any claim, so a wall beside a person does not stop it.)
        whole = cluster(pts, self.cfg.delta_I_m)
        inside = np.isfinite(depth)
        stray = ~inside & (nearest > margin)
        ok = inside & (np.bincount(whole, weights=stray, minlength=int(whole.max()) + 1)[whole] == 0)
        ok &= depth < nearest
        out = []
        for k, claim in enumerate(claims):
            mine = np.flatnonzero(ok & (owner == k))
            if len(mine) == 0:
                continue
            if len(mine) > 1:
                # Only the connected part that reaches deepest into the extent: a stray reading at the gate's
                # edge (another object's, clutter) does not pull the snapshot's centre.
                comp = cluster(pts[mine], self.cfg.delta_I_m)
                mine = mine[comp == comp[np.argmin(depth[mine])]]
            mine = rows[mine]
            if len(mine) >= self.cfg.min_points and surface_run(scan.scan, scan.beams[mine]) >= MIN_SURFACE:
                out.append((claim, mine))
        return out

    def _first_sight(self, scan: LocalizedScan, rows: np.ndarray) -> bool:
        """Whether a cluster without dynamic readings is an object seen for the first time (module doc)."""
        cfg = self.cfg
        if len(rows) < cfg.min_points or surface_run(scan.scan, scan.beams[rows]) < MIN_SURFACE:
            return False
        _, radius = snapshot_extent(scan.endpoints[rows])
        if radius > cfg.first_sight_max_radius_m:
            return False
        return self._stands_out(scan, rows)

    def _stands_out(self, scan: LocalizedScan, rows: np.ndarray) -> bool:
        """Whether the readings stand in front of what lies behind them: at either end of their beams one of
        the next beams returns nothing or reaches farther by ``first_sight_flank_jump_m`` (a wall goes on)."""
        raw = scan.scan
        beams = scan.beams[rows]
        ranges = raw.ranges
        n = len(ranges)
        for end, step in ((int(beams.min()), -1), (int(beams.max()), 1)):
            flank = end + step * np.arange(1, _FLANK_BEAMS + 1)
            flank = flank[(flank >= 0) & (flank < n)]
            if len(flank) == 0:
                continue  # the edge of the field of view
            open_ = ~raw.valid[flank] | (ranges[flank] > ranges[end] + self.cfg.first_sight_flank_jump_m)
            if not open_.any():
                return False
        return True

    def _snapshot(self, scan: LocalizedScan, rows: np.ndarray, claimant: int | None = None,
                  first_sight: bool = False) -> Snapshot:
        world = scan.endpoints[rows]
        centre, radius = snapshot_extent(world)
        free = scan.labels[rows] == ReadingLabel.DYNAMIC
        if scan.seen_free is not None:
            free |= scan.seen_free[rows]
        return Snapshot(
            stamp=float(scan.scan.stamp),
            scan_index=scan.scan.index,
            points=world,
            points_sensor=scan.points_sensor(rows),
            centre=centre,
            radius=radius,
            viewpoint=np.array([scan.pose.x, scan.pose.y]),
            key=scan.key,
            relative=scan.relative,
            readings=rows,
            claimant=claimant,
            first_sight=first_sight,
            seen_free=float(free.mean()),
            surface=surface_run(scan.scan, scan.beams[rows]),
            stands_out=True if first_sight else self._stands_out(scan, rows),  # a first sight was judged so
        )


def claimable_readings(scan: LocalizedScan) -> np.ndarray:
    """Per reading, whether it may be a mover's: dynamic, or on a cell the grid does not hold occupied.
    "Held" readings are known structure (without a grid's word, any static reading is)."""
    held = scan.occupied if scan.occupied is not None else scan.labels == ReadingLabel.STATIC
    return ~np.asarray(held, dtype=bool) | (scan.labels == ReadingLabel.DYNAMIC)


def surface_run(scan, beams: np.ndarray) -> int:
    """The longest run of the readings on ``beams`` of ``scan`` that lie on
    one surface (:func:`objectmap.types.surface_joins`)."""
    if len(beams) < 2:
        return len(beams)
    b = np.sort(np.asarray(beams, dtype=np.int64))
    joined = surface_joins(b, scan.ranges[b])
    # Lengths of the runs of True in `joined`, plus one reading each.
    edges = np.flatnonzero(np.diff(np.concatenate(([0], joined.astype(np.int8), [0]))))
    return int((edges[1::2] - edges[::2]).max() + 1) if len(edges) else 1


def nearest_beams(scan: LocalizedScan, points) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """Map points as the scan sees them: (distance from the sensor, index of the beam nearest each one's
    bearing, whether the beams span a full circle, where an index wraps); the index may lie outside the
    beams of a narrower laser. None for a scan without a bearing step or for no points."""
    pts = scan.pose.inverse().transform(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    raw = scan.scan
    n = raw.num_beams
    if n < 2 or len(pts) == 0:
        return None
    step = (raw.angles[-1] - raw.angles[0]) / (n - 1)
    if step == 0:
        return None
    beam = np.rint((np.arctan2(pts[:, 1], pts[:, 0]) - raw.angles[0]) / step).astype(np.int64)
    full = bool(n * abs(step) >= 2 * np.pi - 1e-9)
    if full:
        beam %= n  # a full circle: straight behind is beam 0 as well as beam n
    return np.hypot(pts[:, 0], pts[:, 1]), beam, full


def seen_through(scan: LocalizedScan, points, margin_m: float) -> np.ndarray:
    """Per map point, whether the scan's beam at its bearing returns from at
    least ``margin_m`` beyond it: whatever stood there has left the line of
    sight. A beam that returned nothing says nothing (a dropout looks the
    same as open space), nor does a point outside the field of view."""
    out = np.zeros(len(np.asarray(points).reshape(-1, 2)), dtype=bool)
    found = nearest_beams(scan, points)
    if found is None:
        return out
    dist, beam, _ = found
    raw = scan.scan
    inside = (beam >= 0) & (beam < raw.num_beams)
    b = beam[inside]
    out[inside] = raw.valid[b] & (raw.ranges[b] > dist[inside] + margin_m)
    return out


def _touches(tree: cKDTree, points: np.ndarray, delta: float) -> bool:
    """Whether one of ``points`` lies within δ_I (strict, as ``close``) of a point of ``tree``."""
    d, _ = tree.query(points, distance_upper_bound=delta * (1.0 - _QUERY_SLACK))
    return bool(np.isfinite(d).any())


def _alone(tree: cKDTree, points: np.ndarray, size: int, delta: float) -> bool:
    """Whether no reading but the cluster's own ``size`` lies within δ_I of one of its ``points``: it is a
    whole δ_I-cluster of every reading of the scan (none the grid holds occupied next to it)."""
    near = tree.query_ball_point(points, delta * (1.0 - _QUERY_SLACK), return_sorted=False)
    return len(set().union(*near)) == size


def _groups(labels: np.ndarray) -> list[np.ndarray]:
    """Member indices of each cluster 0..K-1, in cluster order, by one sort."""
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    return np.split(order, bounds)
