"""Tracking: following object snapshots from frame to frame.

Paper §Tracking. A snapshot S has a location and extent ⟨μ, r⟩ and two
snapshots differ by

    d_S(S_i, S_j) = ‖μ_i − μ_j‖ + |r_i − r_j|,

which sees both a move of the centre and a change of size (a pedestrian's
snapshot changes in both). S_{t'} is the *unique clear successor* (u.c.s.)
of S_t when

    d_S(S_t, S_{t'}) < δ_T   and   ∀ S_{t''} ≠ S_{t'}:  d_S(S_t, S_{t''}) > d_S(S_t, S_{t'}) + δ_R,

i.e. it is close enough, and every other snapshot of that frame is farther by
a clear margin. A tracker T_k is a chain of snapshots, one per frame at most,
each the u.c.s. of the one before; its domain ends where the relation cannot
be extended. Two missing frames are tolerated, the third ends it; large
unexplained snapshots start new trackers, small ones are noise.

How the rules give the paper's merge and split behaviour
---------------------------------------------------------
Per frame, every live tracker looks for the u.c.s. of its last snapshot
among the new snapshots (all pairs at once: one ``dS_matrix``). Three
outcomes are possible:

* **clear** — a u.c.s. exists. The tracker claims it.
* **none** — nothing is within δ_T. The tracker *misses* the frame: it keeps
  its last snapshot (the next frame is compared against it, "object
  permanence") and ends after more than ``missing_frames_tolerated``
  consecutive misses.
* **ambiguous** — the nearest snapshot is within δ_T but a rival is not
  clearly farther (within δ_R of it). This is a *split*: the readings the
  tracker followed now form two (or more) snapshots and neither is uniquely
  its continuation, so the relation cannot be extended and the tracker
  **ends** now. Its parts are unexplained, so each large one starts a new
  tracker ("when they separate again, new trackers will be created"). A
  split with a clear winner (one part much nearer in d_S) is not ambiguous:
  the tracker continues on that part and the other part, unexplained,
  starts its own tracker.

A tracker is a function of time with one snapshot per frame, and each
tracker is a distinct identity assumed to *cause* its readings, so one
snapshot cannot continue two trackers. When two trackers claim the same
snapshot, their objects' readings have **merged** into one snapshot: both
trackers end (neither identity can be told apart from the other any more),
and the merged snapshot — unexplained now — starts a new tracker if it is
large. This is how the paper's trackers "lose [individuals] when they get
too close together", and why it says identity across merges and splits
needs more than this tracker. (If the merged snapshot is too different in
size for one of the two, that one simply misses frames and the other
continues on the merged snapshot — the plain u.c.s. rule.)

Snapshots claimed by exactly one tracker are explained; every other
snapshot with at least ``new_track_min_points`` readings starts a tracker,
in snapshot order, with ids 1, 2, 3, … .

Moving
------
A tracker is *moving* when its position now is more than
``moving_displacement_m`` from its position one ``moving_window_s`` ago (the
newest sample at or before that time, or its first sample if it is
younger). The position is the filtered one with ``smoothing.enabled``, else
the last raw centre (unchanged through missed frames). Each tracker keeps
only the samples of one window in a deque.

With ``moving_needs_displaced_snapshot`` the snapshot must have moved too:
d_D(last snapshot, snapshot at that reference sample) > δ_M, the paper's own
test that "the object has moved" (§Image Description; ε and δ_M from the
shape section). A centre also shifts when another part of a still object
comes into view or turns dynamic (a wall segment revealed as the robot drives
past, a cluster that loses or gains a few readings); the new snapshot then
lies mostly on the old one and d_D stays small, while a walking person's
snapshot leaves its old one behind. d_D(new, old) sees only the new points
the old snapshot does not explain, so a cluster that *grows* (more of a still
object turning dynamic as the robot approaches) passes it; with
``displaced_both_ways`` the old snapshot must also be unexplained by the new.

With ``moving_min_straightness`` ρ the displacement must also be at least ρ
times the path the position took within the window, Σ‖p_i − p_{i−1}‖ over
the samples kept: a centre that hops back and forth between two parts of a
still object (readings blinking in and out at range) covers a long path for
the displacement it shows, while a walker's one-second path is nearly
straight. It cannot tell a person who sways on the spot from such clutter,
and a slow walker whose legs merge and split zigzags below it for a while.

Movers
------
A tracker is a *mover* (``TrackObservation.mover``, kind "mover") from its
first moving verdict to its end, standing or not. On real lasers switches
make that verdict harder to earn for clutter: ``mover_min_moving_frames``
moving verdicts in a row, ``mover_min_travel_m`` from where it started, and with ``mover_filter``
its recent snapshots must look like those of trackers that moved far
(:class:`MoverModel`, learned online without labels). Once earned, a mover
survives ``mover_missing_frames_tolerated`` missed frames and, with
``movers_survive_merges``, merges and splits of its legs.

Fed by individuation, feeding it
--------------------------------
Each confirmed mover hands individuation a :class:`~objectmap.types.Claim`
for the next frame (:meth:`_SuccessorTracking.claims`: its position carried
forward at its window velocity, its confirmed extent plus a margin); the
snapshot individuation builds from it (``Snapshot.claimant``) is that
mover's successor and neither successor nor rival for any other tracker.
A tracker born on a first-sight snapshot is not *proven*: it cannot become
a mover until, at a moving verdict, its snapshot stands on floor the grid
saw free (``MOTION_EVIDENCE`` of it) or the scan sees through where it stood
one window ago; until then the world description leaves it out. A verdict
confirms a mover only on a snapshot of ``new_track_min_points`` readings
that lies partly on a surface, and a merged snapshot teaches the mover
model nothing.

Variants
--------
``UniqueClearSuccessorTracking`` ("unique_clear_successor") is the paper's
tracker; with ``smoothing.enabled`` it also runs a constant-velocity Kalman
filter per tracker to report filtered positions and velocities, and with
``smoothing.predict_in_dS`` (an ablation) compares the filter's predicted
centre, not the last raw centre, in d_S. ``KalmanGatedTracking``
("kalman_gated") always compares the prediction and also drops candidates
outside a ``gate_sigma`` Mahalanobis gate on the innovation covariance, so a
fast target is followed past objects near its previous position.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from objectmap.config import ShapeConfig, TrackingConfig
from objectmap.objects.individuation import MIN_SURFACE
from objectmap.objects.shape import d_D as shape_d_D
from objectmap.objects.smoothing import ConstantVelocityFilter, rts_smooth
from objectmap.types import Claim, Snapshot, TrackingStep, TrackObservation


# ------------------------------------------------------------------ formulas
def d_S(a: Snapshot, b: Snapshot) -> float:
    """The paper's snapshot dissimilarity ‖μ_a − μ_b‖ + |r_a − r_b| (metres)."""
    return float(math.hypot(*(np.asarray(a.centre) - np.asarray(b.centre))) + abs(a.radius - b.radius))


