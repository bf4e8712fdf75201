"""What changed since an earlier session: its objects against what this session sees.

The paper's world description keeps a classified object in its place after
its tracker ends (object permanence of a known object that is merely out of
sight). Across sessions (``objectmap run LOG --from RUN``) the *object
library* carries that on: the objects the earlier sessions classified, each
with its category, position and hull in the map frame, saved with the run's
state (``state.json``, section ``objects``).

A new session then says, for each known object, what became of it
(``changes.json``):

* **unchanged**: an object was classified within ``same_place_m`` of where
  it stood, and the two models explain each other (the mean of the paper's
  d_D both ways at most δ_M): the same object, whatever it is classified as
  now (a chair seen from fewer sides may join another category);
* **moved**: its place was seen empty, or another object was classified
  there, and an object of its category, known to no earlier session, was
  classified elsewhere; the nearest such is taken to be it (two objects of one
  category cannot be told apart by shape: a bin taken away and another one
  put elsewhere reads as the bin moved);
* **gone**: its place was seen empty or taken, and nothing of its category is
  new;
* **present**: beams kept returning from its surface, but nothing was
  classified there (seen, not recognised);
* **unobserved**: this session never looked at its place.

An object this session classified that matches no known one is **added**.

Evidence is collected per scan from the beams alone, so it works against a
frozen map (``--localize``) as well as a continued one: the known object's
surface points (its shape model, thinned to ``_THIN_M``) are projected into
the scan. A point is *hit* when one of the three beams nearest its bearing
returns within ``SEE_THROUGH_M`` of it (a chair leg is narrower than the gap
between two beams a few metres away), *seen through* when all three return
beyond it, and says nothing when a nearer return hides it. A scan sees the
place *occupied* when ``min_points`` of its points are hit, and *empty* when
none is and ``min_points`` are seen through: a model holds points where
nothing is (between a chair's legs, a return that mixed two surfaces), so a
share of the points would say "gone" of a chair that stands there. The
verdicts need ``min_scans`` such scans.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from objectmap.config import ChangesConfig
from objectmap.errors import InputError
from objectmap.objects.dissimilarity import d_D
from objectmap.objects.individuation import nearest_beams
from objectmap.objects.scene import DECIMALS, TrackRecord, convex_hull
from objectmap.objects.tracking import SEE_THROUGH_M
from objectmap.types import LocalizedScan

LIBRARY_FORMAT = "objectmap-objects"
LIBRARY_VERSION = 1  # of the library and of changes.json
CHANGES_FORMAT = "objectmap-changes"
_THIN_M = 0.05  # a known object's surface points are kept one per cell of this size
STATUSES = ("unchanged", "moved", "gone", "present", "unobserved")


class LibraryError(InputError):
    """An object library that cannot be read: names the file and what was expected."""


@dataclass(frozen=True, eq=False)
class KnownObject:
    """One object of the library: ``track_id`` is its tracker's id in session ``run_id`` (the one that last
    classified it); ``position``, ``hull`` (counter-clockwise vertices) and ``points`` (its surface, thinned)
    are in the map frame, metres."""

    track_id: int
    category: int
    position: tuple[float, float]
    hull: np.ndarray
    points: np.ndarray
    run_id: str | None = None

    def to_json(self) -> dict:
        def pts(a):
            return np.round(np.asarray(a, dtype=np.float64), DECIMALS).tolist()

        return {"id": self.track_id, "run_id": self.run_id, "category": self.category,
                "position": [round(float(v), DECIMALS) for v in self.position], "hull": pts(self.hull),
                "points": pts(self.points)}


def library_json(objects: Sequence[KnownObject]) -> dict:
    return {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION, "objects": [o.to_json() for o in objects]}


def read_library(data, source) -> tuple[KnownObject, ...]:
    """The objects of a library's JSON (:func:`library_json`); ``source`` names the file in errors."""
    if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
        raise LibraryError(f"{source}: objects: expected an object library (format {LIBRARY_FORMAT!r})")
    if data.get("version") != LIBRARY_VERSION:
        raise LibraryError(f"{source}: objects: library version {data.get('version')!r}, this objectmap reads "
                           f"version {LIBRARY_VERSION}")
    items = data.get("objects")
    if not isinstance(items, list):
        raise LibraryError(f"{source}: objects.objects: expected a list of objects")
    out = []
    for i, o in enumerate(items):
        where = f"{source}: objects.objects[{i}]"
        try:
            pos = tuple(float(v) for v in o["position"])
            hull = np.asarray(o["hull"], dtype=np.float64).reshape(-1, 2)
            points = np.asarray(o["points"], dtype=np.float64).reshape(-1, 2)
            tid, category = o["id"], o["category"]
            run_id = o.get("run_id")
        except (TypeError, KeyError, ValueError) as exc:
            raise LibraryError(f"{where}: expected id, category, position [x, y], hull and points [[x, y], ...] "
                               f"({exc})") from None
        if (not isinstance(tid, int) or not isinstance(category, int) or isinstance(category, bool) or len(pos) != 2
                or not all(math.isfinite(v) for v in pos) or not np.isfinite(hull).all() or not np.isfinite(points).all()
                or not (run_id is None or isinstance(run_id, str))):
            raise LibraryError(f"{where}: expected an integer id and category, a finite position [x, y], hull and "
                               "points, and a run_id string or null")
        here = np.array([pos])
        out.append(KnownObject(tid, category, pos, hull if len(hull) else here, points if len(points) else here, run_id))
    return tuple(out)


