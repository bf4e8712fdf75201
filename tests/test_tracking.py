"""Tracking by unique clear successor (paper §Tracking) and its Kalman-gated variant."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from objectmap.config import SmoothingConfig, TrackingConfig
from objectmap.objects.tracking import (
    TRACKERS,
    EndReason,
    KalmanGatedTracking,
    Succession,
    UniqueClearSuccessorTracking,
    d_S,
    dS_matrix,
    make_tracking,
    unique_clear_successors,
)
from objectmap.types import Snapshot

DT = 0.125  # exact in binary, so window arithmetic on stamps is exact


def snap(x, y, r=0.2, n=8, stamp=0.0):
    """A snapshot of ``n`` readings on a circle of radius ``r`` about (x, y)."""
    a = 2 * np.pi * np.arange(n) / n
    pts = np.column_stack((x + r * np.cos(a), y + r * np.sin(a)))
    return Snapshot(stamp, 0, pts, pts, np.array([x, y]), float(r), np.zeros(2))


def run(tracking, frames, dt=DT):
    """Feed ``frames`` (lists of snapshots) at ``dt`` spacing; returns the steps."""
    return [tracking.step(tuple(f), k * dt, k) for k, f in enumerate(frames)]


# The paper's tracker: movers end like any tracker (the defaults keep them through missed frames and merges)
# and every moving verdict counts (the defaults' learned mover filter is asked for by the tests that test it).
PAPER_MOVERS = {"mover_missing_frames_tolerated": None, "movers_survive_merges": False, "mover_filter": False,
                "missing_seconds_tolerated": 0.0}


def paper(**kw):
    return UniqueClearSuccessorTracking(TrackingConfig(**{**PAPER_MOVERS, **kw}))


def obs_by_id(step):
    return {o.track_id: o for o in step.observations}


# ------------------------------------------------------------------ formulas
def test_d_S_by_hand():
    # ‖(0,0) − (3,4)‖ + |0.2 − 0.5| = 5 + 0.3
    assert d_S(snap(0, 0, 0.2), snap(3, 4, 0.5)) == pytest.approx(5.3)
    assert d_S(snap(1, 1, 0.4), snap(1, 1, 0.4)) == 0.0


def test_dS_matrix_matches_pairwise_d_S():
    rng = np.random.default_rng(2)
    a = [snap(*rng.uniform(-3, 3, 2), r=rng.uniform(0.1, 0.5)) for _ in range(4)]
    b = [snap(*rng.uniform(-3, 3, 2), r=rng.uniform(0.1, 0.5)) for _ in range(6)]
    D = dS_matrix([s.centre for s in a], [s.radius for s in a], [s.centre for s in b], [s.radius for s in b])
    assert D.shape == (4, 6)
    assert np.allclose(D, [[d_S(p, q) for q in b] for p in a])
    assert dS_matrix(np.zeros((0, 2)), [], [[0, 0]], [0.1]).shape == (0, 1)
    with pytest.raises(ValueError, match="radii"):
        dS_matrix([[0, 0]], [0.1, 0.2], [[0, 0]], [0.1])


def test_unique_clear_successor_rule_by_hand():
    inf = np.inf
    D = np.array(
        [
            [0.6, 0.9],  # 0.9 > 0.6 + 0.01 → clear successor 0
            [1.0, 2.0],  # 1.0 is not < δ_T → none
            [0.605, 0.6],  # 0.605 ≤ 0.6 + 0.01 → ambiguous (a split)
            [0.6, 0.6],  # a tie is never clear
            [0.3, inf],  # the rival was gated out → clear
            [inf, inf],  # everything gated out → none
        ]
    )
    best, status = unique_clear_successors(D, 1.0, 0.01)
    C, N, A = Succession.CLEAR, Succession.NONE, Succession.AMBIGUOUS
    assert status.tolist() == [C, N, A, A, C, N]
    assert best[[0, 2, 4]].tolist() == [0, 1, 0]
    # A single candidate has no rivals.
    assert unique_clear_successors([[0.99]], 1.0, 0.01)[1].tolist() == [C]
    assert unique_clear_successors(np.zeros((2, 0)), 1.0, 0.01)[1].tolist() == [N, N]


# ----------------------------------------------------------------- the tracker
def test_successor_accepted_and_the_other_snapshot_starts_a_tracker():
    # From (0,0) r .2: (0.5,0) r .3 is at d_S 0.6, (0,0.9) r .2 at 0.9 > 0.61.
    a, b = snap(0.5, 0, 0.3), snap(0, 0.9, 0.2)
    steps = run(paper(), [[snap(0, 0, 0.2)], [a, b]])
    assert [o.track_id for o in steps[0].observations] == [1]
    obs = obs_by_id(steps[1])
    assert obs[1].snapshot is a and not obs[1].started and obs[1].age == 1
    assert obs[2].snapshot is b and obs[2].started
    assert steps[1].ended == ()


def test_successor_rejected_by_delta_T():
    # d_S = 0.8 + |0.4 − 0.2| = 1.0, not < δ_T = 1: a missed frame.
    far = snap(0.8, 0, 0.4)
    steps = run(paper(), [[snap(0, 0, 0.2)], [far]])
    obs = obs_by_id(steps[1])
    assert obs[1].snapshot is None and obs[1].missed == 1
    np.testing.assert_array_equal(obs[1].position, [0.0, 0.0])  # keeps its last snapshot
    assert obs[2].snapshot is far and obs[2].started


def test_rival_within_delta_R_ends_the_tracker_as_a_split():
    # d_S 0.6 and 0.605: the rival is not 0.01 farther → no unique clear successor.
    tr = paper()
    steps = run(tr, [[snap(0, 0, 0.2)], [snap(0.6, 0, 0.2), snap(0, 0.605, 0.2)]])
    assert steps[1].ended == (1,)
    assert sorted(obs_by_id(steps[1])) == [2, 3]
    assert all(o.started for o in steps[1].observations)
    (done,) = tr.finished()
    assert done.track_id == 1 and done.end_reason is EndReason.SPLIT


def test_tracker_survives_two_missing_frames_and_ends_at_the_third():
    tr = paper(missing_frames_tolerated=2)
    steps = run(tr, [[snap(0, 0)], [], [], []])
    assert [o.missed for o in steps[1].observations] == [1]
    assert [o.missed for o in steps[2].observations] == [2]
    assert steps[3].observations == () and steps[3].ended == (1,)
    (done,) = tr.finished()
    assert done.end_reason is EndReason.MISSED
    # Trailing misses are not part of the track's domain.
    assert len(done.snapshots) == 1 and done.snapshots[0] is not None


def test_a_tracker_outlives_the_missed_frames_that_span_missing_seconds_tolerated():
    # A far walker's returns drop out for about half a second (dark clothes at 6 m). At 8 frames a second
    # 0.6 s is 4 missed frames; a log one frame a second keeps the paper's 2; so does a log whose stamps
    # do not advance (no frame rate to go by).
    def ends_after(dt, seconds=0.6):
        steps = run(paper(missing_seconds_tolerated=seconds), [[snap(0, 0)], [snap(0, 0)]] + [[]] * 8, dt=dt)
        return next(k for k, s in enumerate(steps) if s.ended) - 2  # the missed frames it survived

    assert ends_after(0.125) == 4
    assert ends_after(1.0) == 2
    assert ends_after(0.0) == 2
    assert ends_after(0.125, seconds=0.0) == 2


def test_no_missing_frames_tolerated_ends_at_the_first():
    steps = run(paper(missing_frames_tolerated=0), [[snap(0, 0)], []])
    assert steps[1].ended == (1,) and steps[1].observations == ()


def test_after_a_miss_the_last_snapshot_is_the_reference():
    # The object reappears 0.9 m from where it was last seen → same tracker.
    # (0.9 m from the last snapshot, whatever time passed.)
    tr = paper()
    steps = run(tr, [[snap(0, 0)], [], [], [snap(0.9, 0)], [snap(1.0, 0)]])
    assert [o.track_id for o in steps[3].observations] == [1]
    assert steps[3].observations[0].missed == 0
    tr.close()
    (done,) = tr.finished()
    assert [s is not None for s in done.snapshots] == [True, False, False, True, True]
    assert done.end_reason is EndReason.CLOSED


def test_small_unexplained_snapshots_are_noise():
    tr = paper(new_track_min_points=3)
    steps = run(tr, [[snap(0, 0, n=2), snap(5, 5, n=3)]])
    (o,) = steps[0].observations
    assert o.track_id == 1 and np.allclose(o.position, [5, 5])
    # But a small snapshot may continue an existing tracker.
    steps = run(paper(new_track_min_points=3), [[snap(5, 5, n=3)], [snap(5.1, 5, n=1)]])
    assert [o.track_id for o in steps[1].observations] == [1]
    assert steps[1].observations[0].snapshot.size == 1


def test_merge_ends_both_trackers_and_the_split_after_it_starts_new_ones():
    tr = paper()
    frames = [
        [snap(-0.8, 0, 0.15), snap(0.8, 0, 0.15)],
        [snap(-0.4, 0, 0.15), snap(0.4, 0, 0.15)],
        # Readings merged into one snapshot: d_S from each = 0.4 + 0.4 = 0.8 < δ_T,
        # so both trackers claim it.
        [snap(0.0, 0, 0.55, n=16)],
        # They separate: from the merged snapshot both parts are at d_S 0.8 —
        # no clear successor, a split.
        [snap(-0.4, 0, 0.15), snap(0.4, 0, 0.15)],
        [snap(-0.8, 0, 0.15), snap(0.8, 0, 0.15)],
    ]
    steps = run(tr, frames)
    assert [o.track_id for o in steps[1].observations] == [1, 2]
    assert steps[2].ended == (1, 2)
    (merged,) = steps[2].observations
    assert merged.track_id == 3 and merged.started and merged.snapshot.size == 16
    assert steps[3].ended == (3,)
    assert [(o.track_id, o.started) for o in steps[3].observations] == [(4, True), (5, True)]
    assert [(o.track_id, o.started) for o in steps[4].observations] == [(4, False), (5, False)]
    reasons = {f.track_id: f.end_reason for f in tr.finished()}
    assert reasons == {1: EndReason.MERGE, 2: EndReason.MERGE, 3: EndReason.SPLIT}


def test_clear_split_continues_on_the_nearer_part():
    # d_S to the parts: 0.1 + 0.05 = 0.15 and 1.5 + 0.1 = 1.6 — clear.
    steps = run(paper(), [[snap(0, 0, 0.3)], [snap(0.1, 0, 0.25), snap(1.5, 0, 0.2)]])
    obs = obs_by_id(steps[1])
    assert steps[1].ended == ()
    assert np.allclose(obs[1].snapshot.centre, [0.1, 0]) and np.allclose(obs[2].snapshot.centre, [1.5, 0])


def test_moving_flag_for_a_walker_and_a_still_object():
    # Window 1 s = 8 frames. The walker does 0.12 m per frame for 10 frames,
    # then stops at x = 1.2; the still object jitters by ~2 cm.
    rng = np.random.default_rng(3)
    frames = []
    for k in range(24):
        walker = snap(0.12 * min(k, 10), 0.0)
        still = snap(*(np.array([5.0, 5.0]) + rng.normal(0, 0.02, 2)))
        frames.append([walker, still])
    steps = run(paper(moving_window_s=1.0, moving_displacement_m=0.3), frames)
    walker = [obs_by_id(s)[1].moving for s in steps]
    still = [obs_by_id(s)[2].moving for s in steps]
    assert not any(still)
    # Displacement from the sample one window back (or the first sample):
    # 0.24 m at k=2, 0.36 m at k=3 … then after the stop |p_k − p_{k−8}| is
    # 0.36 m at k=15 and 0.24 m at k=16.
    assert walker == [False] * 3 + [True] * 13 + [False] * 8
    # Moving from k=3 on, a mover after two moving verdicts in a row (mover_min_moving_frames), and it stays
    # one after it stops; the still object never is.
    assert [obs_by_id(s)[1].mover for s in steps] == [False] * 4 + [True] * 20
    assert not any(obs_by_id(s)[2].mover for s in steps)
    # Too young to say until one moving window (8 frames) has passed.
    assert [obs_by_id(s)[2].young for s in steps] == [True] * 8 + [False] * 16


def test_track_ids_and_output_are_deterministic():
    def scene(seed):
        rng = np.random.default_rng(seed)
        starts = rng.uniform(-5, 5, (6, 2))
        vel = rng.uniform(-0.15, 0.15, (6, 2))
        frames = []
        for k in range(40):
            f = [snap(*(starts[i] + vel[i] * k + rng.normal(0, 0.02, 2)), n=int(rng.integers(1, 9)))
                 for i in range(6) if rng.random() > 0.15]
            frames.append(f)
        return frames

    def digest(tracking, frames):
        out = []
        for st in run(tracking, frames):
            out.append((st.ended, tuple((o.track_id, o.started, o.missed, o.moving, tuple(o.position))
                                        for o in st.observations)))
        return out

    frames = scene(7)
    for cfg in (TrackingConfig(), TrackingConfig(tracker="kalman_gated", smoothing=SmoothingConfig(enabled=True))):
        first, second = digest(make_tracking(cfg), frames), digest(make_tracking(cfg), frames)
        assert first == second
        ids = sorted({i for _, obs in first for i, *_ in obs})
        assert ids == list(range(1, len(ids) + 1))


# ------------------------------------------------------------ Kalman variants
def crossing_frames():
    """A at y=0 moving +0.7 m/frame, B at y=0.6 moving −0.7 m/frame (5.6 m/s).

    They pass between frames 10 and 11: from A's frame-10 position, B's
    frame-11 snapshot (0.6 m away) is nearer than A's own (0.7 m away).
    """
    frames, owner = [], {}
    for k in range(21):
        a = snap(-7.35 + 0.7 * k, 0.0)
        b = snap(7.35 - 0.7 * k, 0.6)
        owner[id(a)], owner[id(b)] = "A", "B"
        frames.append([a, b])
    return frames, owner


def objects_followed(tracking, frames, owner):
    """For each track id, the object label of each of its snapshots."""
    out: dict[int, list[str]] = {}
    for st in run(tracking, frames, dt=0.125):
        for o in st.observations:
            if o.snapshot is not None:
                out.setdefault(o.track_id, []).append(owner[id(o.snapshot)])
    return out


def test_kalman_gated_follows_a_fast_crossing_target_the_paper_tracker_loses():
    frames, owner = crossing_frames()
    raw = objects_followed(paper(), frames, owner)
    # The paper's tracker swaps identities at the crossing.
    assert raw[1] == ["A"] * 11 + ["B"] * 10
    gated = objects_followed(make_tracking(TrackingConfig(tracker="kalman_gated")), frames, owner)
    assert gated == {1: ["A"] * 21, 2: ["B"] * 21}


def test_predict_in_dS_ablation_also_follows_the_crossing():
    frames, owner = crossing_frames()
    cfg = TrackingConfig(smoothing=SmoothingConfig(enabled=True, predict_in_dS=True))
    assert objects_followed(UniqueClearSuccessorTracking(cfg), frames, owner) == {1: ["A"] * 21, 2: ["B"] * 21}


def test_kalman_gate_excludes_implausible_candidates():
    # A still object tracked for 20 frames has a tight innovation covariance;
    # a snapshot 0.5 m away is within δ_T but far outside a 3σ gate, so it is
    # no successor (and no rival): the tracker misses and a new one starts.
    frames = [[snap(0, 0)] for _ in range(20)] + [[snap(0.5, 0)]]
    steps = run(KalmanGatedTracking(TrackingConfig(tracker="kalman_gated")), frames)
    obs = obs_by_id(steps[-1])
    assert obs[1].snapshot is None and obs[1].missed == 1 and obs[2].started
    # The paper's tracker takes it (d_S 0.5 < δ_T).
    steps = run(paper(), frames)
    assert [o.track_id for o in steps[-1].observations] == [1]


def test_smoothing_reports_filtered_state_and_smooths_finished_tracks():
    cfg = TrackingConfig(smoothing=SmoothingConfig(enabled=True, rts_offline=True), **PAPER_MOVERS)
    tr = make_tracking(cfg)
    frames = [[snap(0.1 * k, 0.0)] if k != 3 else [] for k in range(8)] + [[], [], []]
    steps = run(tr, frames, dt=0.1)
    last = steps[7].observations[0]
    assert last.velocity is not None and np.allclose(last.velocity, [1.0, 0.0], atol=0.2)
    assert steps[10].ended == (1,)
    (done,) = tr.finished()
    assert len(done.snapshots) == 8 and done.snapshots[3] is None
    assert done.filtered.shape == (8, 4) and done.smoothed.shape == (8, 4)
    assert np.isnan(done.centres[3]).all() and done.num_snapshots == 7
    assert np.allclose(done.smoothed[:, 0], 0.1 * np.arange(8), atol=0.02)
    # Without smoothing there is no velocity, and the position is the raw centre.
    (o,) = run(paper(), [[snap(0.3, 0.1)]])[0].observations
    assert o.velocity is None and np.allclose(o.position, [0.3, 0.1])
    assert paper().close() == ()  # closing with nothing live is fine


def test_close_ends_live_trackers():
    tr = paper()
    run(tr, [[snap(0, 0), snap(3, 3)]])
    assert tr.close() == (1, 2)
    assert tr.active() == ()
    assert [f.end_reason for f in tr.finished()] == [EndReason.CLOSED] * 2


# ---------------------------------------------------------------- bad input
def test_bad_input_is_rejected():
    tr = paper()
    tr.step((snap(0, 0),), 1.0, 0)
    with pytest.raises(ValueError, match="earlier"):
        tr.step((), 0.5, 1)
    with pytest.raises(TypeError, match=r"snapshots\[0\]"):
        tr.step(([0, 0],), 2.0, 2)
    with pytest.raises(ValueError, match="predict_in_dS"):
        paper(smoothing=SmoothingConfig(enabled=False, predict_in_dS=True))


def test_registry():
    assert set(TRACKERS) == {"unique_clear_successor", "kalman_gated"}
    assert isinstance(make_tracking(TrackingConfig()), UniqueClearSuccessorTracking)
    assert isinstance(make_tracking(TrackingConfig(tracker="kalman_gated")), KalmanGatedTracking)


def test_a_cluster_that_gains_and_loses_readings_is_not_moving_unless_its_snapshot_moved():
    # The dynamic part of a 2 m segment flickers between its first half and
    # the whole of it (readings turning dynamic and back): the centre jumps by
    # 0.5 m, but every snapshot lies on the others, so d_D ≤ 0.5 = δ_M.
    def segment(length):
        x = np.arange(0.0, length + 1e-9, 0.05)
        pts = np.column_stack((x, np.zeros_like(x)))
        centre = pts.mean(axis=0)
        return Snapshot(0.0, 0, pts, pts, centre, float(np.hypot(*(pts - centre).T).max()), np.zeros(2))

    frames = [[segment(1.0 if k % 2 else 2.0)] for k in range(16)]
    with_test = [s.observations[0].moving for s in run(paper(delta_T_m=2.0), frames)]
    without = [s.observations[0].moving for s in run(paper(delta_T_m=2.0, moving_needs_displaced_snapshot=False), frames)]
    assert not any(with_test)
    assert any(without)
    # A snapshot that leaves its old position behind still moves.
    walker = [[snap(0.12 * k, 0.0)] for k in range(12)]
    assert [s.observations[0].moving for s in run(paper(), walker)][3:] == [True] * 9


# ------------------------------------------------- movers on real lasers (issue 13)
def _walk_then(kw, extra_frames):
    """A walker doing 0.12 m per frame for 10 frames (a mover from frame 3 on), then ``extra_frames``."""
    frames = [[snap(0.12 * k, 0.0)] for k in range(11)] + extra_frames
    tr = paper(moving_window_s=1.0, moving_displacement_m=0.3, **kw)
    return tr, run(tr, frames)


def test_a_mover_needs_to_travel_when_asked():
    # Jitter of ±0.2 m about a fixed point: moving now and then, never 0.5 m from its start.
    rng = np.random.default_rng(5)
    frames = [[snap(*(np.array([3.0, 0.0]) + rng.choice([-0.2, 0.2], 2)))] for _ in range(30)]
    plain = run(paper(moving_needs_displaced_snapshot=False, mover_min_moving_frames=1), frames)
    assert any(s.observations[0].moving for s in plain) and plain[-1].observations[0].mover
    strict = run(paper(moving_needs_displaced_snapshot=False, mover_min_moving_frames=1, mover_min_travel_m=0.8), frames)
    assert any(s.observations[0].moving for s in strict) and not any(s.observations[0].mover for s in strict)
    # A walker gets there: 0.12 m per frame.
    _, steps = _walk_then({"mover_min_travel_m": 0.8}, [])
    assert [s.observations[0].mover for s in steps].index(True) == 7  # 0.84 m from the start at frame 7


def test_movers_tolerate_their_own_number_of_missed_frames():
    tr, steps = _walk_then({"missing_frames_tolerated": 1, "mover_missing_frames_tolerated": 3}, [[], [], [], []])
    assert [len(s.observations) for s in steps[11:]] == [1, 1, 1, 0]
    assert steps[14].ended == (1,)
    tr, steps = _walk_then({"missing_frames_tolerated": 1}, [[], []])
    assert steps[12].ended == (1,)


def test_a_mover_survives_a_merge_and_a_split_of_its_legs():
    # Frame 11: a still object (tracker 2, not a mover) comes so close that one snapshot holds both;
    # frame 12: two snapshots equally near the mover (its legs): a split for the paper's tracker.
    still = snap(1.6, 0.0, 0.1)
    frames = [[snap(0.12 * k, 0.0), still] for k in range(11)]
    merged = [snap(1.4, 0.0, 0.3, n=16)]
    legs = [snap(1.3, 0.1, 0.1), snap(1.3, -0.1, 0.1)]
    plain = paper(moving_window_s=1.0, moving_displacement_m=0.3)
    steps = run(plain, frames + [merged, legs])
    assert steps[11].ended == (1, 2)  # the paper: a merge ends both
    tr = paper(moving_window_s=1.0, moving_displacement_m=0.3, movers_survive_merges=True)
    steps = run(tr, frames + [merged, legs])
    assert steps[10].observations[0].mover and not steps[10].observations[1].mover
    assert steps[11].ended == (2,)  # the non-mover ends, the mover continues on the merged snapshot
    assert obs_by_id(steps[11])[1].snapshot.size == 16
    assert 1 in obs_by_id(steps[12]) and 1 not in steps[12].ended  # the split: on the nearer leg
    assert obs_by_id(steps[12])[1].snapshot is not None


def test_a_merge_with_a_clear_nearest_predecessor_keeps_it_and_the_rival_misses_the_frame():
    # No mover among them (with one, the nearest mover wins, as above). Two still trackers; their next snapshots fuse into one that lies 0.1 m from tracker 1 and 0.6 m from
    # tracker 2 (d_S 0.15 and 0.65): tracker 1 keeps its identity, tracker 2 misses the frame and continues
    # when it is seen apart again.
    frames = [[snap(0.0, 0.0, 0.1), snap(0.6, 0.0, 0.1)]] * 3 + [[snap(0.1, 0.0, 0.15, n=12)]]
    frames += [[snap(0.0, 0.0, 0.1), snap(0.6, 0.0, 0.1)]]
    steps = run(paper(movers_survive_merges=True), frames)
    assert steps[3].ended == () and [o.track_id for o in steps[3].observations] == [1, 2]
    assert obs_by_id(steps[3])[1].snapshot.size == 12 and obs_by_id(steps[3])[2].missed == 1
    assert [o.track_id for o in steps[4].observations] == [1, 2] and obs_by_id(steps[4])[2].missed == 0
    # Equally near (no clear predecessor), a merge ends both, as in the paper.
    frames[3] = [snap(0.3, 0.0, 0.15, n=12)]
    steps = run(paper(movers_survive_merges=True), frames)
    assert steps[3].ended == (1, 2)
    # The paper's reading (movers_survive_merges=false) ends both in either case.
    frames[3] = [snap(0.1, 0.0, 0.15, n=12)]
    assert run(paper(), frames)[3].ended == (1, 2)


def test_held_frames_count_no_miss_and_start_nothing():
    tr = paper(missing_frames_tolerated=0)
    steps = [tr.step((snap(0, 0),), 0.0, 0)]
    steps += [tr.step((), DT * k, k, hold=True) for k in (1, 2, 3)]
    assert [o.missed for o in steps[-1].observations] == [0] and steps[-1].ended == ()
    assert tr.step((snap(0.05, 0),), 4 * DT, 4).observations[0].snapshot is not None
    with pytest.raises(ValueError, match="held frame"):
        tr.step((snap(0, 0),), 5 * DT, 5, hold=True)


def test_mover_model_learns_from_confident_movers_and_rejects_what_does_not_look_like_them():
    from objectmap.objects.tracking import MoverModel

    m = MoverModel(min_samples=5, sigma=3.0)
    assert m.accepts([(math.log(2.0), math.log(80))], 0.5)  # nothing learned yet
    rng = np.random.default_rng(1)
    for _ in range(50):
        m.learn(math.log(0.1) + rng.normal(0, 0.1), math.log(4) + rng.normal(0, 0.1), 1.0 + rng.normal(0, 0.1))
    assert m.accepts([(math.log(0.1), math.log(4))], 1.0)
    assert not m.accepts([(math.log(1.2), math.log(4))], 1.0)  # a wall patch: far too large
    assert not m.accepts([(math.log(0.1), math.log(60))], 1.0)  # far too many returns
    assert not m.accepts([(math.log(0.1), math.log(4))], 4.0)  # jumps faster than anything learned
    assert not m.accepts([(math.log(0.1), math.log(4))], 0.4)  # crawls: clutter just past the moving threshold
    assert m.accepts([(math.log(0.1), math.log(4))], None)  # shape only: a mover that stands keeps its verdict


def test_mover_model_waits_for_several_teachers():
    # One walker's snapshots, however many, are not what walkers look like: the next may walk slower.
    from objectmap.objects.tracking import MoverModel

    m = MoverModel(min_samples=5, sigma=3.0, min_trackers=3)
    for k in range(40):
        m.learn(math.log(0.1), math.log(4), 1.3 + 0.01 * (k % 3), teacher=7)
    assert not m.ready and m.accepts([(math.log(0.1), math.log(4))], 0.8)
    for teacher, speed in ((8, 0.8), (9, 1.0)):
        m.learn(math.log(0.1), math.log(4), speed, teacher=teacher)
    assert m.ready
    assert not m.accepts([(math.log(0.1), math.log(4))], 4.0)


def test_mover_filter_in_the_tracker_rejects_a_large_jittering_cluster_after_learning():
    # A walker crosses 8 m (teaches the filter), then a 1 m wide cluster jumps about: moving, never a mover.
    walker = [snap(0.15 * k, 0.0, 0.1, n=4) for k in range(60)]
    rng = np.random.default_rng(2)
    blob = [snap(*(np.array([20.0, 0.0]) + rng.choice([-0.3, 0.3], 2)), r=1.0, n=40) for _ in range(60)]
    frames = [[w] + ([b] if k >= 30 else []) for k, (w, b) in enumerate(zip(walker, blob))]
    kw = {"moving_needs_displaced_snapshot": False, "mover_filter": True, "mover_filter_min_samples": 10,
          "mover_filter_min_trackers": 1,
          "mover_filter_confident_travel_m": 1.5}
    tr = paper(**kw)
    steps = run(tr, frames)
    assert tr.mover_model.n >= 10
    blob_obs = [o for s in steps[30:] for o in s.observations if o.track_id != 1]
    assert any(o.moving for o in blob_obs) and not any(o.mover for o in blob_obs)
    assert steps[-1].observations[0].mover  # the walker
    plain = run(paper(**{**kw, "mover_filter": False}), frames)
    assert any(o.mover for s in plain[30:] for o in s.observations if o.track_id != 1)


def test_a_mover_needs_consecutive_moving_verdicts_when_asked():
    # The walker is moving from frame 3 on: with 4 verdicts in a row it is a mover at frame 6.
    _, steps = _walk_then({"mover_min_moving_frames": 4, "mover_sure_travel_m": 0.0}, [])
    assert [s.observations[0].mover for s in steps].index(True) == 6
    # A still object whose centre jumps once (a new side in view): one moving verdict, no mover.
    frames = [[snap(0.0, 0.0)]] * 10 + [[snap(0.5, 0.0)]] + [[snap(0.5, 0.0)]] * 10
    cfg = {"moving_needs_displaced_snapshot": False, "moving_window_s": 0.25, "mover_min_moving_frames": 1}
    once = run(paper(**cfg), frames)
    assert sum(s.observations[0].moving for s in once) >= 1 and once[-1].observations[0].mover
    assert not run(paper(**{**cfg, "mover_min_moving_frames": 4}), frames)[-1].observations[0].mover


def test_a_tracker_that_travelled_far_is_a_mover_at_its_first_moving_verdict():
    # A walker at 2.5 m/s (0.33 m a frame): its first moving verdict (frame 1) comes 0.33 m from its start,
    # its second (frame 2) 0.67 m, past mover_sure_travel_m: a mover there, not a frame later.
    frames = [[snap(0.33 * k, 0.0)] for k in range(6)]
    cfg = {"moving_needs_displaced_snapshot": False, "mover_min_moving_frames": 3}
    movers = [s.observations[0].mover for s in run(paper(**cfg, mover_sure_travel_m=0.6), frames)]
    assert movers.index(True) == 2
    assert [s.observations[0].mover for s in run(paper(**cfg, mover_sure_travel_m=0.0), frames)].index(True) == 3
    # Seconds between frames (a sparse log): each window holds one step, and a step of any length may be a
    # centre that hopped between two objects. The verdicts must come three in a row there.
    sparse = [[snap(0.7 * k, 0.0)] for k in range(6)]
    movers = [s.observations[0].mover for s in run(paper(**cfg, mover_sure_travel_m=0.6), sparse, dt=2.0)]
    assert movers.index(True) == 3
    # A centre that hops 0.5 m every other frame is moving at each hop, never 0.6 m from its start: its
    # verdicts must still come three in a row, and they never do.
    jitter = [[snap(3.0 + 0.5 * ((k + 1) // 2 % 2), 0.0)] for k in range(30)]
    steps = run(paper(**cfg, mover_sure_travel_m=0.6, moving_window_s=0.1), jitter)
    runs = [s.observations[0].moving for s in steps]
    assert any(runs) and not any(o.mover for s in steps for o in s.observations)


def test_mover_filter_revises_a_mover_confirmed_before_it_had_learned():
    # A large cluster jumps about from the start (a mover: nothing learned yet); a walker then crosses 9 m.
    rng = np.random.default_rng(4)
    blob = [snap(*(np.array([20.0, 0.0]) + rng.choice([-0.3, 0.3], 2)), r=1.0, n=40) for _ in range(70)]
    frames = [[blob[k]] + ([snap(0.15 * (k - 10), 0.0, 0.1, n=4)] if k >= 10 else []) for k in range(70)]
    tr = paper(moving_needs_displaced_snapshot=False, mover_filter=True, mover_filter_min_samples=10,
               mover_filter_min_trackers=1)
    steps = run(tr, frames)
    assert obs_by_id(steps[9])[1].mover  # confirmed while the model was empty
    assert not obs_by_id(steps[-1])[1].mover and obs_by_id(steps[-1])[2].mover


def test_moving_needs_a_straight_path_when_asked():
    # A still cluster at range whose readings blink: its centre hops to a spot 0.4 m away and back every
    # third frame; a walker does 0.12 m per frame. Once the tracker is a window old (frame 8), a hop is
    # moving without the test and never with it (within one window: path ≥ 0.8 m for a 0.4 m shift).
    hops = [snap(3.0 + (0.4 if k % 3 == 0 else 0.0), 0.0) for k in range(24)]
    cfg = {"moving_needs_displaced_snapshot": False, "moving_window_s": 1.0, "moving_displacement_m": 0.3}
    plain = [s.observations[0].moving for s in run(paper(**cfg), [[h] for h in hops])]
    straight = [s.observations[0].moving for s in run(paper(**cfg, moving_min_straightness=0.6), [[h] for h in hops])]
    assert any(plain[8:]) and not any(straight[8:])
    walker = [[snap(0.12 * k, 0.0)] for k in range(12)]
    both = [[s.observations[0].moving for s in run(paper(**c), walker)] for c in (cfg, {**cfg, "moving_min_straightness": 0.6})]
    assert both[0] == both[1] == [False] * 3 + [True] * 9
    # A walker who turns 90° half-way through the window: displacement/path = √2/2 ≈ 0.71, still moving at 0.6.
    turn = [[snap(0.12 * min(k, 8), 0.12 * max(k - 8, 0))] for k in range(13)]  # window at frame 12: frames 4-12
    assert [s.observations[0].moving for s in run(paper(**cfg, moving_min_straightness=0.6), turn)][-1]
    assert not [s.observations[0].moving for s in run(paper(**cfg, moving_min_straightness=0.75), turn)][-1]


def test_mover_filter_rejects_a_person_sized_cluster_that_crawls():
    # A walker at 1.2 m/s crosses 7 m and teaches the filter; then a cluster of the same size drifts at
    # 0.4 m/s: moving (0.4 m over the 1 s window), but not at any speed the movers walked: never a mover.
    walker = [snap(0.15 * k, 0.0, 0.1, n=4) for k in range(50)]
    crawler = [snap(10.0 + 0.05 * k, 5.0, 0.1, n=4) for k in range(50)]
    frames = [[w] + ([c] if k >= 25 else []) for k, (w, c) in enumerate(zip(walker, crawler))]
    kw = {"moving_needs_displaced_snapshot": False, "mover_filter": True, "mover_filter_min_samples": 10,
          "mover_filter_min_trackers": 1}
    steps = run(paper(**kw), frames)
    crawl = [o for s in steps[25:] for o in s.observations if o.track_id != 1]
    assert any(o.moving for o in crawl) and not any(o.mover for o in crawl)
    assert steps[-1].observations[0].mover
    plain = run(paper(**{**kw, "mover_filter": False}), frames)
    assert any(o.mover for s in plain[25:] for o in s.observations if o.track_id != 1)


# ------------------------------------------------ tracking feeds individuation (issue 24)
def claimed(s, track_id):
    """``s`` as individuation hands it in when the claim of tracker ``track_id`` took its readings."""
    return replace(s, claimant=track_id)


def test_a_claimed_snapshot_is_its_claimants_successor_and_no_one_elses():
    # Tracker 1 at (0, 0), tracker 2 at (1.5, 0). Tracker 1's claim took a snapshot at (1.45, 0): beyond δ_T
    # from tracker 1 and 0.05 from tracker 2 in d_S, still tracker 1's successor.
    tr = paper()
    run(tr, [[snap(0, 0), snap(1.5, 0)]])
    mine = claimed(snap(1.45, 0), 1)
    step = tr.step((mine,), DT, 1)
    obs = obs_by_id(step)
    assert sorted(obs) == [1, 2] and step.ended == ()
    assert obs[1].snapshot is mine and obs[1].missed == 0
    assert obs[2].snapshot is None and obs[2].missed == 1  # not tracker 2's, nor a merge of both
    # Nor is it a rival: tracker 2's own snapshot 0.05 away on the other side is its clear successor, where
    # the two at equal d_S would otherwise split it.
    tr = paper()
    run(tr, [[snap(0, 0), snap(1.5, 0)]])
    theirs = snap(1.55, 0)
    obs = obs_by_id(tr.step((mine, theirs), DT, 1))
    assert obs[1].snapshot is mine and obs[2].snapshot is theirs
    tr = paper()
    run(tr, [[snap(0, 0), snap(1.5, 0)]])
    plain = tr.step((snap(1.45, 0), theirs), DT, 1)
    assert plain.ended == (2,) and obs_by_id(plain)[1].snapshot is None  # unclaimed: tracker 2 splits


def test_claims_come_from_confirmed_movers_at_their_predicted_position():
    # A walker at 0.12 m per frame (0.96 m/s over the 1 s window), r 0.2, beside a still object at (5, 5).
    tr = paper(moving_window_s=1.0, moving_displacement_m=0.3)
    still = snap(5, 5, 0.3)
    frames = [[snap(0.12 * k, 0.0), still] for k in range(11)]
    run(tr, frames[:2])
    assert tr.claims(DT, 0.3) == ()  # nobody is a mover yet
    steps = [tr.step(tuple(f), k * DT, k) for k, f in enumerate(frames) if k >= 2]
    assert obs_by_id(steps[-1])[1].mover and not obs_by_id(steps[-1])[2].mover
    # Frame 11: the walker's snapshot grows to r 0.5 (it came near a wall). The claim is carried at the
    # velocity (1.32 − 0.36 m over the 1 s since frame 3) to the stamp asked, and spans the extent the mover
    # was confirmed with (0.2), not its last radius.
    tr.step((snap(1.32, 0.0, 0.5), still), 11 * DT, 11)
    (c,) = tr.claims(11 * DT + 0.25, 0.3)
    assert c.track_id == 1
    assert np.allclose(c.centre, [1.32 + 0.96 * 0.25, 0.0])
    assert c.radius == pytest.approx(0.2 + 0.3)
    # Frame 12: missed. Velocity 1.32 − 0.48 m over 1 s (frame 4); the gate grows by the margin once more.
    tr.step((still,), 12 * DT, 12)
    (c,) = tr.claims(13 * DT, 0.3)
    assert np.allclose(c.centre, [1.32 + 0.84 * DT, 0.0])
    assert c.radius == pytest.approx(0.2 + 0.3 * 2)
    # A snapshot smaller than the extent: its own radius bounds the claim.
    tr.step((snap(1.44, 0.0, 0.1), still), 13 * DT, 13)
    (c,) = tr.claims(13 * DT, 0.3)
    assert c.radius == pytest.approx(0.1 + 0.3)
    assert np.allclose(c.centre, [1.44, 0.0])  # asked at its own stamp: no prediction
    # others(): the last snapshots of the trackers that hand in no claim.
    assert np.array_equal(tr.others(), still.points)


def first_sight_walker(n_frames=14, seen_free=lambda k: 0.0, surface=None, n=8):
    """A walker at 0.12 m per frame whose tracker is born at first sight; ``seen_free(k)`` is frame k's share
    of readings on floor seen free."""
    return [replace(snap(0.12 * k, 0.0, n=n), first_sight=True, seen_free=seen_free(k), surface=surface)
            for k in range(n_frames)]


def walk(tr, snaps, sees_through=None):
    return [tr.step((s,), k * DT, k, sees_through=sees_through) for k, s in enumerate(snaps)]


def test_a_tracker_born_at_first_sight_is_no_mover_until_it_shows_motion_against_free_space():
    cfg = {"moving_window_s": 1.0, "moving_displacement_m": 0.3}
    # No evidence: it moves (a wall sliding into view does that too), but never becomes a mover.
    obs = [s.observations[0] for s in walk(paper(**cfg), first_sight_walker())]
    assert any(o.moving for o in obs)
    assert not any(o.mover for o in obs) and not any(o.proven for o in obs)
    # From frame 6 it walks on floor seen free (MOTION_EVIDENCE of its readings): proven, then a mover.
    obs = [s.observations[0] for s in walk(paper(**cfg), first_sight_walker(seen_free=lambda k: 0.5 * (k >= 6)))]
    assert [o.proven for o in obs] == [False] * 6 + [True] * 8
    assert [o.mover for o in obs].index(True) == 6
    # Born on dynamic readings, the same walker is proven from the start and a mover at frame 4.
    plain = [replace(s, first_sight=False) for s in first_sight_walker()]
    obs = [s.observations[0] for s in walk(paper(**cfg), plain)]
    assert all(o.proven for o in obs) and [o.mover for o in obs].index(True) == 4


@pytest.mark.parametrize("share, proven", [(4, True), (3, False)])
def test_a_first_sight_tracker_proves_itself_when_the_scan_sees_through_where_it_stood(share, proven):
    # sees_through(points) says, per map point, whether the scan sees past it. It is asked about the
    # snapshot the tracker had one moving window (8 frames) ago, and at least half its points must be seen
    # through (4 of 8 is enough, 3 of 8 is not).
    snaps = first_sight_walker()
    asked = []

    def sees_through(points):
        asked.append(np.asarray(points))
        return np.arange(len(points)) < share

    obs = [s.observations[0] for s in walk(paper(moving_window_s=1.0, moving_displacement_m=0.3), snaps,
                                           sees_through)]
    assert [o.proven for o in obs] == [False] * 3 + [proven] * 11  # moving (hence asked) from frame 3
    assert any(o.mover for o in obs) == proven
    assert asked and any(a is snaps[0].points for a in asked)  # while younger than a window: its first snapshot
    if not proven:  # asked every moving frame; at frame 13 about frame 5's snapshot
        assert asked[-1] is snaps[5].points


@pytest.mark.parametrize("kw, mover", [
    ({"n": 2}, False),  # two readings: fewer than new_track_min_points (3)
    ({"n": 3}, True),
    ({"surface": 1}, False),  # no two readings on one surface: scattered returns
    ({"surface": 2}, True),
])
def test_a_moving_verdict_on_a_small_or_scattered_snapshot_confirms_no_mover(kw, mover):
    # The tracker is born on a full snapshot (8 readings, a surface), then only sees ``kw`` snapshots.
    snaps = [replace(s, first_sight=False, seen_free=None) for s in first_sight_walker(**kw)]
    snaps[0] = snap(0.0, 0.0)
    obs = [s.observations[0] for s in walk(paper(moving_window_s=1.0, moving_displacement_m=0.3), snaps)]
    assert [o.track_id for o in obs] == [1] * len(obs)
    assert sum(o.moving for o in obs) >= 5
    assert any(o.mover for o in obs) == mover


def test_two_movers_on_one_body_hand_in_one_claim_the_older_ones():
    # Two walkers side by side, 0.6 m apart (farther than their 0.2 m extents): two claims. Then the second
    # walks onto the first one's position (a mover strayed onto another's legs): only the older claims.
    tr = paper(moving_window_s=1.0, moving_displacement_m=0.3)
    frames = [[snap(0.12 * k, 0.0), snap(0.12 * k, 0.6)] for k in range(11)]
    run(tr, frames)
    assert [c.track_id for c in tr.claims(11 * DT, 0.3)] == [1, 2]
    tr.step((snap(1.32, 0.0), snap(1.32, 0.1)), 11 * DT, 11)
    (c,) = tr.claims(11 * DT, 0.3)
    assert c.track_id == 1


def test_a_mover_is_confirmed_only_on_a_snapshot_that_stands_out():
    cfg = {"moving_window_s": 1.0, "moving_displacement_m": 0.3}
    # A patch of a longer wall (its neighbouring beams go on at its range) moving along it: never a mover.
    patch = [replace(s, stands_out=False) for s in first_sight_walker()]
    obs = [s.observations[0] for s in walk(paper(**cfg), [replace(s, first_sight=False) for s in patch])]
    assert any(o.moving for o in obs) and not any(o.mover for o in obs)
    # The same snapshots standing in front of what lies behind them confirm at frame 4, as when not known.
    for out in (True, None):
        body = [replace(s, first_sight=False, stands_out=out) for s in first_sight_walker()]
        obs = [s.observations[0] for s in walk(paper(**cfg), body)]
        assert [o.mover for o in obs].index(True) == 4