def dS_matrix(centres_a, radii_a, centres_b, radii_b) -> np.ndarray:
    """d_S between every snapshot a (rows) and b (columns): shape (K, N)."""
    ca = np.asarray(centres_a, dtype=np.float64).reshape(-1, 2)
    cb = np.asarray(centres_b, dtype=np.float64).reshape(-1, 2)
    ra = np.asarray(radii_a, dtype=np.float64).reshape(-1)
    rb = np.asarray(radii_b, dtype=np.float64).reshape(-1)
    if len(ra) != len(ca) or len(rb) != len(cb):
        raise ValueError(
            f"dS_matrix: {len(ca)} centres_a vs {len(ra)} radii_a, {len(cb)} centres_b vs {len(rb)} radii_b"
        )
    diff = ca[:, None, :] - cb[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1]) + np.abs(ra[:, None] - rb[None, :])


class Succession(enum.IntEnum):
    """What the u.c.s. rule says about one tracker in one frame."""

    CLEAR = 0  # a unique clear successor exists
    NONE = 1  # nothing within δ_T: a missed frame
    AMBIGUOUS = 2  # nearest within δ_T but a rival within δ_R: a split


def unique_clear_successors(D, delta_T_m: float, delta_R_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Apply the u.c.s. rule to each row of a (K, N) d_S matrix.

    Entries may be +inf for candidates ruled out beforehand (outside a gate);
    they are neither successors nor rivals. Returns ``best`` (K,), the
    column of each row's nearest candidate (meaningful where the status is
    not NONE), and ``status`` (K,) of :class:`Succession` codes.
    """
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2:
        raise ValueError(f"D must be a (K, N) matrix, got shape {D.shape}")
    K, N = D.shape
    status = np.full(K, Succession.NONE, dtype=np.int8)
    if N == 0 or K == 0:
        return np.zeros(K, dtype=np.int64), status
    best = np.argmin(D, axis=1)
    d1 = D[np.arange(K), best]
    if N >= 2:
        d2 = np.partition(D, 1, axis=1)[:, 1]  # a tie with d1 shows up here as d2 == d1
    else:
        d2 = np.full(K, np.inf)
    near = d1 < delta_T_m
    clear = d2 > d1 + delta_R_m
    status[near & clear] = Succession.CLEAR
    status[near & ~clear] = Succession.AMBIGUOUS
    return best, status


# ------------------------------------------------------------------- results
class EndReason(str, enum.Enum):
    MISSED = "missed"  # more than missing_frames_tolerated frames without a successor
    MERGE = "merge"  # its successor was claimed by another tracker too
    SPLIT = "split"  # two successors not clearly separated
    CLOSED = "closed"  # still live when tracking was closed (end of the log)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FinishedTrack:
    """The whole history of one ended tracker, frame by frame.

    Frame ``i`` is ``stamps[i]``/``scan_indices[i]``; ``snapshots[i]`` is
    T_k(t_i) or None for a tolerated missing frame. The history runs from the
    starting snapshot to the last snapshot (trailing misses are dropped: the
    tracker's domain ended there). ``filtered`` holds the online Kalman
    states [x, y, vx, vy] (None without a filter) and ``smoothed`` the
    offline RTS-smoothed ones (with ``smoothing.enabled`` and
    ``rts_offline``).
    """

    track_id: int
    stamps: np.ndarray
    scan_indices: np.ndarray
    snapshots: tuple[Snapshot | None, ...]
    moving: np.ndarray
    filtered: np.ndarray | None
    smoothed: np.ndarray | None
    end_reason: EndReason
    end_stamp: float

    @property
    def centres(self) -> np.ndarray:
        """(n, 2) raw snapshot centres, NaN rows for missed frames."""
        out = np.full((len(self.snapshots), 2), np.nan)
        for i, s in enumerate(self.snapshots):
            if s is not None:
                out[i] = s.centre
        return out

    @property
    def num_snapshots(self) -> int:
        return sum(s is not None for s in self.snapshots)

    @property
    def start_stamp(self) -> float:
        return float(self.stamps[0])


class Tracking(Protocol):
    """What the pipeline needs of a tracker, whichever variant."""

    name: str

    def step(self, snapshots: tuple[Snapshot, ...], stamp: float, scan_index: int, hold: bool = False,
             sees_through=None) -> TrackingStep: ...

    def active(self) -> tuple[TrackObservation, ...]: ...

    def claims(self, stamp: float, margin_m: float) -> tuple[Claim, ...]: ...

    def others(self) -> np.ndarray: ...

    def finished(self) -> list[FinishedTrack]: ...

    def close(self) -> tuple[int, ...]: ...


# ------------------------------------------------------------------ trackers
class _Tracker:
    """Mutable state of one live tracker T_k (internal to this module)."""

    __slots__ = (
        "age",
        "features",
        "filter",
        "filter_stamp",
        "h_indices",
        "h_moving",
        "h_snapshots",
        "h_stamps",
        "h_states",
        "id",
        "last",
        "missed",
        "mover",
        "proven",
        "moving",
        "moving_run",
        "speed",
        "start_pos",
        "start_stamp",
        "extent",
        "travel",
        "velocity",
        "window",
    )

    def __init__(self, track_id: int, snapshot: Snapshot, stamp: float, flt: ConstantVelocityFilter | None):
        self.id = track_id
        self.last = snapshot  # T_k at its latest frame with a snapshot
        self.missed = 0  # consecutive missed frames
        self.age = 0  # frames since the tracker started
        self.filter = flt
        self.filter_stamp = stamp
        self.window: deque[tuple[float, np.ndarray, np.ndarray]] = deque()  # (stamp, position, snapshot points)
        self.moving = False
        self.moving_run = 0  # consecutive frames moving, up to now
        self.mover = False  # confirmed mover: stays one until the track ends
        # Born at first sight, a tracker has no evidence of free space around it yet: it may not be
        # confirmed a mover until it has shown some (MOTION_EVIDENCE).
        self.proven = not snapshot.first_sight
        self.extent = 0.0  # a mover's radius when confirmed (median of recent snapshots): what its claims may span
        self.start_stamp = stamp
        self.start_pos: np.ndarray | None = None
        self.travel = 0.0  # farthest distance from start_pos so far
        self.speed = 0.0  # displacement over the moving window / its duration
        self.velocity = np.zeros(2)  # the same as a vector (m/s), what a claim predicts with
        self.features: deque[tuple[float, float]] = deque(maxlen=_FEATURE_HISTORY)
        self.h_stamps: list[float] = []
        self.h_indices: list[int] = []
        self.h_snapshots: list[Snapshot | None] = []
        self.h_moving: list[bool] = []
        self.h_states: list[np.ndarray] = []

    def update_moving(
        self, stamp: float, position: np.ndarray, window_s: float, threshold_m: float,
        displaced: tuple[float, float, bool] | None = None, min_straightness: float = 0.0,
    ) -> None:
        """Moving ⇔ displacement since the newest sample at or before ``stamp − window_s`` exceeds the threshold
        (and, with ``displaced = (ε, δ_M, both_ways)``, d_D(last snapshot, that sample's snapshot) > δ_M, and
        with ``both_ways`` also d_D(that sample's snapshot, last snapshot) > δ_M; and at least
        ``min_straightness`` times the path from that sample to now).

        The deque keeps one sample at or before the window start and the ones
        after it, so it holds about window × frame rate entries; each sample
        keeps the snapshot points current then (the last snapshot's, through
        missed frames), shared with the snapshot, not copied.
        """
        w = self.window
        w.append((stamp, position, self.last.points))
        cutoff = stamp - window_s
        while len(w) >= 2 and w[1][0] <= cutoff:
            w.popleft()
        ref_stamp, ref, ref_points = w[0]
        shift = math.hypot(position[0] - ref[0], position[1] - ref[1])
        self.velocity = (np.asarray(position) - ref) / (stamp - ref_stamp) if stamp > ref_stamp else np.zeros(2)
        self.speed = shift / (stamp - ref_stamp) if stamp > ref_stamp else 0.0
        self.moving = shift > threshold_m
        if self.moving and min_straightness > 0.0:
            xy = np.array([s[1] for s in w])
            path = float(np.hypot(*np.diff(xy, axis=0).T).sum())
            self.moving = shift >= min_straightness * path
        if self.moving and displaced is not None:
            epsilon_m, delta_M, both_ways = displaced
            self.moving = shape_d_D(self.last.points, ref_points, epsilon_m) > delta_M
            if self.moving and both_ways:
                self.moving = shape_d_D(ref_points, self.last.points, epsilon_m) > delta_M

    def record(self, stamp: float, scan_index: int, snapshot: Snapshot | None) -> None:
        self.h_stamps.append(stamp)
        self.h_indices.append(scan_index)
        self.h_snapshots.append(snapshot)
        self.h_moving.append(self.moving)
        if self.filter is not None:
            self.h_states.append(self.filter.state)


_FEATURE_HISTORY = 8  # recent snapshots whose median features the mover filter judges

#: A first-sight tracker has shown motion against free space once this share of its snapshot lies on cells the
#: grid saw free (it walked onto floor seen empty), or of the readings it had one moving window ago the scan now
#: sees through (the floor it stood on is empty now).
MOTION_EVIDENCE = 0.5
#: How far beyond a point a beam must return for the point to be seen through (the grid's free margin).
SEE_THROUGH_M = 0.1


def _features(snapshot: Snapshot) -> tuple[float, float]:
    # Logs: sizes and radii vary multiplicatively with range; 1 cm floors a one-reading snapshot.
    return math.log(max(snapshot.radius, 0.01)), math.log(snapshot.size)


class MoverModel:
    """What movers' snapshots look like, learned online without labels.

    The bootstrap step in the paper's spirit: trackers that have moved far
    (``mover_filter_confident_travel_m``) are movers beyond doubt, and their
    snapshots teach the model, a running mean and variance (Welford) of log
    radius, log number of returns and speed. A tracker that turns moving is
    then confirmed a mover only when the median of its recent snapshots' log
    radius and log returns lies within ``sigma`` standard deviations of the
    learned means and so does its speed, on either side: clutter that
    jitters just past the moving threshold "moves" at a crawl (0.3–0.7 m/s on
    general_tracking_moving_1, where the confident movers walk at
    1.3 ± 0.2 m/s), and a jump is faster than any walk. A mover confirmed
    before the model had learned enough loses the verdict when its shape does
    not fit (its speed is not held against it: people stand). Once
    learned, the model also accepts a young tracker at its first moving
    verdict, where ``mover_min_moving_frames`` asks an unvouched one for
    several in a row. Wall
    patches and clutter that jitter into "moving" are larger, carry more
    returns, or jump or crawl where people walk. Until ``min_samples`` snapshots
    are learned it accepts everything (there is nothing to compare with), and
    so it does until ``min_trackers`` distinct trackers have taught it: one
    walker's mean and spread say nothing of how fast the next one walks.
    """

    def __init__(self, min_samples: int, sigma: float, min_trackers: int = 1) -> None:
        self.min_samples = min_samples
        self.min_trackers = min_trackers
        self.sigma = sigma
        self.n = 0
        self._teachers: set[int] = set()
        self.mean = np.zeros(3)
        self._m2 = np.zeros(3)

    def learn(self, log_radius: float, log_size: float, speed: float, teacher: int = 0) -> None:
        x = np.array([log_radius, log_size, speed])
        if len(self._teachers) < self.min_trackers:  # only their number matters: the set stays small
            self._teachers.add(teacher)
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self._m2 += d * (x - self.mean)

    @property
    def ready(self) -> bool:
        return self.n >= self.min_samples and len(self._teachers) >= self.min_trackers

    @property
    def std(self) -> np.ndarray:
        # A floor keeps a model learned from near-identical snapshots from rejecting everything else.
        return np.maximum(np.sqrt(self._m2 / max(self.n - 1, 1)), (0.1, 0.1, 0.05))

    def accepts(self, features, speed: float | None) -> bool:
        """Whether recent snapshot ``features`` (and ``speed``, m/s; None: shape only) look like a mover's."""
        if not self.ready or not features:
            return True
        z_shape = np.abs(np.median(np.asarray(features), axis=0) - self.mean[:2]) / self.std[:2]
        if not np.all(z_shape <= self.sigma):
            return False
        return speed is None or abs(speed - self.mean[2]) <= self.sigma * self.std[2]


class _SuccessorTracking:
    """The u.c.s. tracker; subclasses choose the reference centre and gating."""

    name = ""
    _gated = False

    def __init__(self, cfg: TrackingConfig, shape: ShapeConfig | None = None) -> None:
        self.cfg = cfg
        shape = shape or ShapeConfig()
        # (ε, δ_M, both ways) of the displaced-snapshot test, or None without it.
        self._displaced = ((shape.epsilon_m, shape.delta_M, cfg.displaced_both_ways)
                           if cfg.moving_needs_displaced_snapshot else None)
        sm = cfg.smoothing
        self._report_filtered = sm.enabled
        self._predicted_reference = self._gated or (sm.enabled and sm.predict_in_dS)
        self._use_filter = sm.enabled or self._predicted_reference
        self._next_id = 1
        self._live: list[_Tracker] = []  # always in id order
        self._finished: list[FinishedTrack] = []
        self._observations: tuple[TrackObservation, ...] = ()
        self._last_stamp = -math.inf
        self._sees_through = None
        self.mover_model = (MoverModel(cfg.mover_filter_min_samples, cfg.mover_filter_sigma, cfg.mover_filter_min_trackers)
                            if cfg.mover_filter else None)

    # ------------------------------------------------------------ interface
    def step(self, snapshots: tuple[Snapshot, ...], stamp: float, scan_index: int, hold: bool = False,
             sees_through=None) -> TrackingStep:
        """Extend every live tracker into this frame and start new ones.

        ``hold``: the frame carries no evidence (its pose is not trusted):
        ``snapshots`` must be empty, every tracker keeps its state without
        counting a miss, and none starts. ``sees_through(points)`` says per
        map point whether this frame's scan sees past it (what a tracker born
        at first sight needs to show it moved; without it, such a tracker
        proves itself only by walking onto floor seen free)."""
        self._sees_through = sees_through
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"tracking step for scan {scan_index}: stamp must be finite, got {stamp!r}")
        if stamp < self._last_stamp:
            raise ValueError(
                f"tracking step for scan {scan_index}: stamp {stamp} is earlier than the previous frame's {self._last_stamp}"
            )
        self._last_stamp = stamp
        snaps = tuple(snapshots)
        for j, s in enumerate(snaps):
            if not isinstance(s, Snapshot):
                raise TypeError(f"tracking step for scan {scan_index}: snapshots[{j}] is {type(s).__name__}, not Snapshot")
        N = len(snaps)
        centres = np.array([s.centre for s in snaps], dtype=np.float64).reshape(N, 2)
        radii = np.array([s.radius for s in snaps], dtype=np.float64)
        if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
            raise ValueError(f"tracking step for scan {scan_index}: a snapshot has a non-finite centre or radius")

        live = self._live
        if self._use_filter:
            for t in live:
                t.filter.predict(stamp - t.filter_stamp)
                t.filter_stamp = stamp
        if hold:
            if N:
                raise ValueError(f"tracking step for scan {scan_index}: a held frame has no snapshots, got {N}")
            for t in live:
                t.age += 1
                self._advance(t, stamp, scan_index, None)
            self._observations = tuple(self._observe(t, None, False) for t in live)
            return TrackingStep(stamp, scan_index, self._observations, ())
        best, status, D = self._successors(live, centres, radii, snaps)

        survive = self.cfg.movers_survive_merges
        mover = np.array([t.mover for t in live], dtype=bool)
        if survive:
            # A mover's split (two legs) continues on the nearer part.
            status = np.where((status == Succession.AMBIGUOUS) & mover, Succession.CLEAR, status)
        clear = status == Succession.CLEAR
        merged = np.zeros(len(live), dtype=bool)
        held = np.zeros(len(live), dtype=bool)  # trackers that lost a merge: a missed frame, not an end
        shared: set[int] = set()
        if N:
            claims = np.bincount(best[clear], minlength=N)
            merged = clear & (claims[best] >= 2)
            shared = set(best[merged].tolist())  # snapshots of merged objects: no one's shape
            if survive and merged.any():
                for j in np.unique(best[merged]):
                    rows = np.flatnonzero(merged & (best == j))
                    movers = rows[mover[rows]]
                    d = np.sort(D[rows, j])
                    if not len(movers) and d[1] > d[0] + self.cfg.delta_R_m:
                        # No mover among them: the u.c.s. rule read backwards, a clear nearest predecessor keeps
                        # its successor and the others miss the frame (a walker passing a stray fragment).
                        winner = rows[np.argmin(D[rows, j])]
                        merged[rows] = False
                        held[rows[rows != winner]] = True
                        shared.discard(int(j))
                        continue
                    if len(movers):
                        winner = movers[np.argmin(D[movers, j])]
                        merged[winner] = False
                        held[movers[movers != winner]] = True
                        merged[movers] = False
        continuing = clear & ~merged & ~held
        explained = np.zeros(N, dtype=bool)
        explained[best[continuing]] = True

        cfg = self.cfg
        survivors: list[_Tracker] = []
        ended: list[int] = []
        assigned: dict[int, Snapshot] = {}
        for k, t in enumerate(live):
            if continuing[k]:
                snap = snaps[best[k]]
                t.last, t.missed = snap, 0
                if t.filter is not None:
                    t.filter.update(snap.centre)
                assigned[t.id] = snap
            elif merged[k]:
                self._end(t, EndReason.MERGE, stamp)
                ended.append(t.id)
                continue
            elif status[k] == Succession.AMBIGUOUS:
                self._end(t, EndReason.SPLIT, stamp)
                ended.append(t.id)
                continue
            else:
                t.missed += 1
                limit = cfg.missing_frames_tolerated
                if t.mover and cfg.mover_missing_frames_tolerated is not None:
                    limit = cfg.mover_missing_frames_tolerated
                if t.missed > limit:
                    self._end(t, EndReason.MISSED, stamp)
                    ended.append(t.id)
                    continue
            t.age += 1
            self._advance(t, stamp, scan_index, assigned.get(t.id), teaches=not (continuing[k] and best[k] in shared))
            survivors.append(t)

        started: set[int] = set()
        for j in np.flatnonzero(~explained):
            snap = snaps[j]
            if snap.size < cfg.new_track_min_points:
                continue  # small unexplained snapshots are noise (paper §Tracking)
            flt = ConstantVelocityFilter(cfg.smoothing, snap.centre) if self._use_filter else None
            t = _Tracker(self._next_id, snap, stamp, flt)
            self._next_id += 1
            self._advance(t, stamp, scan_index, snap)
            assigned[t.id] = snap
            started.add(t.id)
            survivors.append(t)

        self._live = survivors  # ids only grow, so this stays in id order
        self._observations = tuple(
            self._observe(t, assigned.get(t.id), t.id in started) for t in survivors
        )
        return TrackingStep(stamp, scan_index, self._observations, tuple(sorted(ended)))

    def active(self) -> tuple[TrackObservation, ...]:
        """The live trackers after the latest frame."""
        return self._observations

    def claims(self, stamp: float, margin_m: float) -> tuple[Claim, ...]:
        """What each live mover expects of the frame at ``stamp``: its
        position carried there at its velocity, within its extent (its last
        snapshot's radius, at most the radius it had when confirmed) plus
        ``margin_m`` once, and once more per frame it missed."""
        out = []
        for t in self._live:
            if not t.mover:
                continue
            if t.filter is not None:
                v = t.filter.velocity
            else:
                v = t.velocity
            dt = max(float(stamp) - t.h_stamps[-1], 0.0)
            centre = self._position(t) + v * dt
            # The extent it was confirmed with, not its last radius: a claim that grew onto a wall would
            # otherwise grow the next gate by the margin, scan after scan, along the wall.
            out.append(Claim(t.id, centre, min(t.last.radius, t.extent) + margin_m * (1 + t.missed)))
        return tuple(out)

    def others(self) -> np.ndarray:
        """(M, 2) points of the last snapshots of the live trackers that are not movers."""
        pts = [t.last.points for t in self._live if not t.mover]
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    def finished(self) -> list[FinishedTrack]:
        """Every tracker ended so far, in the order they ended."""
        return list(self._finished)

    def close(self) -> tuple[int, ...]:
        """End every live tracker (end of the log); returns their ids."""
        ids = tuple(t.id for t in self._live)
        for t in self._live:
            self._end(t, EndReason.CLOSED, self._last_stamp)
        self._live = []
        self._observations = ()
        return ids

    # ------------------------------------------------------------ internals
    def _successors(self, live: list[_Tracker], centres: np.ndarray, radii: np.ndarray, snaps=()):
        """u.c.s. of every live tracker's last snapshot among this frame's
        snapshots. A snapshot a mover claimed (``Snapshot.claimant``) is that
        mover's successor, and neither successor nor rival for anyone else."""
        K, N = len(live), len(centres)
        if K == 0 or N == 0:
            return np.zeros(K, dtype=np.int64), np.full(K, Succession.NONE, dtype=np.int8), np.zeros((K, N))
        if self._predicted_reference:
            ref = np.array([t.filter.position for t in live])
        else:
            ref = np.array([t.last.centre for t in live])
        D = dS_matrix(ref, [t.last.radius for t in live], centres, radii)
        if self._gated:
            # Squared Mahalanobis distance of every candidate centre from every
            # tracker's prediction, with that tracker's innovation covariance.
            S_inv = np.linalg.inv(np.array([t.filter.innovation_covariance() for t in live]))
            y = centres[None, :, :] - ref[:, None, :]
            m2 = np.einsum("kni,kij,knj->kn", y, S_inv, y)
            D[m2 > self.cfg.gate_sigma**2] = np.inf
        row = {t.id: k for k, t in enumerate(live)}
        claimed = [(row[s.claimant], j) for j, s in enumerate(snaps) if s.claimant is not None and s.claimant in row]
        if not claimed:
            return (*unique_clear_successors(D, self.cfg.delta_T_m, self.cfg.delta_R_m), D)
        rows, cols = np.array(claimed).T
        D = D.copy()
        D[:, cols] = np.inf
        best, status = unique_clear_successors(D, self.cfg.delta_T_m, self.cfg.delta_R_m)
        best[rows], status[rows] = cols, Succession.CLEAR
        D[rows, cols] = 0.0
        return best, status, D

    def _position(self, t: _Tracker) -> np.ndarray:
        return t.filter.position if self._report_filtered else np.asarray(t.last.centre)

    def _advance(self, t: _Tracker, stamp: float, scan_index: int, snapshot: Snapshot | None,
                 teaches: bool = True) -> None:
        """One frame of a tracker: its moving verdict, whether it is a mover, and what it teaches the mover
        model (``teaches``: False when its snapshot is a merge it won, which shows two objects' readings)."""
        cfg = self.cfg
        position = self._position(t)
        if t.start_pos is None:
            t.start_pos = np.array(position, dtype=np.float64)
        t.update_moving(stamp, position, cfg.moving_window_s, cfg.moving_displacement_m, self._displaced,
                        cfg.moving_min_straightness)
        t.moving_run = t.moving_run + 1 if t.moving else 0
        t.travel = max(t.travel, math.hypot(position[0] - t.start_pos[0], position[1] - t.start_pos[1]))
        if snapshot is not None:
            t.features.append(_features(snapshot))
        model = self.mover_model
        # The learned model, once it knows what movers look like, vouches for a young tracker at its first
        # moving verdict; without it (or before it has learned) the verdict must be repeated.
        learned = model is not None and model.ready
        need = 1 if learned else cfg.mover_min_moving_frames
        # A verdict is confirmed on a snapshot with a surface as large as a snapshot that may start a tracker:
        # one or two readings that hop between surfaces, or leaves scattered through a hedge, "move" without
        # anything moving.
        seen = (snapshot is not None and snapshot.size >= cfg.new_track_min_points
                and (snapshot.surface is None or snapshot.surface >= MIN_SURFACE))
        if not t.proven and t.moving and seen:
            t.proven = self._shows_motion(t, snapshot)
        seen &= t.proven
        if t.moving_run >= need and not t.mover and seen and t.travel >= cfg.mover_min_travel_m:
            t.mover = model is None or model.accepts(t.features, t.speed)
            if t.mover:
                t.extent = float(np.exp(np.median([f[0] for f in t.features]))) if t.features else t.last.radius
        elif t.mover and model is not None and snapshot is not None and not model.accepts(t.features, None):
            # Confirmed before the model knew what movers look like (a still object circled early in the log):
            # the verdict is revised by shape alone, so a person who stands keeps it.
            t.mover = False
        if (model is not None and teaches and t.moving and snapshot is not None
                and t.travel >= cfg.mover_filter_confident_travel_m):
            model.learn(*_features(snapshot), t.speed, t.id)
        t.record(stamp, scan_index, snapshot)

    def _shows_motion(self, t: _Tracker, snapshot: Snapshot) -> bool:
        """MOTION_EVIDENCE for a tracker born at first sight: it stands on floor seen free, or has left
        the floor it stood on one window ago (a wall coming into view does neither)."""
        if snapshot.seen_free is None or snapshot.seen_free >= MOTION_EVIDENCE:
            return True
        if self._sees_through is None:
            return False
        before = t.window[0][2]
        return bool(np.mean(self._sees_through(before)) >= MOTION_EVIDENCE)

    def _observe(self, t: _Tracker, snapshot: Snapshot | None, started: bool) -> TrackObservation:
        return TrackObservation(
            track_id=t.id,
            snapshot=snapshot,
            moving=t.moving,
            position=self._position(t),
            velocity=t.filter.velocity if self._report_filtered else None,
            started=started,
            missed=t.missed,
            age=t.age,
            mover=t.mover,
            young=t.h_stamps[-1] - t.start_stamp < self.cfg.moving_window_s,
            proven=t.proven,
        )

    def _end(self, t: _Tracker, reason: EndReason, stamp: float) -> None:
        # The domain of the tracker ends at its last snapshot.
        n = max(i for i, s in enumerate(t.h_snapshots) if s is not None) + 1
        stamps = _readonly(np.array(t.h_stamps[:n], dtype=np.float64))
        filtered = _readonly(np.array(t.h_states[:n])) if t.filter is not None else None
        smoothed = None
        sm = self.cfg.smoothing
        if sm.enabled and sm.rts_offline:
            centres = np.full((n, 2), np.nan)
            for i, s in enumerate(t.h_snapshots[:n]):
                if s is not None:
                    centres[i] = s.centre
            smoothed = _readonly(rts_smooth(stamps, centres, sm))
        self._finished.append(
            FinishedTrack(
                track_id=t.id,
                stamps=stamps,
                scan_indices=_readonly(np.array(t.h_indices[:n], dtype=np.int64)),
                snapshots=tuple(t.h_snapshots[:n]),
                moving=_readonly(np.array(t.h_moving[:n], dtype=bool)),
                filtered=filtered,
                smoothed=smoothed,
                end_reason=reason,
                end_stamp=stamp,
            )
        )


class UniqueClearSuccessorTracking(_SuccessorTracking):
    """The paper's tracker: d_S against each tracker's last snapshot.

    With ``smoothing.predict_in_dS`` the last centre is replaced by the
    Kalman prediction (no gate) — an ablation that needs
    ``smoothing.enabled``.
    """

    name = "unique_clear_successor"

    def __init__(self, cfg: TrackingConfig, shape: ShapeConfig | None = None) -> None:
        if cfg.smoothing.predict_in_dS and not cfg.smoothing.enabled:
            raise ValueError(
                "tracking.smoothing.predict_in_dS needs tracking.smoothing.enabled: "
                "the prediction comes from the Kalman filter"
            )
        super().__init__(cfg, shape)


class KalmanGatedTracking(_SuccessorTracking):
    """u.c.s. on d_S from each tracker's Kalman-predicted centre, gated.

    d_S compares the predicted centre x⁻ (and the last radius) with each
    candidate, and a candidate whose innovation has Mahalanobis distance
    √(yᵀ S⁻¹ y) > ``gate_sigma`` is excluded altogether — it is neither a
    successor nor a rival. A target moving by nearly δ_T per frame is then
    compared where it is expected, not where it was, so a still object next
    to its previous position neither captures nor blocks it. The filter runs
    whether or not ``smoothing.enabled``; that flag only decides whether the
    filtered position is reported.
    """

    name = "kalman_gated"
    _gated = True


TRACKERS: dict[str, type[_SuccessorTracking]] = {
    UniqueClearSuccessorTracking.name: UniqueClearSuccessorTracking,
    KalmanGatedTracking.name: KalmanGatedTracking,
}


def make_tracking(cfg: TrackingConfig, shape: ShapeConfig | None = None) -> Tracking:
    """The tracker named by ``cfg.tracker``; ``shape`` gives ε and δ_M of the
    displaced-snapshot moving test (defaults when None)."""
    try:
        cls = TRACKERS[cfg.tracker]
    except KeyError:
        raise ValueError(f"tracking.tracker: unknown tracker {cfg.tracker!r}; expected one of {sorted(TRACKERS)}") from None
    return cls(cfg, shape)