def objects_of(records: Sequence[TrackRecord], same_place_m: float, run_id: str | None) -> list[KnownObject]:
    """The objects a session classified, one per object: trackers of one category whose positions lie within
    ``same_place_m`` of each other are one object seen again (its tracker ended and another took it up), and
    the one that saw it last stands for it."""
    found: list[KnownObject] = []
    for r in sorted((r for r in records if r.category is not None), key=lambda r: r.last_stamp, reverse=True):
        pos = (float(r.position[0]), float(r.position[1]))
        if any(k.category == r.category and math.dist(k.position, pos) <= same_place_m for k in found):
            continue
        pts = r.shape_points if r.shape_points is not None else np.asarray([pos])
        found.append(KnownObject(r.track_id, int(r.category), pos, convex_hull(pts), thinned(pts), run_id))
    return sorted(found, key=lambda k: k.track_id)


def thinned(points: np.ndarray) -> np.ndarray:
    """One point per _THIN_M cell (the first), in the order given."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    _, first = np.unique(np.floor(p / _THIN_M).astype(np.int64), axis=0, return_index=True)
    return p[np.sort(first)]


class ChangeDetection:
    """The known objects of earlier sessions, watched scan by scan (see module doc)."""

    def __init__(self, known: Sequence[KnownObject], cfg: ChangesConfig | None = None, *, epsilon_m: float = 0.1,
                 delta_M: float = 0.5) -> None:
        """``epsilon_m`` and ``delta_M``: the shape stage's ε of d_D and δ_M, by which an object classified where a
        known one stood is that object (their models explain each other) or another one."""
        self.cfg = cfg or ChangesConfig()
        self.epsilon_m, self.delta_M = epsilon_m, delta_M
        self.known = tuple(known)
        self._points = [np.asarray(k.points, dtype=np.float64).reshape(-1, 2) for k in self.known]
        self._all = np.concatenate(self._points) if self._points else np.empty((0, 2))
        self._owner = np.repeat(np.arange(len(self.known)), [len(p) for p in self._points])
        self._centres = np.array([k.position for k in self.known], dtype=np.float64).reshape(-1, 2)
        self._reach = np.array([np.hypot(*(p - c).T).max() if len(p) else 0.0
                                for p, c in zip(self._points, self._centres)])
        self.empty = np.zeros(len(self.known), dtype=np.int64)  # scans that saw each place empty
        self.occupied = np.zeros(len(self.known), dtype=np.int64)  # scans that saw something there

    def observe(self, scan: LocalizedScan) -> None:
        """One scan's evidence about each known object's place (a scan whose pose is not trusted gives none)."""
        if not len(self._all):
            return
        raw = scan.scan
        # Only the objects within the laser's reach: per-scan work grows with the objects near the robot.
        near = np.hypot(*(self._centres - (scan.pose.x, scan.pose.y)).T) < raw.max_range + self._reach
        if not near.any():
            return
        mine = near[self._owner]
        owner = self._owner[mine]
        found = nearest_beams(scan, self._all[mine])
        if found is None:
            return
        dist, centre, full = found
        n = raw.num_beams
        in_reach = dist < raw.max_range
        hit = np.zeros(len(dist), dtype=bool)
        through = in_reach.copy()
        for k in (-1, 0, 1):
            beam = centre + k
            if full:
                beam %= n
            inside = (beam >= 0) & (beam < n)
            b = np.where(inside, beam, 0)
            valid = inside & raw.valid[b]
            r = np.where(valid, raw.ranges[b], 0.0)
            hit |= in_reach & valid & (np.abs(r - dist) <= SEE_THROUGH_M)
            through &= valid & (r > dist + SEE_THROUGH_M)
        m = len(self.known)
        n_through = np.bincount(owner, weights=through, minlength=m)
        n_hit = np.bincount(owner, weights=hit, minlength=m)
        need = self.cfg.min_points
        self.occupied += n_hit >= need
        self.empty += (n_hit == 0) & (n_through >= need)

    def _same_shape(self, known: KnownObject, now: KnownObject) -> bool:
        """Whether two models of objects at one place are of one object. Both were built from many views, so
        each must explain the other: d_D alone is asymmetric (a snapshot inside a model is fully explained),
        and a small object standing where a large one stood would pass for it."""
        eps = self.epsilon_m
        return 0.5 * (d_D(now.points, known.points, eps) + d_D(known.points, now.points, eps)) <= self.delta_M

    def report(self, now: Sequence[KnownObject]) -> tuple[dict, list[KnownObject]]:
        """``changes.json``'s content and the library after this session, given the objects it classified."""
        cfg = self.cfg
        known = self.known
        status = ["unobserved"] * len(known)
        pair: dict[int, int] = {}  # known index -> now index
        taken: set[int] = set()
        # The same object where it stood, whatever it is classified as now: the two models explain each other
        # (the mean of d_D both ways ≤ δ_M); nearest pairs first, one of its own category before another.
        close = sorted((o.category != k.category, math.dist(k.position, o.position), i, j)
                       for i, k in enumerate(known) for j, o in enumerate(now)
                       if math.dist(k.position, o.position) <= cfg.same_place_m)
        for _, _, i, j in close:
            if i not in pair and j not in taken and self._same_shape(known[i], now[j]):
                pair[i], status[i] = j, "unchanged"
                taken.add(j)
        for i, k in enumerate(known):
            if i in pair:
                continue
            # Another object classified where it stood has taken its place.
            replaced = any(math.dist(k.position, o.position) <= cfg.same_place_m for o in now)
            if replaced or (self.empty[i] >= cfg.min_scans and self.empty[i] > self.occupied[i]):
                status[i] = "gone"
            elif self.occupied[i] >= cfg.min_scans:
                status[i] = "present"
        # A known object gone from its place and a new one of its category elsewhere: the nearest such is it,
        # moved (one at its own place failed the shape test: another object of the category).
        new = [j for j in range(len(now)) if j not in taken]
        moves = sorted((math.dist(known[i].position, now[j].position), i, j) for i in range(len(known))
                       if status[i] == "gone" for j in new if now[j].category == known[i].category
                       and math.dist(known[i].position, now[j].position) > cfg.same_place_m)
        for _, i, j in moves:
            if status[i] == "gone" and j not in taken:
                pair[i], status[i] = j, "moved"
                taken.add(j)
        entries = []
        library: list[KnownObject] = []
        for i, k in enumerate(known):
            j = pair.get(i)
            e = {"known": k.to_json(), "status": status[i], "scans_empty": int(self.empty[i]),
                 "scans_occupied": int(self.occupied[i])}
            if j is not None:
                e["now"] = now[j].to_json()
                e["moved_m"] = round(math.dist(k.position, now[j].position), DECIMALS)
                library.append(now[j])
            elif status[i] != "gone":
                library.append(k)  # still where it was, as far as this session knows
            entries.append(e)
        added = [now[j] for j in range(len(now)) if j not in taken]
        library += added
        counts = {s: status.count(s) for s in STATUSES}
        counts["added"] = len(added)
        return ({"format": CHANGES_FORMAT, "version": LIBRARY_VERSION, "known": entries,
                 "added": [o.to_json() for o in added], "counts": counts},
                sorted(library, key=lambda o: (o.run_id or "", o.track_id)))
