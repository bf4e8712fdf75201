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
be extended. Two missing frames are tolerated, the third ends it (or, with
``missing_seconds_tolerated``, as many as that time spans at the log's frame
rate when that is more: a dropout lasts a duration, not a number of frames);
large unexplained snapshots start new trackers, small ones are noise.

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
that lies partly on a surface and stands in front of what lies behind it
(``Snapshot.stands_out``: a patch of a longer wall turned transient grows
along the wall and "moves"), and a merged snapshot teaches the mover model
nothing. Two movers whose predicted centres fall within one body hand in
one claim, the older one's. Of a mover that missed the scan and that no
reading the grid does not hold shows, the scan reports nothing
(``report_hidden_movers``): annotators, and the simulations' truth, mark the
people a scan sees.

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

from objectmap.config import ShapeConfig, TrackingConfig
from objectmap.objects.tracking.movers import MOTION_EVIDENCE, SEE_THROUGH_M, MoverModel
from objectmap.objects.tracking.succession import Succession, d_S, dS_matrix, unique_clear_successors
from objectmap.objects.tracking.trackers import TRACKERS, KalmanGatedTracking, UniqueClearSuccessorTracking
from objectmap.objects.tracking.tracks import EndReason, FinishedTrack, Tracking


def make_tracking(cfg: TrackingConfig, shape: ShapeConfig | None = None) -> Tracking:
    """The tracker named by ``cfg.tracker``; ``shape`` gives ε and δ_M of the
    displaced-snapshot moving test (defaults when None)."""
    try:
        cls = TRACKERS[cfg.tracker]
    except KeyError:
        raise ValueError(f"tracking.tracker: unknown tracker {cfg.tracker!r}; expected one of {sorted(TRACKERS)}") from None
    return cls(cfg, shape)
