"""The object stages of the paper, in order, for one scan.

individuation → tracking → image description → categorization, then the
world description. Each stage is its own module; this one only says what
happens to a scan and keeps the per-stage timings.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from objectmap.config import ObjectsConfig
from objectmap.objects.categorization import CategoryLibrary
from objectmap.objects.changes import ChangeDetection, KnownObject, objects_of
from objectmap.objects.individuation import Individuation, claimable_readings, seen_through
from objectmap.objects.scene import (
    TrackHistory,
    build_scene,
    categories_json,
    objects_json,
)
from objectmap.objects.shape import ImageDescription, ModelStatus, PoseLookup
from objectmap.objects.tracking import SEE_THROUGH_M, make_tracking
from objectmap.types import LocalizedScan, Pose, ReadingLabel, Snapshot, TrackingStep, TrackStatus


@dataclass(frozen=True, eq=False)
class ObjectsStep:
    """What the object stages made of one scan."""

    snapshots: tuple[Snapshot, ...]
    tracking: TrackingStep
    models: dict[int, ModelStatus]
    tracks: tuple[TrackStatus, ...]
    labels: np.ndarray  # each reading's label as the object stages left it (in an object's snapshot: dynamic)
    keep_out: np.ndarray  # readings the map must not learn as structure (with claims: movers' and young trackers')


class ObjectDiscovery:
    """The paper's four stages behind one ``step(localized_scan)``."""

    def __init__(
        self,
        cfg: ObjectsConfig | None = None,
        *,
        poses: PoseLookup | None = None,
        categories: CategoryLibrary | None = None,
        no_return_free_m: float = 8.0,
        known: tuple[KnownObject, ...] | None = None,
    ) -> None:
        """``known``: the object library of the session this one starts from (``--from``), whose categories are
        ``categories``; this session then reports what became of each (changes.json)."""
        self.cfg = cfg or ObjectsConfig()
        self.individuation = Individuation(self.cfg.individuation)
        self.tracking = make_tracking(self.cfg.tracking, self.cfg.shape)
        self.description = ImageDescription(
            self.cfg.shape, poses if self.cfg.shape.align_with_slam else None, no_return_free_m=no_return_free_m
        )
        self.library = categories or CategoryLibrary(self.cfg.categorization, epsilon_m=self.cfg.shape.epsilon_m)
        self.history = TrackHistory()
        self.changes = None if known is None else ChangeDetection(
            known, self.cfg.changes, epsilon_m=self.cfg.shape.epsilon_m, delta_M=self.cfg.shape.delta_M)
        self.times: dict[str, float] = defaultdict(float)
        self._classifications: dict[str, int] = defaultdict(int)
        self._snapshots = 0
        self._first_sight = 0  # snapshots found at first sight
        self._claimed = 0  # snapshots a mover claimed
        self._readings_dynamic = 0  # readings labelled dynamic as the object stages left them
        self._readings_kept_out = 0  # movers' readings kept out of the grid's occupied evidence
        self._last: LocalizedScan | None = None
        self._radius: dict[int, float] = {}  # last snapshot radius per live tracker, reported through misses

    def step(self, scan: LocalizedScan) -> ObjectsStep:
        t0 = time.perf_counter()
        ind_cfg = self.cfg.individuation
        claims = self.tracking.claims(scan.scan.stamp, ind_cfg.claim_margin_m) if ind_cfg.claims else ()
        found = self.individuation.individuate(scan, claims, self.tracking.others() if claims else None)
        snapshots = found.snapshots
        t1 = time.perf_counter()
        tracking = self.tracking.step(snapshots, scan.scan.stamp, scan.scan.index,
                                      hold=not self.individuation.trusts(scan),
                                      sees_through=partial(seen_through, scan, margin_m=SEE_THROUGH_M))
        labels = found.labels  # individuation's own array
        for obs in tracking.observations:
            # A first sight belongs to an object once its tracker has shown motion against free space.
            if obs.proven and obs.snapshot is not None and obs.snapshot.first_sight:
                labels[obs.snapshot.readings] = ReadingLabel.DYNAMIC
        keep_out = np.zeros(len(scan.labels), dtype=bool)
        if ind_cfg.claims:
            for obs in tracking.observations:
                # The map learns nothing from a tracker still undecided (young) or seen to move.
                if (obs.mover or obs.young) and obs.snapshot is not None and obs.snapshot.readings is not None:
                    keep_out[obs.snapshot.readings] = True
        # A tracker born at first sight that has not shown motion against free space yet is most likely a wall
        # or a pillar coming into view: it is tracked (tracks.jsonl, kind "unknown") but not described.
        described = tracking
        if not all(o.proven for o in tracking.observations):
            described = replace(tracking, observations=tuple(o for o in tracking.observations if o.proven))
        t2 = time.perf_counter()
        models = self.description.step(described, scan)
        t3 = time.perf_counter()
        self._categorize(models)
        t4 = time.perf_counter()
        self.history.update(described, self._current(models))
        tracks = self._statuses(tracking, models, self._hidden(tracking, scan, claims))
        if self.changes is not None and self.individuation.trusts(scan):
            self.changes.observe(scan)
        t5 = time.perf_counter()
        for name, a, b in (
            ("individuation", t0, t1),
            ("tracking", t1, t2),
            ("shape", t2, t3),
            ("categorization", t3, t4),
            ("scene", t4, t5),
        ):
            self.times[name] += b - a
        self._snapshots += len(snapshots)
        self._readings_dynamic += int(np.count_nonzero(labels == ReadingLabel.DYNAMIC))
        self._readings_kept_out += int(np.count_nonzero(keep_out))
        self._first_sight += sum(s.first_sight for s in snapshots)
        self._claimed += sum(s.claimant is not None for s in snapshots)
        self._last = scan
        return ObjectsStep(snapshots, tracking, models, tracks, labels, keep_out)

    def _categorize(self, models: dict[int, ModelStatus]) -> None:
        """A complete model founds or joins a category; an incomplete one that
        already covers enough bearings may join one (d' of a subset is 0), but
        never founds one (paper §Categorization)."""
        need = self.cfg.categorization.incomplete_min_buckets
        for tid, m in models.items():
            # Only when the model filled a new bucket (completing is filling the
            # last): in between its image could change but not its coverage.
            if m.category is not None or not m.grew or not m.snapshots:
                continue
            if not m.complete and m.buckets_filled < need:
                continue
            image = self.description.standard_image(tid)
            result = self.library.classify(image, m.complete, member=tid)
            self._classifications[result.status] += 1
            self.description.apply_classification(tid, result.status, result.category)

    def _current(self, models: dict[int, ModelStatus]) -> dict[int, ModelStatus]:
        # A classification made this frame is not in the status computed before it.
        out = {}
        for tid, m in models.items():
            category = self.description.category_of(tid)
            out[tid] = m if category == m.category else _with_category(m, category)
        return out

    def _hidden(self, tracking: TrackingStep, scan: LocalizedScan, claims) -> set[int]:
        """Movers that missed this scan and that no reading of it shows: fewer than ``new_track_min_points``
        of its readings the grid does not hold occupied lie within the gate they claimed (or, without claims,
        within their last radius plus the claim margin); the wall behind a mover that left is held, a person
        is not. Annotators, and a simulation's truth, mark only the people a scan sees."""
        if self.cfg.tracking.report_hidden_movers:
            return set()
        missed = [o for o in tracking.observations if o.mover and o.snapshot is None]
        if not missed:
            return set()
        gates = {c.track_id: (np.asarray(c.centre, dtype=np.float64), c.radius) for c in claims}
        margin = self.cfg.individuation.claim_margin_m
        pts = scan.endpoints[claimable_readings(scan)]
        need = self.cfg.tracking.new_track_min_points
        hidden = set()
        for o in missed:
            centre, radius = gates.get(o.track_id, (np.asarray(o.position, dtype=np.float64),
                                                    self._radius.get(o.track_id, 0.0) + margin))
            if np.count_nonzero(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) <= radius) < need:
                hidden.add(o.track_id)
        return hidden

    def _statuses(self, tracking: TrackingStep, models: dict[int, ModelStatus],
                  hidden: set[int] = frozenset()) -> tuple[TrackStatus, ...]:
        out = []
        for tid in tracking.ended:
            self._radius.pop(tid, None)
        for obs in tracking.observations:
            if obs.track_id in tracking.ended or obs.track_id in hidden:
                continue
            m = models.get(obs.track_id)
            snap = obs.snapshot
            if snap is not None:
                self._radius[obs.track_id] = float(snap.radius)
            category = self.description.category_of(obs.track_id)
            state = "classified" if category is not None else (m.state if m is not None else "tracking")
            velocity = obs.velocity
            out.append(
                TrackStatus(
                    id=obs.track_id,
                    x=float(obs.position[0]),
                    y=float(obs.position[1]),
                    radius=self._radius[obs.track_id],
                    moving=bool(obs.moving),
                    state=state,
                    category=category,
                    vx=None if velocity is None else float(velocity[0]),
                    vy=None if velocity is None else float(velocity[1]),
                    age=obs.age,
                    missed=obs.missed,
                    kind=self.history.kind_of(obs.track_id),
                )
            )
        return tuple(out)

    def finish(self) -> None:
        """End of the log: close every live tracker and release its model
        (classified models are retained).

        The world description is *not* told that these trackers ended: the
        log stopped, their objects did not, and ``scene.json`` (written after
        this) describes the world at the last scan — the pedestrian of
        Figure 5(d) with its trajectory, still objects not yet classified.
        """
        t0 = time.perf_counter()
        ended = self.tracking.close()
        if ended and self._last is not None:
            final = TrackingStep(self._last.scan.stamp, self._last.scan.index, (), tuple(ended))
            self.description.step(final, self._last)
        self.times["tracking"] += time.perf_counter() - t0

    # ---------------------------------------------------------- outputs
    def counts(self) -> dict[str, int]:
        finished = self.tracking.finished()
        return {
            "snapshots": self._snapshots,
            "snapshots_first_sight": self._first_sight,
            "snapshots_claimed": self._claimed,
            "readings_dynamic_individuated": self._readings_dynamic,
            "readings_kept_out_of_map": self._readings_kept_out,
            "trackers": len(self.history.records()),
            "trackers_finished": len(finished),
            "categories": len(self.library.categories),
            "model_alignments": self.description.alignments,
            "model_alignments_deferred": self.description.alignments_deferred,
            **{f"classifications_{k}": v for k, v in sorted(self._classifications.items())},
        }

    def object_library(self, run_id: str | None = None) -> tuple[list[KnownObject], dict | None]:
        """The objects this session classified and, when it started from a library, what became of that one's:
        (the library after this session, ``changes.json``'s content or None). ``run_id`` marks this session's
        objects in the library."""
        now = objects_of(self.history.records(), self.cfg.changes.same_place_m, run_id)
        if self.changes is None:
            return now, None
        changes, library = self.changes.report(now)
        return library, changes

    def outputs(self, slam, changes: dict | None = None) -> dict[str, dict]:
        """``scene.json``, ``objects.json`` and ``categories.json`` contents, and ``changes.json``'s when given
        (the second half of :meth:`object_library`)."""
        records = self.history.records()
        grid = slam.grid
        stamps, poses = slam.poses()
        robot = Pose.from_array(poses[-1]) if len(poses) else Pose()
        scene = build_scene(
            grid.cell_labels(), grid.origin, grid.resolution, robot, records, float(stamps[-1]) if len(stamps) else None
        )
        return {
            "scene.json": scene.to_json(),
            "objects.json": objects_json(records),
            "categories.json": categories_json(self.library),
            **({} if changes is None else {"changes.json": changes}),
        }


def _with_category(m: ModelStatus, category: int | None) -> ModelStatus:
    return replace(m, category=category, state="classified" if category is not None else m.state)
