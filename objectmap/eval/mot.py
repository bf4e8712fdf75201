"""CLEAR MOT (Bernardin & Stiefelhagen 2008) with the leg_tracker benchmark protocol.

Multiple-object tracking is scored frame by frame against annotated
positions (Leigh et al. 2015, *Person Tracking and Following with 2D Laser
Scanners*, whose benchmark bags and script define the protocol used here):

1. **Continuity first.** Each correspondence (ground-truth id ↔ hypothesis
   id) of the previous evaluated frame is kept when both are still there and
   still within the gate (0.75 m), even if another hypothesis is now closer:
   a tracker that stays on its person is not penalised for a neighbour's
   better-placed estimate.
2. **Hungarian assignment** (``scipy.optimize.linear_sum_assignment``) of the
   remaining annotations and hypotheses, minimising the summed distance among
   pairs within the gate. Out-of-gate pairs cost more than any set of
   in-gate pairs, so the assignment first maximises the number of matches.
3. **Counting.** Unmatched annotations are misses, unmatched hypotheses false
   positives. An **id switch** is a ground-truth id matched to a different
   hypothesis id than at its last match (however long ago); it is counted
   once, when it happens — the new correspondence then carries on through
   step 1 without further penalty.

``MOTA = 1 − (misses + false positives + id switches) / annotations`` and
``MOTP`` is the mean distance of the matches (metres; lower is better).
Gates are strict (``d < 0.75``).

Two rule sets (``rules=``):

``"benchmark"`` — exactly the counting of the benchmark's own
``clear_mot/scripts/clear_mot.py`` (leg_tracker_benchmarks), which produced
the published numbers (Leigh et al. 2015, Table III):

* every frame counts, also one without annotation (its hypotheses are false
  positives);
* continuity: a correspondence hypothesis → person is remembered from the
  frame where it was last made (not only from the previous frame) until the
  hypothesis or the person is matched to someone else, and is kept whenever
  both are present and within the gate;
* the rest are assigned by the Hungarian method on the **raw** distances
  (pairs involving an already matched side cost 99999), and a pair is a match
  when its distance is within the gate — it minimises the summed distance, it
  does not maximise the number of matches first;
* a match is an id switch when its hypothesis was last matched to another
  person, or, for a hypothesis without a remembered correspondence, when its
  person is remembered with another hypothesis. ``matches − id switches`` is
  the script's "correct" count.

``"objectmap"`` — this project's earlier rules: frames without annotation are
skipped; continuity only from the previous evaluated frame; the assignment
maximises the number of in-gate matches before their summed distance; an id
switch is a person matched to another hypothesis than at its last match.

Under either rules a frame may name **don't-care** positions
(``MOTFrame.dc_xy``): people who are there but not scored (the standing
people when only walkers are scored). A hypothesis left unmatched within the
gate of one of them is neither a match nor a false positive.

**First sight.** For every scored person the result also gives the delay from
its first annotated frame to its first match, in frames and seconds
(``first_sight``); people never matched count as never found. Annotations
mark people the sensor sees (a simulation's truth counts a mover only while
3 beams hit it), so this is the delay from first sight to the tracker
reporting it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from objectmap.geometry import readonly

GATE_M = 0.75
RULES = ("benchmark", "objectmap")
# clear_mot.py's cost for a pair whose hypothesis or person is already matched.
_TAKEN_COST = 99999.0


@dataclass(frozen=True, eq=False)
class MOTFrame:
    """One evaluated instant: annotated objects and the tracker's hypotheses,
    both in one frame of reference (ids unique within each side)."""

    gt_ids: np.ndarray
    gt_xy: np.ndarray
    hyp_ids: np.ndarray
    hyp_xy: np.ndarray
    stamp: float = math.nan
    dc_xy: np.ndarray | None = None  # don't-care people: near them an unmatched hypothesis is no false positive

    def __post_init__(self) -> None:
        for ids, xy, side in (("gt_ids", "gt_xy", "ground truth"), ("hyp_ids", "hyp_xy", "hypotheses")):
            i = readonly(getattr(self, ids), np.int64).reshape(-1)
            p = readonly(np.asarray(getattr(self, xy), dtype=np.float64).reshape(-1, 2), np.float64)
            if len(i) != len(p):
                raise ValueError(f"MOT frame at {self.stamp}: {side} has {len(i)} ids but {len(p)} positions")
            if len(np.unique(i)) != len(i):
                raise ValueError(f"MOT frame at {self.stamp}: {side} ids are not unique: {i.tolist()}")
            if not np.all(np.isfinite(p)):
                raise ValueError(f"MOT frame at {self.stamp}: {side} has a non-finite position")
            object.__setattr__(self, ids, i)
            object.__setattr__(self, xy, p)
        dc = np.zeros((0, 2)) if self.dc_xy is None else np.asarray(self.dc_xy, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(dc)):
            raise ValueError(f"MOT frame at {self.stamp}: a don't-care position is not finite")
        object.__setattr__(self, "dc_xy", readonly(dc, np.float64))

    def false_positives(self, matched: np.ndarray, gate_m: float) -> tuple[int, int]:
        """(false positives, don't-cares) among the hypotheses not in ``matched`` (a boolean mask)."""
        free = self.hyp_xy[~matched]
        if len(self.dc_xy) == 0 or len(free) == 0:
            return len(free), 0
        d = np.hypot(free[:, None, 0] - self.dc_xy[None, :, 0], free[:, None, 1] - self.dc_xy[None, :, 1])
        near = (d < gate_m).any(axis=1)
        return int((~near).sum()), int(near.sum())


@dataclass(frozen=True)
class FirstSight:
    """How long the tracker took to report each scored person, from its first annotation.

    ``delays_frames``/``delays_s`` hold one entry per person matched at least
    once (frames from the first annotated frame to the first match); ``never``
    counts the people never matched. The quantiles (nearest rank) rank the
    never-found people last, so a median is "never" (None) when more than
    half were never found.
    """

    people: int
    never: int
    delays_frames: tuple[int, ...]
    delays_s: tuple[float, ...]

    def quantile(self, q: float, seconds: bool = False) -> float | None:
        """The q-quantile of the delay (nearest rank), never-found people ranked last; None if it falls on one."""
        if self.people == 0:
            return None
        values = sorted(self.delays_s if seconds else self.delays_frames)
        rank = max(math.ceil(q * self.people), 1) - 1
        if rank >= len(values):
            return None
        v = values[rank]
        return float(v) if math.isfinite(v) else None

    def to_dict(self) -> dict:
        return {
            "people": self.people, "never_found": self.never,
            "median_frames": self.quantile(0.5), "p90_frames": self.quantile(0.9),
            "median_s": self.quantile(0.5, True), "p90_s": self.quantile(0.9, True),
        }


class _FirstSightLog:
    """Per person: the first annotated frame and the first match (frame number and stamp)."""

    def __init__(self) -> None:
        self.first: dict[int, tuple[int, float]] = {}
        self.found: dict[int, tuple[int, float]] = {}

    def frame(self, n: int, f: MOTFrame, matched_gt: Iterable[int]) -> None:
        for g in f.gt_ids:
            self.first.setdefault(int(g), (n, f.stamp))
        for g in matched_gt:
            self.found.setdefault(int(g), (n, f.stamp))

    def result(self) -> FirstSight:
        frames, seconds = [], []
        for g, (n0, t0) in self.first.items():
            if g in self.found:
                n1, t1 = self.found[g]
                frames.append(n1 - n0)
                seconds.append(t1 - t0 if math.isfinite(t1 - t0) else math.inf)
        return FirstSight(len(self.first), len(self.first) - len(frames), tuple(frames), tuple(seconds))


@dataclass(frozen=True, eq=False)
class MOTResult:
    """CLEAR MOT totals over the evaluated frames (see module docstring).

    ``mota`` is NaN when there is no annotation, ``motp_m`` when there is no
    match. ``distances_m`` holds every match's distance, in frame order.
    ``extra`` carries counts specific to how the frames were built (e.g.
    annotations that fell between scans), shown alongside.
    """

    frames: int
    skipped_frames: int
    annotations: int
    hypotheses: int
    matches: int
    misses: int
    false_positives: int
    id_switches: int
    mota: float
    motp_m: float
    gate_m: float
    distances_m: np.ndarray
    extra: Mapping[str, float] = field(default_factory=dict)
    rules: str = "objectmap"
    dont_care: int = 0  # unmatched hypotheses near a don't-care person (neither matches nor false positives)
    first_sight: FirstSight = FirstSight(0, 0, (), ())

    def metrics(self, prefix: str = "tracking") -> dict[str, float]:
        """Flat ``{prefix.name: float}`` (the names listed in :mod:`objectmap.eval.all`)."""
        keys = ("mota", "motp_m", "misses", "false_positives", "id_switches", "matches", "annotations", "frames")
        return {f"{prefix}.{k}": float(getattr(self, k)) for k in keys}

    def to_dict(self) -> dict:
        out = {
            k: getattr(self, k)
            for k in ("frames", "skipped_frames", "annotations", "hypotheses", "matches", "misses",
                      "false_positives", "id_switches", "gate_m")
        }
        out["rules"] = self.rules
        out["hypotheses_on_dont_care"] = self.dont_care
        out["first_sight"] = self.first_sight.to_dict()
        out["mota"] = None if math.isnan(self.mota) else self.mota
        out["motp_m"] = None if math.isnan(self.motp_m) else self.motp_m
        out.update({k: float(v) for k, v in self.extra.items()})
        return out

    def to_markdown(self) -> str:
        mota = "–" if math.isnan(self.mota) else f"{100 * self.mota:.1f} %"
        motp = "–" if math.isnan(self.motp_m) else f"{self.motp_m:.3f} m"
        rows = [
            ("MOTA", mota), ("MOTP", motp), ("annotations", self.annotations), ("matches", self.matches),
            ("misses", self.misses), ("false positives", self.false_positives), ("id switches", self.id_switches),
            ("evaluated frames", f"{self.frames} (skipped without annotation: {self.skipped_frames})"),
            ("hypotheses in them", self.hypotheses), ("gate", f"{self.gate_m:g} m"),
            ("counting rules", self.rules),
        ]
        if self.dont_care:
            rows.append(("hypotheses on don't-care people", self.dont_care))
        fs = self.first_sight
        if fs.people:
            def show(v, unit):
                return "never" if v is None else f"{v:.3g}{unit}"
            rows.append(("first sight → first match, median / p90",
                         f"{show(fs.quantile(0.5), ' frames')} / {show(fs.quantile(0.9), ' frames')} "
                         f"({show(fs.quantile(0.5, True), ' s')} / {show(fs.quantile(0.9, True), ' s')}; "
                         f"{fs.never} of {fs.people} never)"))
        rows += [(k.replace("_", " "), f"{v:g}") for k, v in self.extra.items()]
        return "| CLEAR MOT | value |\n| --- | --- |\n" + "".join(f"| {k} | {v} |\n" for k, v in rows)


def clear_mot(
    frames: Iterable[MOTFrame | Sequence],
    *,
    gate_m: float = GATE_M,
    extra: Mapping[str, float] | None = None,
    rules: str = "objectmap",
) -> MOTResult:
    """Score a sequence of frames, each a :class:`MOTFrame` or a tuple
    ``(gt_ids, gt_xy, hyp_ids, hyp_xy)``, in time order, with the ``rules``
    of the module docstring."""
    if not (gate_m > 0 and math.isfinite(gate_m)):
        raise ValueError(f"gate_m must be a positive distance, got {gate_m}")
    if rules not in RULES:
        raise ValueError(f"rules must be one of {RULES}, got {rules!r}")
    if rules == "benchmark":
        return _clear_mot_benchmark(frames, gate_m, dict(extra or {}))
    previous: dict[int, int] = {}  # gt id -> hyp id, correspondences of the last evaluated frame
    last_match: dict[int, int] = {}  # gt id -> hyp id at its most recent match
    n_frames = skipped = annotations = hypotheses = misses = fps = switches = dont_care = 0
    distances: list[np.ndarray] = []
    sight = _FirstSightLog()
    for n, f in enumerate(frames):
        if not isinstance(f, MOTFrame):
            f = MOTFrame(*f)
        n_gt, n_hyp = len(f.gt_ids), len(f.hyp_ids)
        if n_gt == 0:
            skipped += 1
            continue
        n_frames += 1
        annotations += n_gt
        hypotheses += n_hyp
        d = np.hypot(f.gt_xy[:, None, 0] - f.hyp_xy[None, :, 0], f.gt_xy[:, None, 1] - f.hyp_xy[None, :, 1])
        match = np.full(n_gt, -1, dtype=np.int64)  # hyp index per annotation
        if previous and n_hyp:
            gt_pos = {int(g): i for i, g in enumerate(f.gt_ids)}
            hyp_pos = {int(h): j for j, h in enumerate(f.hyp_ids)}
            for g, h in previous.items():
                i, j = gt_pos.get(g), hyp_pos.get(h)
                if i is not None and j is not None and d[i, j] < gate_m:
                    match[i] = j
        free_gt = np.flatnonzero(match < 0)
        taken = np.zeros(n_hyp, dtype=bool)
        taken[match[match >= 0]] = True
        free_hyp = np.flatnonzero(~taken)
        if len(free_gt) and len(free_hyp):
            sub = d[np.ix_(free_gt, free_hyp)]
            big = gate_m * (min(sub.shape) + 1)  # more than any set of in-gate pairs costs
            r, c = linear_sum_assignment(np.where(sub < gate_m, sub, big))
            ok = sub[r, c] < gate_m
            match[free_gt[r[ok]]] = free_hyp[c[ok]]
        matched = np.flatnonzero(match >= 0)
        misses += n_gt - len(matched)
        hyp_matched = np.zeros(n_hyp, dtype=bool)
        hyp_matched[match[matched]] = True
        fp, dc = f.false_positives(hyp_matched, gate_m)
        fps, dont_care = fps + fp, dont_care + dc
        distances.append(d[matched, match[matched]])
        sight.frame(n, f, f.gt_ids[matched])
        previous = {}
        for i in matched:
            g, h = int(f.gt_ids[i]), int(f.hyp_ids[match[i]])
            if last_match.get(g, h) != h:
                switches += 1
            last_match[g] = h
            previous[g] = h
    return _result(n_frames, skipped, annotations, hypotheses, misses, fps, switches, distances, gate_m,
                   dict(extra or {}), "objectmap", dont_care, sight.result())


def _clear_mot_benchmark(frames: Iterable[MOTFrame | Sequence], gate_m: float, extra: dict) -> MOTResult:
    remembered: dict[int, int] = {}  # hyp id -> gt id of its last match, until either side re-matches
    n_frames = annotations = hypotheses = misses = fps = switches = dont_care = 0
    distances: list[np.ndarray] = []
    sight = _FirstSightLog()
    for n, f in enumerate(frames):
        if not isinstance(f, MOTFrame):
            f = MOTFrame(*f)
        n_gt, n_hyp = len(f.gt_ids), len(f.hyp_ids)
        n_frames += 1
        annotations += n_gt
        hypotheses += n_hyp
        d = np.hypot(f.gt_xy[:, None, 0] - f.hyp_xy[None, :, 0], f.gt_xy[:, None, 1] - f.hyp_xy[None, :, 1])
        match = np.full(n_hyp, -1, dtype=np.int64)  # gt index per hypothesis
        gt_pos = {int(g): i for i, g in enumerate(f.gt_ids)}
        for j, h in enumerate(f.hyp_ids):
            i = gt_pos.get(remembered.get(int(h), -1))
            if i is not None and d[i, j] < gate_m:
                match[j] = i
        if n_gt and n_hyp:
            gt_taken = np.zeros(n_gt, dtype=bool)
            gt_taken[match[match >= 0]] = True
            cost = np.where((match >= 0)[None, :] | gt_taken[:, None], _TAKEN_COST, d)
            r, c = linear_sum_assignment(cost)
            ok = cost[r, c] < gate_m
            match[c[ok]] = r[ok]
        matched = np.flatnonzero(match >= 0)
        misses += n_gt - len(matched)
        fp, dc = f.false_positives(match >= 0, gate_m)
        fps, dont_care = fps + fp, dont_care + dc
        distances.append(d[match[matched], matched])
        sight.frame(n, f, f.gt_ids[match[matched]])
        pairs = [(int(f.hyp_ids[j]), int(f.gt_ids[match[j]])) for j in matched]
        remembered_gt = set(remembered.values())
        for h, g in pairs:
            if h in remembered:
                switches += remembered[h] != g
            elif g in remembered_gt:
                switches += 1
        hyp_now, gt_now = {h for h, _ in pairs}, {g for _, g in pairs}
        remembered = {h: g for h, g in remembered.items() if h not in hyp_now and g not in gt_now}
        remembered.update(pairs)
    extra.setdefault("correct assignments (matches - id switches)", sum(map(len, distances)) - switches)
    return _result(n_frames, 0, annotations, hypotheses, misses, fps, switches, distances, gate_m, extra, "benchmark",
                   dont_care, sight.result())


def _result(n_frames, skipped, annotations, hypotheses, misses, fps, switches, distances, gate_m, extra, rules,
            dont_care=0, first_sight=None) -> MOTResult:
    """The counts of either protocol's loop as a :class:`MOTResult` (MOTA, MOTP from the matched distances)."""
    dist = np.concatenate(distances) if distances else np.zeros(0)
    n_match = len(dist)
    return MOTResult(
        frames=n_frames,
        skipped_frames=skipped,
        annotations=annotations,
        hypotheses=hypotheses,
        matches=n_match,
        misses=misses,
        false_positives=fps,
        id_switches=switches,
        mota=1.0 - (misses + fps + switches) / annotations if annotations else math.nan,
        motp_m=float(dist.mean()) if n_match else math.nan,
        gate_m=float(gate_m),
        distances_m=readonly(dist, np.float64),
        extra=extra,
        rules=rules,
        dont_care=dont_care,
        first_sight=first_sight or FirstSight(0, 0, (), ()),
    )
