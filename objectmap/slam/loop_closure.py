"""Loop closure: recognising a place seen long ago, and proving it.

For each new keyframe ``j`` the loop closer

1. **searches** for older keyframes ``i`` that the robot may be next to.
   Where ``j`` is relative to ``i`` is uncertain by the covariance ``Σ_ij``
   of the relative pose; ``i`` is a candidate if it lies within
   ``clamp(search_sigma · √λ_max(Σ_ij,xy), min_search_radius_m,
   max_search_radius_m)`` of ``j``'s estimate. Keyframes live in a uniform
   grid hash of their positions (:mod:`objectmap.slam.spatial_hash`),
   queried with the disc of ``j``'s own marginal ``Σ_j`` (uncertainty
   relative to the map's anchor, which bounds the relative one in practice); only the nearest few found get the joint
   marginal ``Σ_ij``. A query looks at the cells the disc covers and nothing
   else; a keyframe enters the hash only once it is ``min_keyframe_gap``
   keyframes old, and the hash is rebuilt from fresh estimates only after
   the graph has moved (a closure was applied: ``PoseGraph.revision``).
   A candidate whose relative pose the graph already knows to within
   ``informative_sigma_m`` / ``informative_sigma_deg`` is skipped: on a
   repeated lap the previous closures pin it, another would add nothing
   but cost, and skipping it keeps the per-scan cost flat over many laps.
2. **matches** ``j``'s cloud against the submap of each candidate — the
   clouds of keyframes ``i ± submap_keyframes`` placed with their current
   estimates, in ``i``'s frame, cropped to the box the scan can reach from
   the window (a long-range laser's submap spans 100 m; the raster must
   not) — with a window as wide as ``i``'s search radius and ±30°, starting
   from the graph's current estimate of ``j`` in ``i``'s frame. Prepared
   submaps are cached and rebuilt only when the estimates they were placed
   with have moved or the scan reaches beyond their crop.

   *Budget.* At most ``matches_per_keyframe`` matches run per keyframe, each
   bounded by the matcher's ``max_search_nodes``; candidates beyond it wait
   in a queue, oldest first, and are dropped once their keyframe is too old
   to be verified. The budget is a count, not a clock, so the same log gives
   the same closures on a fast machine and a loaded one.
3. **verifies** (``verification == "consistency"``). One match can be
   fooled by a place that merely looks the same (perceptual aliasing); two
   independent matches that agree are much harder to fool. An accepted
   match ``Z₁ = (i₁ → j₁)`` is held back until another ``Z₂ = (i₂ → j₂)``
   from a different scan ``j₂`` within ``submap_keyframes`` of ``j₁``, into
   the region ``i₂`` within ``submap_keyframes`` of ``i₁``, closes the
   cycle::

       i₁ →Z₁→ j₁ →(graph)→ j₂ →Z₂⁻¹→ i₂ →(graph)→ i₁   ≈ identity

   The two graph legs are short chains of consecutive keyframes, which the
   front end estimates accurately even when the map as a whole has
   drifted. The cycle must close within ``consistency_xy_m`` and
   ``consistency_theta_deg``; then both closures are released (and later
   ones consistent with a released one are released straight away). A
   held match that finds no partner before ``j`` has moved
   ``submap_keyframes`` keyframes on expires.

The back end (:class:`~objectmap.slam.graph.PoseGraph`) adds its own χ²
gates behind this; the caller hands the released constraints to
``PoseGraph.add_loop``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from objectmap.config import LoopClosureConfig
from objectmap.geometry import covariance_in_frame
from objectmap.slam.matching import ReferenceMap, ScanMatcher, voxel_downsample
from objectmap.slam.spatial_hash import GridIndex
from objectmap.types import Pose, wrap_angle

if TYPE_CHECKING:
    from objectmap.slam.graph import PoseGraph

SEARCH_THETA_DEG = 30.0
"""Half-width of the rotation window of a loop-closure match."""

# A submap is placed with estimated poses whose relative errors the match's
# Laplace covariance knows nothing about; like the front end, trust a
# closure less than the fit's curvature alone would say.
MIN_XY_SIGMA_M = 0.02
MIN_THETA_SIGMA_RAD = math.radians(0.5)

# A cached submap is rebuilt when a member keyframe has moved, relative to
# the candidate, by more than this (a fraction of a fine correlative cell).
_SUBMAP_MOVE_TOL_M = 0.01
_SUBMAP_MOVE_TOL_RAD = math.radians(0.2)
_SUBMAP_CACHE_SIZE = 8
# Joint marginals (relative windows) computed per wanted candidate at most.
_RELATIVE_CHECKS_PER_CANDIDATE = 3
# After a failed match, the region of that candidate (± half a submap) is
# not tried again for this many keyframes: the next scan, a few decimetres
# on, would most likely fail the same way, and a failing wide match is the
# most expensive thing the loop closer does.
RETRY_AFTER_KEYFRAMES = 4
# Two degenerate closures verify each other only when blind along the same
# axis (the same corridor, within 30°); otherwise their blind axes span the
# plane and the cycle's position error could not be checked at all.
_SAME_AXIS_COSINE = math.cos(math.radians(30.0))


# ------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class LoopCandidate:
    """A successful match of keyframe ``j`` against the submap of the older
    keyframe ``i``, awaiting verification: ``measured`` is the pose of ``j``
    in ``i``'s frame, ``covariance`` its (3, 3) covariance in the pose's own
    axes (GTSAM's convention, inflated and floored as described above),
    ``score`` the match's inlier fraction and ``initial`` the graph's
    estimate of the same relative pose before matching."""

    i: int
    j: int
    measured: Pose
    covariance: np.ndarray
    score: float
    initial: Pose
    blind: tuple[float, float] | None = None  # a degenerate match: unit vector in i's frame along which it says nothing

    def __post_init__(self) -> None:
        cov = np.array(self.covariance, dtype=np.float64)
        cov.flags.writeable = False
        object.__setattr__(self, "covariance", cov)

    @property
    def degenerate(self) -> bool:
        """The match pins some directions only (``blind`` is the other)."""
        return self.blind is not None


@dataclass(frozen=True, eq=False)
class LoopConstraint:
    """A closure released to the graph: as :class:`LoopCandidate`, plus the
    ``(i, j)`` of the closure that confirmed it (None without verification)."""

    i: int
    j: int
    measured: Pose
    covariance: np.ndarray
    score: float
    verified_with: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        cov = np.array(self.covariance, dtype=np.float64)
        cov.flags.writeable = False
        object.__setattr__(self, "covariance", cov)


@dataclass(frozen=True)
class CandidateSearch:
    """One spatial query: ``within`` are the eligible keyframes inside the
    ``radius_m`` disc of the keyframe's own marginal (nearest first),
    ``candidates`` the ones picked for matching with ``windows_m`` their
    relative search radii, and ``visited`` how many keyframes the hash
    looked at."""

    key: int
    radius_m: float
    within: tuple[int, ...]
    candidates: tuple[int, ...]
    windows_m: tuple[float, ...]
    visited: int


@dataclass
class LoopCloserStats:
    """Running counters, for reports and the bench."""

    searches: int = 0
    visited: int = 0
    matches: int = 0
    accepted: int = 0
    released: int = 0
    inconsistent_pairs: int = 0
    expired: int = 0
    index_rebuilds: int = 0
    submaps_built: int = 0
    skipped_after_failure: int = 0
    uninformative: int = 0  # candidates the graph already knew well enough (informative_sigma_*)
    degenerate: int = 0  # accepted matches that pin some directions only (accept_degenerate)
    deferred: int = 0  # candidate matches carried over to a later keyframe (matches_per_keyframe)
    dropped_stale: int = 0  # carried-over matches whose keyframe grew too old to verify


# ------------------------------------------------------------------ the closer
@dataclass
class _Held:
    """An accepted match in the verification pool."""

    candidate: LoopCandidate
    ord_i: int
    ord_j: int
    released: bool = False


@dataclass
class _Submap:
    reference: ReferenceMap
    members: tuple[int, ...]
    relative: np.ndarray  # (len(members), 3): member poses in the candidate's frame
    box: np.ndarray  # (xmin, ymin, xmax, ymax) in the candidate's frame: the submap's points are cropped to it


@dataclass(frozen=True)
class _Task:
    """A candidate match waiting for its turn (matches_per_keyframe)."""

    i: int
    j: int
    j_ord: int
    window_m: float


# A cropped submap is built this much wider than the scan needs, so the
# next keyframes (a little farther on) can use it too.
_CROP_SLACK_M = 5.0
_CROP_MARGIN_M = 1.0


class LoopCloser:
    """Finds, matches and verifies loop closures (see the module docstring).

    ``add_keyframe`` for every keyframe (thinned cloud in its own sensor
    frame), then ``detect(key, graph)`` after the graph update of a new
    keyframe; it returns the closures to hand to ``PoseGraph.add_loop``.
    """

    def __init__(self, cfg: LoopClosureConfig, matcher: ScanMatcher) -> None:
        self.cfg = cfg
        self.matcher = matcher
        self.stats = LoopCloserStats()
        self._voxel_m = float(getattr(getattr(self.matcher, "cfg", None), "voxel_m", 0.0) or 0.0)
        self._clouds: dict[int, np.ndarray] = {}
        self._order: list[int] = []
        self._ordinal: dict[int, int] = {}
        # Only keyframes old enough to close a loop are indexed; the next
        # ordinal to index and the graph revision the positions come from.
        self._index = GridIndex(self.cfg.min_search_radius_m)
        self._indexed = 0
        self._index_revision: int | None = None
        self._submaps: OrderedDict[int, _Submap] = OrderedDict()
        self._pool: list[_Held] = []
        self._failed: dict[int, int] = {}  # candidate ordinal -> ordinal of the j whose match failed
        self._queue: list[_Task] = []  # candidate matches carried over, oldest first

    # ------------------------------------------------------------ input
    def add_keyframe(self, key: int, points_sensor: np.ndarray, *, thinned: bool = False) -> None:
        """Store keyframe ``key``'s cloud ((N, 2), its own sensor frame),
        thinned to the matcher's voxel size (``thinned``: it already is, as
        :meth:`cloud` gave it for a saved state)."""
        if key in self._ordinal:
            raise ValueError(f"LoopCloser.add_keyframe: keyframe {key} already added")
        pts = np.asarray(points_sensor, dtype=np.float64)
        if pts.size == 0:
            pts = np.empty((0, 2))
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"LoopCloser.add_keyframe({key}): points must be (N, 2), got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError(f"LoopCloser.add_keyframe({key}): points contain NaN or infinite values")
        if self._voxel_m > 0.0 and len(pts) and not thinned:
            pts = voxel_downsample(pts, self._voxel_m)
        else:
            pts = pts.copy()
        pts.flags.writeable = False
        self._ordinal[key] = len(self._order)
        self._order.append(key)
        self._clouds[key] = pts

    def cloud(self, key: int) -> np.ndarray:
        """Keyframe ``key``'s stored cloud (read-only)."""
        return self._clouds[key]

    # ------------------------------------------------------------ search
    def search_radius(self, key: int, graph: PoseGraph, relative_to: int | None = None) -> float:
        """``clamp(search_sigma · √λ_max(Σ_xy), min, max)`` with Σ the marginal
        covariance of ``key`` — or, with ``relative_to=i``, the covariance of
        ``key``'s pose relative to keyframe ``i`` (a joint marginal)."""
        if relative_to is None:
            cov = graph.marginal_covariance(key)
        else:
            cov = graph.relative_covariance(relative_to, key)
        return self._radius(cov)

    def _radius(self, cov: np.ndarray) -> float:
        lam = float(np.linalg.eigvalsh(cov[:2, :2])[-1])
        r = self.cfg.search_sigma * math.sqrt(max(lam, 0.0))
        return float(min(max(r, self.cfg.min_search_radius_m), self.cfg.max_search_radius_m))

    def _known(self, cov: np.ndarray) -> bool:
        """Does the graph already pin this relative pose as well as a closure would?"""
        sxy = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0))
        sth = math.degrees(math.sqrt(max(float(cov[2, 2]), 0.0)))
        return sxy < self.cfg.informative_sigma_m and sth < self.cfg.informative_sigma_deg

    def find_candidates(self, key: int, graph: PoseGraph) -> CandidateSearch:
        """Eligible older keyframes inside ``key``'s search window (step 1).

        The hash is queried with the disc of ``key``'s own marginal — wide
        enough for any keyframe, since uncertainty relative to the map's
        anchor bounds uncertainty relative to anything on the way. Then,
        nearest first, each candidate gets its own window from the
        covariance of ``key`` relative to it (far from the start the
        absolute one can be metres while the drift since the last visit is
        decimetres, and the window is what the match pays for); it is kept
        if it lies inside. At most ``_RELATIVE_CHECKS_PER_CANDIDATE ×
        max_candidates`` joint marginals are computed per call."""
        j_ord = self._require(key)
        self._refresh_index(j_ord, graph)
        radius = self.search_radius(key, graph) + self.cfg.place_radius_m
        here = graph.pose(key)
        found, visited = self._index.query(here.x, here.y, radius)
        # The hash holds the estimates of its last refresh; judge by the current ones.
        dist = {k: graph.pose(k).between(here).translation_norm() for k in found}
        within = sorted((k for k in found if dist[k] <= radius), key=lambda k: (dist[k], k))
        picked: list[int] = []
        windows: list[float] = []
        checks = 0
        self._failed = {i: f for i, f in self._failed.items() if j_ord - f < RETRY_AFTER_KEYFRAMES}
        half = self.cfg.submap_keyframes // 2
        for k in within:
            if len(picked) == self.cfg.max_candidates or checks == _RELATIVE_CHECKS_PER_CANDIDATE * self.cfg.max_candidates:
                break
            # Candidates whose submaps would mostly overlap add no evidence.
            if any(abs(self._ordinal[k] - self._ordinal[p]) <= self.cfg.submap_keyframes for p in picked):
                continue
            if any(abs(self._ordinal[k] - f) <= half for f in self._failed):
                self.stats.skipped_after_failure += 1
                continue
            checks += 1
            cov = graph.relative_covariance(k, key)
            if self._known(cov):
                self.stats.uninformative += 1
                continue
            window = self._radius(cov)
            if dist[k] <= window + self.cfg.place_radius_m:
                picked.append(k)
                windows.append(window)
        self.stats.searches += 1
        self.stats.visited += visited
        return CandidateSearch(key, radius, tuple(within), tuple(picked), tuple(windows), visited)

    def _refresh_index(self, j_ord: int, graph: PoseGraph) -> None:
        if self._index_revision != graph.revision:
            # The graph applied a closure: old positions may be metres off.
            self._index.clear()
            if self._indexed:
                poses = graph.poses()
                for k in self._order[: self._indexed]:
                    p = poses[k]
                    self._index.insert(k, p.x, p.y)
            self._index_revision = graph.revision
            self.stats.index_rebuilds += 1
        newest = j_ord - self.cfg.min_keyframe_gap  # last ordinal old enough for j
        while self._indexed <= newest:
            k = self._order[self._indexed]
            p = graph.pose(k)
            self._index.insert(k, p.x, p.y)
            self._indexed += 1

    # ------------------------------------------------------------ matching
    def _submap(self, i: int, j_ord: int, graph: PoseGraph, need: np.ndarray) -> _Submap | None:
        """Keyframes ``i ± submap_keyframes`` (none within ``min_keyframe_gap``
        of ``j``) in ``i``'s frame, cropped to the box ``need`` (xmin, ymin,
        xmax, ymax) that the scan can reach, prepared for the matcher; cached.

        Cropping bounds the raster by what one scan and its window can touch:
        a long-range laser's submap spans 100 m, and rasterising all of it
        per candidate was the slowest thing SLAM did."""
        i_ord = self._ordinal[i]
        s = self.cfg.submap_keyframes
        hi = min(i_ord + s, j_ord - self.cfg.min_keyframe_gap)
        members = tuple(self._order[max(0, i_ord - s) : hi + 1])
        anchor = graph.pose(i)
        relative = np.array([anchor.between(graph.pose(k)).as_array() for k in members])
        cached = self._submaps.get(i)
        if cached is not None and cached.members == members and _contains(cached.box, need):
            d = relative - cached.relative
            d[:, 2] = wrap_angle(d[:, 2])
            if np.all(np.hypot(d[:, 0], d[:, 1]) <= _SUBMAP_MOVE_TOL_M) and np.all(np.abs(d[:, 2]) <= _SUBMAP_MOVE_TOL_RAD):
                self._submaps.move_to_end(i)
                return cached
        clouds = [Pose.from_array(rel).transform(self._clouds[k]) for k, rel in zip(members, relative) if len(self._clouds[k])]
        if not clouds:
            return None
        box = need + np.array([-_CROP_SLACK_M, -_CROP_SLACK_M, _CROP_SLACK_M, _CROP_SLACK_M])
        points = np.concatenate(clouds)
        points = points[
            (points[:, 0] >= box[0]) & (points[:, 1] >= box[1]) & (points[:, 0] <= box[2]) & (points[:, 1] <= box[3])
        ]
        if not len(points):
            return None
        submap = _Submap(self.matcher.prepare(points), members, relative, box)
        self._submaps[i] = submap
        self._submaps.move_to_end(i)
        while len(self._submaps) > _SUBMAP_CACHE_SIZE:
            self._submaps.popitem(last=False)
        self.stats.submaps_built += 1
        return submap

    def _match(self, i: int, key: int, j_ord: int, radius: float, graph: PoseGraph) -> LoopCandidate | None:
        initial = graph.pose(i).between(graph.pose(key))
        cloud = self._clouds[key]
        cloud = cloud[np.einsum("ij,ij->i", cloud, cloud) <= self.cfg.max_point_range_m**2]
        if len(cloud) < 3:
            return None
        reach = initial.transform(cloud)
        pad = radius + _CROP_MARGIN_M
        need = np.concatenate((reach.min(axis=0) - pad, reach.max(axis=0) + pad))
        submap = self._submap(i, j_ord, graph, need)
        if submap is None:
            return None
        self.stats.matches += 1
        result = self.matcher.match(
            cloud, submap.reference, initial, search_xy_m=radius, search_theta_deg=SEARCH_THETA_DEG,
            max_nodes=self.cfg.max_search_nodes, max_search_points=self.cfg.search_points,
        )  # fmt: skip
        usable = result.success or (self.cfg.accept_degenerate and result.degenerate)
        if not usable or result.score < self.cfg.min_score:
            self._failed[self._ordinal[i]] = j_ord
            return None
        self.stats.accepted += 1
        cov = result.graph_covariance(MIN_XY_SIGMA_M, MIN_THETA_SIGMA_RAD)
        if not result.degenerate:
            return LoopCandidate(i, key, result.pose, cov, result.score, initial)
        # Along the axis the scan cannot see, the search let the pose slide
        # anywhere in its window; the graph's estimate is the better guess
        # there, and the window-wide covariance says the closure adds nothing.
        self.stats.degenerate += 1
        prior = covariance_in_frame(graph.relative_covariance(i, key), initial.theta)
        measured = result.fused_with(initial, prior)
        return LoopCandidate(i, key, measured, cov, result.score, initial, _blind_axis(result.information))

    # ------------------------------------------------------------ detection
    def detect(self, key: int, graph: PoseGraph) -> list[LoopConstraint]:
        """Search, match and verify for keyframe ``key`` (already in ``graph``
        and updated); returns the closures released now, oldest first."""
        j_ord = self._require(key)
        self._expire(j_ord)
        if not len(self._clouds[key]):
            return []
        search = self.find_candidates(key, graph)
        self._queue.extend(_Task(i, key, j_ord, w) for i, w in zip(search.candidates, search.windows_m))
        accepted = [c for c in (self._match(t.i, t.j, t.j_ord, t.window_m, graph) for t in self._due(j_ord)) if c is not None]
        if self.cfg.verification == "none":
            self.stats.released += len(accepted)
            return [LoopConstraint(c.i, c.j, c.measured, c.covariance, c.score) for c in accepted]
        released: list[LoopConstraint] = []
        for c in accepted:
            released.extend(self.verify(c, graph))
        return released

    def _due(self, j_ord: int) -> list[_Task]:
        """The queued matches this keyframe's budget pays for, oldest first.
        A match whose keyframe is older than a submap can no longer be
        verified against a partner (its pool entry would expire): dropped."""
        fresh = [t for t in self._queue if j_ord - t.j_ord <= self.cfg.submap_keyframes]
        self.stats.dropped_stale += len(self._queue) - len(fresh)
        n = self.cfg.matches_per_keyframe
        due, self._queue = fresh[:n], fresh[n:]
        self.stats.deferred += sum(1 for t in self._queue if t.j_ord == j_ord)  # each task counted once
        return due

    @property
    def queued(self) -> int:
        """Candidate matches waiting for a later keyframe's budget."""
        return len(self._queue)

    def verify(self, candidate: LoopCandidate, graph: PoseGraph) -> list[LoopConstraint]:
        """Step 3 for one accepted match: pool it, and release it (with any
        partner still held) if some pooled closure closes the cycle with it."""
        new = _Held(candidate, self._require(candidate.i), self._require(candidate.j))
        window = self.cfg.submap_keyframes
        out: list[LoopConstraint] = []
        for held in self._pool:
            if held.candidate.j == candidate.j:
                continue  # the same scan twice is not independent evidence
            if abs(held.ord_j - new.ord_j) > window or abs(held.ord_i - new.ord_i) > window:
                continue
            if not self.consistent(held.candidate, candidate, graph):
                self.stats.inconsistent_pairs += 1
                continue
            if not held.released:
                held.released = True
                out.append(_constraint(held.candidate, candidate))
            if not new.released:
                new.released = True
                out.append(_constraint(candidate, held.candidate))
        self._pool.append(new)
        self.stats.released += len(out)
        out.sort(key=lambda c: (self._ordinal[c.j], self._ordinal[c.i]))
        return out

    def consistent(self, a: LoopCandidate, b: LoopCandidate, graph: PoseGraph) -> bool:
        """Does the cycle i₁ →Z₁→ j₁ → j₂ →Z₂⁻¹→ i₂ → i₁ close (see the module docstring)?

        A degenerate closure's position along its blind axis is the graph's
        own guess, so the cycle's error along that axis proves nothing: it is
        left out, and the closures must agree along the axes they pin."""
        err = cycle_error(a, b, graph)
        e = np.array([err.x, err.y])
        axes = []
        if a.blind is not None:
            axes.append(np.array(a.blind))  # Z_a's translation is in i₁'s frame, as the error is
        if b.blind is not None:
            t = graph.pose(a.i).between(graph.pose(b.i)).theta  # Z_b's is in i₂'s
            c, s = math.cos(t), math.sin(t)
            axes.append(np.array([c * b.blind[0] - s * b.blind[1], s * b.blind[0] + c * b.blind[1]]))
        if len(axes) == 2 and abs(float(axes[0] @ axes[1])) < _SAME_AXIS_COSINE:
            return False  # blind along two different axes: nothing left to check the position by
        if axes:
            e = e - (e @ axes[0]) * axes[0]
        return float(np.hypot(e[0], e[1])) <= self.cfg.consistency_xy_m and abs(err.theta) <= math.radians(
            self.cfg.consistency_theta_deg
        )

    def pending(self) -> tuple[LoopCandidate, ...]:
        """Accepted matches still waiting for a partner."""
        return tuple(h.candidate for h in self._pool if not h.released)

    def _expire(self, j_ord: int) -> None:
        keep = []
        for held in self._pool:
            if j_ord - held.ord_j > self.cfg.submap_keyframes:
                if not held.released:
                    self.stats.expired += 1
            else:
                keep.append(held)
        self._pool = keep

    def _require(self, key: int) -> int:
        try:
            return self._ordinal[key]
        except KeyError:
            raise KeyError(f"LoopCloser: keyframe {key} was never added (call add_keyframe first)") from None

    @property
    def num_keyframes(self) -> int:
        return len(self._order)


