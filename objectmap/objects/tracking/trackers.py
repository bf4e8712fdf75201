"""The trackers: one frame of snapshots in, the live trackers extended, ended and started."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from objectmap.config import ShapeConfig, TrackingConfig
from objectmap.objects.individuation import MIN_SURFACE
from objectmap.objects.smoothing import ConstantVelocityFilter, rts_smooth
from objectmap.objects.tracking.movers import MOTION_EVIDENCE, MoverModel, _features
from objectmap.objects.tracking.succession import Succession, dS_matrix, unique_clear_successors
from objectmap.objects.tracking.tracks import EndReason, FinishedTrack, _readonly, _Tracker
from objectmap.types import Claim, Snapshot, TrackingStep, TrackObservation


_PERIOD_FRAMES = 16  # frame periods whose median is the log's frame period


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
        self._periods: deque[float] = deque(maxlen=_PERIOD_FRAMES)  # recent frame periods, s (positive ones)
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
        if math.isfinite(self._last_stamp) and stamp > self._last_stamp:
            self._periods.append(stamp - self._last_stamp)
        self._last_stamp = stamp
        snaps, centres, radii = self._checked_snapshots(snapshots, scan_index)
        N = len(snaps)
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
        status, merged, held, shared = self._settle_merges(live, best, status, D, N)
        continuing = (status == Succession.CLEAR) & ~merged & ~held
        explained = np.zeros(N, dtype=bool)
        explained[best[continuing]] = True

        assigned: dict[int, Snapshot] = {}
        survivors, ended = self._carry_on(live, snaps, best, status, continuing, merged, shared, stamp, scan_index,
                                          assigned)
        started = self._start_new(snaps, explained, stamp, scan_index, assigned, survivors)
        self._live = survivors  # ids only grow, so this stays in id order
        self._observations = tuple(
            self._observe(t, assigned.get(t.id), t.id in started) for t in survivors
        )
        return TrackingStep(stamp, scan_index, self._observations, tuple(sorted(ended)))

    @staticmethod
    def _checked_snapshots(snapshots, scan_index: int) -> tuple[tuple[Snapshot, ...], np.ndarray, np.ndarray]:
        """The frame's snapshots with their (N, 2) centres and (N,) radii, or a clear error for a bad frame."""
        snaps = tuple(snapshots)
        for j, s in enumerate(snaps):
            if not isinstance(s, Snapshot):
                raise TypeError(f"tracking step for scan {scan_index}: snapshots[{j}] is {type(s).__name__}, not Snapshot")
        N = len(snaps)
        centres = np.array([s.centre for s in snaps], dtype=np.float64).reshape(N, 2)
        radii = np.array([s.radius for s in snaps], dtype=np.float64)
        if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
            raise ValueError(f"tracking step for scan {scan_index}: a snapshot has a non-finite centre or radius")
        return snaps, centres, radii

    def _settle_merges(self, live: list[_Tracker], best: np.ndarray, status: np.ndarray, D: np.ndarray, N: int):
        """Who merged: (status, merged, held, shared), ``held`` the trackers that lost a merge (a missed frame,
        not an end) and ``shared`` the snapshots of merged objects (no one's shape)."""
        survive = self.cfg.movers_survive_merges
        mover = np.array([t.mover for t in live], dtype=bool)
        if survive:
            # A mover's split (two legs) continues on the nearer part.
            status = np.where((status == Succession.AMBIGUOUS) & mover, Succession.CLEAR, status)
        clear = status == Succession.CLEAR
        merged = np.zeros(len(live), dtype=bool)
        held = np.zeros(len(live), dtype=bool)
        shared: set[int] = set()
        if N:
            claims = np.bincount(best[clear], minlength=N)
            merged = clear & (claims[best] >= 2)
            shared = set(best[merged].tolist())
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
        return status, merged, held, shared

    def _carry_on(self, live, snaps, best, status, continuing, merged, shared, stamp: float, scan_index: int,
                  assigned: dict[int, Snapshot]) -> tuple[list[_Tracker], list[int]]:
        """Each live tracker continued on its successor, missing a frame, or ended: (survivors, ended ids);
        ``assigned`` gets each continued tracker's snapshot."""
        cfg = self.cfg
        survivors: list[_Tracker] = []
        ended: list[int] = []
        tolerated = self._missing_limit()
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
                limit = tolerated
                if t.mover and cfg.mover_missing_frames_tolerated is not None:
                    limit = cfg.mover_missing_frames_tolerated
                if t.missed > limit:
                    self._end(t, EndReason.MISSED, stamp)
                    ended.append(t.id)
                    continue
            t.age += 1
            self._advance(t, stamp, scan_index, assigned.get(t.id), teaches=not (continuing[k] and best[k] in shared))
            survivors.append(t)
        return survivors, ended

    def _missing_limit(self) -> int:
        """Missed frames a tracker survives: ``missing_frames_tolerated``, or as many frames as
        ``missing_seconds_tolerated`` spans at the log's frame rate when that is more. A walker's returns
        drop out for a duration, not a number of frames; a log without usable stamps keeps the count."""
        cfg = self.cfg
        limit = cfg.missing_frames_tolerated
        if cfg.missing_seconds_tolerated > 0.0 and self._periods:
            limit = max(limit, math.floor(cfg.missing_seconds_tolerated / float(np.median(self._periods)) + 1e-9))
        return limit

    def _start_new(self, snaps, explained: np.ndarray, stamp: float, scan_index: int, assigned: dict[int, Snapshot],
                   survivors: list[_Tracker]) -> set[int]:
        """A new tracker on each unexplained snapshot large enough, appended to ``survivors``; their ids."""
        cfg = self.cfg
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
        return started

    def active(self) -> tuple[TrackObservation, ...]:
        """The live trackers after the latest frame."""
        return self._observations

    def claims(self, stamp: float, margin_m: float) -> tuple[Claim, ...]:
        """What each live mover expects of the frame at ``stamp``: its
        position carried there at its velocity, within its extent (its last
        snapshot's radius, at most the radius it had when confirmed) plus
        ``margin_m`` once, and once more per frame it missed.

        Two movers whose predicted centres lie within the larger of their
        extents are on one body (a mover that strayed onto another's legs): the
        older claims it, the younger hands in no claim and misses the frame,
        as a mover that loses a merge does. People side by side stand farther
        apart than their extents."""
        out: list[Claim] = []
        extents: list[float] = []
        for t in self._live:  # in id order: the older mover first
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
            extent = min(t.last.radius, t.extent)
            if any(math.hypot(centre[0] - c.centre[0], centre[1] - c.centre[1]) < max(extent, e)
                   for c, e in zip(out, extents)):
                continue
            out.append(Claim(t.id, centre, extent + margin_m * (1 + t.missed)))
            extents.append(extent)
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
        # moving verdict, and so does a travel no jitter makes, seen over more than one frame step (in a log
        # with seconds between scans one step is all a window holds, and a centre that hops between two
        # objects travels as far); otherwise the verdict must be repeated.
        learned = model is not None and model.ready
        sure = cfg.mover_sure_travel_m > 0.0 and t.travel >= cfg.mover_sure_travel_m and len(t.window) >= 3
        need = 1 if learned or sure else cfg.mover_min_moving_frames
        # A verdict is confirmed on a snapshot with a surface as large as a snapshot that may start a tracker:
        # one or two readings that hop between surfaces, or leaves scattered through a hedge, "move" without
        # anything moving.
        seen = (snapshot is not None and snapshot.size >= cfg.new_track_min_points
                and (snapshot.surface is None or snapshot.surface >= MIN_SURFACE))
        # A mover is confirmed on a snapshot that stands in front of what lies behind it: a patch of wall
        # turned transient, growing along the wall as more of it turns, "moves" with the wall going on beside it.
        confirms = seen and snapshot.stands_out is not False
        if not t.proven and t.moving and seen:
            t.proven = self._shows_motion(t, snapshot)
        seen &= t.proven
        if t.moving_run >= need and not t.mover and seen and confirms and t.travel >= cfg.mover_min_travel_m:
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
