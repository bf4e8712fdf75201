"""Pipeline.step maps a scan after the object stages, without the occupied evidence of a mover's readings.

A short synthetic run (tests/synthetic.py): the robot surveys the irregular room along its south side,
then stands and watches while a person (a 0.18 m 8-gon) walks east across floor it saw free. Every call
of the grid's insert is watched: for the person's readings (the simulator says which beams hit the
person), the probability of their cells just before and just after the scan is mapped. With claims on
(the default) a confirmed mover's readings are kept out, so their cells never gain from them; with
``experimental.objects.individuation.claims=false`` (the paper's map, every reading an obstacle) they do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from synthetic import Prop, SimFrame, circle_segments, line_path, room_segments, simulate_run

from objectmap import Pipeline, load_config
from objectmap.pipeline import StepResult

DT_S = 0.2
SCAN = {"n_beams": 240, "fov_deg": 360.0, "noise_m": 0.01}
PERSON = 1  # prop index
FOLLOW_M = 0.45  # a tracker this close to the person's true centre follows it


@dataclass
class PersonReadings:
    """Per scan: how many readings hit the person, how many of their cells the mapping raised, and how
    many the pipeline kept out of the occupied evidence."""

    scan: int
    readings: int
    raised: int
    kept_out: int


@dataclass
class Run:
    frames: list[SimFrame]
    results: list[StepResult]
    person: dict[int, PersonReadings]
    pipe: Pipeline

    def mover_scans(self) -> list[int]:
        """Scans at which a tracker on the person is reported as a mover."""
        to_map = self.frames[0].pose.inverse()
        out = []
        for k, r in enumerate(self.results):
            c = PROPS[PERSON].centre(self.frames[k].scan.stamp)
            if c is None:
                continue
            c = to_map.transform(c)[0]
            if any(t.kind == "mover" and math.hypot(t.x - c[0], t.y - c[1]) < FOLLOW_M for t in r.tracks):
                out.append(k)
        return out


SURVEY = line_path((3.013, -2.471), (-4.5, -2.45), 0.4)
POSES = SURVEY + [SURVEY[-1]] * 25
PROPS = [
    Prop("room", room_segments()),
    Prop("person", circle_segments(-3.3, -1.6, 0.18, sides=8), on_s=len(SURVEY) * DT_S - DT_S / 2,
         velocity_mps=(0.7, 0.0)),
]


def _drive(claims: bool) -> Run:
    frames = simulate_run(PROPS, POSES, dt_s=DT_S, seed=2, odom_sigma_xy_m=0.01, odom_sigma_theta_deg=0.3, **SCAN)
    pipe = Pipeline(load_config(overrides=[f"experimental.objects.individuation.claims={str(claims).lower()}"]))
    grid = pipe.slam.grid
    insert = grid.insert
    person: dict[int, PersonReadings] = {}
    current: list[SimFrame] = []

    def probability_at(world: np.ndarray) -> np.ndarray:
        rows, cols = grid.world_to_cell(world)
        h, w = grid.shape
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        p = np.full(len(world), 0.5)  # outside the grid: unknown
        p[inside] = np.nan_to_num(grid.probability()[rows[inside], cols[inside]], nan=0.5)
        return p

    def watched_insert(submap, anchor, sensor_in_anchor, points, free, bounded=None, hits=None):
        frame = current[-1]
        # The points are the scan's valid readings in beam order, as the simulator's hits per beam.
        on_person = frame.hit[np.flatnonzero(frame.scan.valid)] == PERSON
        world = anchor.compose(sensor_in_anchor).transform(points[on_person])
        before = probability_at(world)
        insert(submap, anchor, sensor_in_anchor, points, free, bounded, hits)
        if on_person.any():
            raised = int((probability_at(world) > before + 1e-9).sum())
            kept = 0 if hits is None else int((~np.asarray(hits)[on_person]).sum())
            person[frame.scan.index] = PersonReadings(frame.scan.index, int(on_person.sum()), raised, kept)

    grid.insert = watched_insert
    results = []
    for f in frames:
        current.append(f)
        results.append(pipe.step(f.scan))
    return Run(frames, results, person, pipe)


@pytest.fixture(scope="module")
def runs() -> dict[bool, Run]:
    return {claims: _drive(claims) for claims in (True, False)}


def test_the_person_is_followed_as_a_mover_in_both_runs(runs):
    # Precondition: what differs below is the map's evidence, not the tracking.
    for claims, run in runs.items():
        movers = run.mover_scans()
        assert len(movers) >= 15, claims
        assert sum(run.person[k].readings for k in movers if k in run.person) >= 40, claims


def test_a_confirmed_movers_readings_add_no_occupied_evidence_to_the_map(runs):
    run = runs[True]
    seen = [run.person[k] for k in run.mover_scans() if k in run.person]
    readings = sum(p.readings for p in seen)
    # Measured: every one of them kept out, and not one cell raised (a reading that falls on a cell the
    # map already holds at its clamp, a wall's, is not claimed and raises nothing either).
    assert sum(p.kept_out for p in seen) >= 0.9 * readings
    assert sum(p.raised for p in seen) <= 0.05 * readings
    assert run.pipe.objects.counts()["readings_kept_out_of_map"] >= sum(p.kept_out for p in seen)


def test_without_claims_the_movers_readings_are_mapped_as_obstacles(runs):
    run = runs[False]
    seen = [run.person[k] for k in run.mover_scans() if k in run.person]
    readings = sum(p.readings for p in seen)
    assert sum(p.kept_out for p in seen) == 0
    assert sum(p.raised for p in seen) >= 0.9 * readings


def test_keeping_the_mover_out_leaves_the_rest_of_the_map_alone(runs):
    # The walls are the same map either way: the poses agree and the room's cells hold alike.
    a, b = (runs[c].pipe.slam for c in (True, False))
    (_, pa), (_, pb) = a.poses(), b.poses()
    assert np.abs(pa - pb).max() < 0.02
    walls = np.concatenate([r.localized.endpoints[f.hit[r.localized.beams] == 0]
                            for r, f in zip(runs[True].results[-5:], runs[True].frames[-5:])])
    held = [c.grid.read_readings(walls)[1].mean() for c in (a, b)]
    assert held[0] > 0.8 and abs(held[0] - held[1]) < 0.02


# ---------------------------------------------------------------- a mover that vanishes
VANISH_AFTER_S = 3.0  # the person walks this long, then is gone (out of view; hidden looks the same to the laser)


def _vanishing(report_hidden: bool) -> tuple[list[SimFrame], list[StepResult], Pipeline]:
    walker = PROPS[PERSON]
    props = [PROPS[0], Prop("person", walker.segments, on_s=walker.on_s, off_s=walker.on_s + VANISH_AFTER_S,
                            velocity_mps=walker.velocity_mps)]
    frames = simulate_run(props, POSES, dt_s=DT_S, seed=2, odom_sigma_xy_m=0.01, odom_sigma_theta_deg=0.3, **SCAN)
    pipe = Pipeline(load_config(overrides=[f"experimental.objects.tracking.report_hidden_movers={str(report_hidden).lower()}"]))
    return frames, [pipe.step(f.scan) for f in frames], pipe


@pytest.mark.parametrize("report_hidden", [False, True])
def test_a_mover_no_reading_shows_is_reported_only_with_report_hidden_movers(report_hidden):
    frames, results, _ = _vanishing(report_hidden)
    gone = next(k for k, f in enumerate(frames) if f.scan.stamp >= PROPS[PERSON].on_s + VANISH_AFTER_S)
    movers = {t.id for r in results[:gone] for t in r.tracks if t.kind == "mover"}
    assert movers, "precondition: the walker was confirmed a mover before it vanished"
    after = [t for r in results[gone:gone + 3] for t in r.tracks if t.id in movers]
    if report_hidden:
        # Still tracked through the misses it survives, and reported at its last position.
        assert after and all(t.missed > 0 for t in after)
    else:
        assert after == []


def test_a_missed_mover_whose_gate_holds_readings_is_still_reported():
    from types import SimpleNamespace

    from objectmap.types import Claim, TrackingStep, TrackObservation

    _, _, pipe = _vanishing(False)
    objects = pipe.objects
    need = objects.cfg.tracking.new_track_min_points
    # Mover 1 missed the scan with `need` readings inside its gate (a person beside a wall, whose readings
    # individuation left to the wall), mover 2 with one fewer; mover 3 was seen (it has a snapshot).
    endpoints = np.array([[0.05 * i, 0.0] for i in range(need)] + [[5.0 + 0.05 * i, 0.0] for i in range(need - 1)])
    observations = tuple(TrackObservation(track_id=k, snapshot=None, moving=True, position=np.array(c), missed=1,
                                          mover=True) for k, c in ((1, (0.0, 0.0)), (2, (5.0, 0.0))))
    claims = (Claim(1, np.array([0.05, 0.0]), 0.4), Claim(2, np.array([5.05, 0.0]), 0.4))
    step = TrackingStep(0.0, 0, observations, ())
    n = len(endpoints)
    free = SimpleNamespace(endpoints=endpoints, occupied=np.zeros(n, dtype=bool), labels=np.zeros(n, dtype=np.int8))
    assert objects._hidden(step, free, claims) == {2}
    # Without a claim the gate is its last radius plus the claim margin around its position.
    assert objects._hidden(step, free, ()) == {2}
    # Readings the grid holds occupied (the wall behind a mover that left) show no one.
    held = SimpleNamespace(endpoints=endpoints, occupied=np.ones(n, dtype=bool), labels=np.zeros(n, dtype=np.int8))
    assert objects._hidden(step, held, claims) == {1, 2}