# ------------------------------------------------------------------ helpers
def _contains(outer: np.ndarray, inner: np.ndarray) -> bool:
    return bool(outer[0] <= inner[0] and outer[1] <= inner[1] and outer[2] >= inner[2] and outer[3] >= inner[3])


def _blind_axis(information: np.ndarray) -> tuple[float, float]:
    """The unit direction (x, y) the match's translational information pins least."""
    _, vectors = np.linalg.eigh(information[:2, :2])
    u = vectors[:, 0]
    return float(u[0]), float(u[1])


def cycle_error(a: LoopCandidate, b: LoopCandidate, graph: PoseGraph) -> Pose:
    """``Z_a ∘ (X(j_a)⁻¹ X(j_b)) ∘ Z_b⁻¹ ∘ (X(i_b)⁻¹ X(i_a))``: identity when
    closures ``a`` and ``b`` agree with each other and with the graph's
    local chains."""
    chain_j = graph.pose(a.j).between(graph.pose(b.j))
    chain_i = graph.pose(b.i).between(graph.pose(a.i))
    return a.measured.compose(chain_j).compose(b.measured.inverse()).compose(chain_i)


def _constraint(c: LoopCandidate, partner: LoopCandidate) -> LoopConstraint:
    return LoopConstraint(c.i, c.j, c.measured, c.covariance, c.score, (partner.i, partner.j))
