"""Online categorization of standard shape images (Modayil & Kuipers, §Categorization).

Two aligned shape images V and W are compared snapshot by snapshot:

    d'(V, W) = 1/|V| Σ_{v ∈ V} min_{w ∈ W} d_D(v, w)        (asymmetric)
    d_C(V, W) = max(d'(V, W), d'(W, V))                       (symmetric)

d'(V, W) asks "is each view in V one that W could have produced?", so a V
made of a subset of W's snapshots scores 0; that is what makes an
*incomplete* model comparable with a complete category. d_C also asks the
converse, so two complete images are close only if each explains the other.

Classification against the library (threshold δ_C, strict "< δ_C" for
"within"): exactly one category within δ_C → that category; several →
uncertain; none → a new category, founded on this image — but only for a
complete image (an incomplete one is "unknown": it is never a category's
founding image). Complete images are compared with d_C, incomplete ones with
d'(instance, category). Each instance is compared in both of its canonical
180° turns and the smaller distance kept (see :mod:`objectmap.objects.image`).

An incomplete image is compared in its own canonical frame; a partial view
can have a different primary axis than the whole object, so d' is only
meaningful when the canonical frames agree. Registering partial views against
each category is left for later.

Distances to the library are filtered by a cheap lower bound and refined
exactly only where the bound is below δ_C (:meth:`CategoryLibrary.distances`);
the categories' KD-trees are cached and rebuilt only when a category is
added. The library persists as JSON (never pickle), written atomically, with
a format name and version.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from objectmap.config import CategorizationConfig
from objectmap.errors import InputError
from objectmap.io.atomic import write_json
from objectmap.objects.image import StandardImage
from objectmap.userfile import load_json_file
from objectmap.objects.dissimilarity import PointGroups, d_D_table, d_D_to_union

FORMAT_NAME = "objectmap-categories"
FORMAT_VERSION = 1

CLASSIFIED = "classified"
UNCERTAIN = "uncertain"
NEW = "new"
UNKNOWN = "unknown"


def _snapshots(image: StandardImage | Sequence[np.ndarray]) -> Sequence[np.ndarray]:
    return image.snapshots if isinstance(image, StandardImage) else image


def _groups(image: StandardImage | Sequence[np.ndarray], name: str) -> PointGroups:
    snaps = image.snapshots if isinstance(image, StandardImage) else image
    if len(snaps) == 0:
        raise ValueError(f"{name}: an image needs at least one snapshot")
    return PointGroups(snaps)


def d_prime(V: StandardImage | Sequence[np.ndarray], W: StandardImage | Sequence[np.ndarray], epsilon_m: float) -> float:
    """d'(V, W): mean over V's snapshots of the d_D to the closest of W's."""
    return float(d_D_table(_groups(V, "d_prime V"), _groups(W, "d_prime W"), epsilon_m).min(axis=1).mean())


def d_C(V: StandardImage | Sequence[np.ndarray], W: StandardImage | Sequence[np.ndarray], epsilon_m: float) -> float:
    """d_C(V, W) = max(d'(V, W), d'(W, V))."""
    v, w = _groups(V, "d_C V"), _groups(W, "d_C W")
    return float(max(d_D_table(v, w, epsilon_m).min(axis=1).mean(), d_D_table(w, v, epsilon_m).min(axis=1).mean()))


@dataclass(frozen=True, eq=False)
class Category:
    """A learned object class: its standard shape image (its founding
    member's) and the members classified into it (e.g. tracker ids)."""

    id: int
    image: StandardImage
    members: tuple = ()


@dataclass(frozen=True)
class Classification:
    """The outcome of :meth:`CategoryLibrary.classify`.

    ``distances[c]`` is the distance to category c as it stood before the
    call (d_C, or d' for an incomplete image) — exact below δ_C, a lower
    bound (still ≥ δ_C) for categories the filter ruled out; ``candidates``
    are those below δ_C. ``category`` is the matched or newly founded category.
    """

    category: int | None
    status: str
    distances: tuple[float, ...]
    candidates: tuple[int, ...]


class LibraryFileError(InputError, ValueError):
    """A category file is unreadable or malformed; names the file and the field."""

    def __init__(self, path: str | Path, field: str, problem: str) -> None:
        self.path, self.field, self.problem = str(path), field, problem
        super().__init__(f"{path}: {field}: {problem}" if field else f"{path}: {problem}")


def _LoadError(message: str) -> LibraryFileError:
    """A :class:`LibraryFileError` from the safe loader's one-line message (it starts with the path)."""
    path, _, problem = message.partition(": ")
    return LibraryFileError(path, "", problem)


#: A run's library holds tens of categories of a few snapshots of ~100 points:
#: a few megabytes; one grown over many lifelong runs, tens. Loading costs about
#: twice the file (its text, then the arrays, converted category by category);
#: a file past this is refused as not a library.
LIBRARY_MAX_BYTES = 128 << 20


@dataclass(frozen=True, eq=False)
class _Index:
    cats: tuple[PointGroups, ...]  # each category's snapshots (trees cached inside)
    points: np.ndarray  # every category point, category by category
    group_starts: np.ndarray  # first point of each snapshot in `points`
    group_sizes: np.ndarray
    cat_starts: np.ndarray  # first snapshot of each category
    cat_sizes: np.ndarray  # snapshots per category
    point_group: np.ndarray  # the snapshot (global index) each point belongs to
    group_cat: np.ndarray  # the category each snapshot belongs to


class CategoryLibrary:
    """The online set of categories learned so far."""

    def __init__(self, cfg: CategorizationConfig | None = None, epsilon_m: float = 0.1) -> None:
        self.cfg = cfg if cfg is not None else CategorizationConfig()
        if not epsilon_m > 0:
            raise ValueError(f"CategoryLibrary: epsilon_m must be > 0, got {epsilon_m}")
        self.epsilon_m = float(epsilon_m)
        self._categories: list[Category] = []
        self._index: _Index | None = None

    def __len__(self) -> int:
        return len(self._categories)

    @property
    def categories(self) -> tuple[Category, ...]:
        return tuple(self._categories)

    def add(self, image: StandardImage, members: Sequence = ()) -> int:
        """Found a new category on `image`; returns its id."""
        cid = len(self._categories)
        self._categories.append(Category(cid, image, tuple(_member(m) for m in members)))
        self._index = None
        return cid

    def add_member(self, category: int, member) -> None:
        cat = self._categories[category]
        member = _member(member)
        if member is not None and member not in cat.members:
            self._categories[category] = replace(cat, members=cat.members + (member,))

    def _lib(self) -> _Index:
        if self._index is None:
            cats = tuple(PointGroups(c.image.snapshots) for c in self._categories)
            sizes = np.concatenate([g.sizes for g in cats])
            cat_sizes = np.array([g.n_groups for g in cats], dtype=np.int64)
            points = np.concatenate([g.points for g in cats])
            self._index = _Index(
                cats=cats,
                points=points,
                group_starts=np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64),
                group_sizes=sizes,
                cat_starts=np.concatenate(([0], np.cumsum(cat_sizes)[:-1])).astype(np.int64),
                cat_sizes=cat_sizes,
                point_group=np.repeat(np.arange(len(sizes)), sizes),
                group_cat=np.repeat(np.arange(len(cats)), cat_sizes),
            )
        return self._index

    def distances(self, image: StandardImage, complete: bool) -> np.ndarray:
        """Distance of `image` to every category: d_C if complete, else d'(image, category).

        Filter, then refine. Replacing a set of snapshots by their union can
        only explain more, so

            d'(C, V) ≥ mean_w d_D(w, ∪V)   and   d'(V, C) ≥ mean_v d_D(v, ∪C).

        The first bound, for every category at once, is one KD-tree query of
        all category points against the instance (complete images only: it
        bounds d_C, not d'); the second costs a query per surviving category.
        Only categories still below δ_C get the exact per-snapshot tables;
        for the others the bound is returned (≥ δ_C, so "not within δ_C" is
        decided exactly). The library's categories are at least δ_C apart
        from each other, so few survive.
        """
        n = len(self._categories)
        if n == 0:
            return np.empty(0)
        lib = self._lib()
        eps, delta_C = self.epsilon_m, self.cfg.delta_C
        best = np.full(n, np.inf)
        for turn in (image, image.flipped()):
            inst = PointGroups(turn.snapshots)
            bound = np.zeros(n)
            if complete:
                bound = self._union_bound(lib, inst, eps)
            for c in np.flatnonzero(bound < delta_C):
                bound[c] = max(bound[c], d_D_to_union(inst, lib.cats[c], eps).mean())
            for c in np.flatnonzero(bound < delta_C):
                d = d_D_table(inst, lib.cats[c], eps).min(axis=1).mean()
                if complete:
                    d = max(d, d_D_table(lib.cats[c], inst, eps).min(axis=1).mean())
                bound[c] = d
            best = np.minimum(best, bound)
        return best

    @staticmethod
    def _union_bound(lib: _Index, inst: PointGroups, eps: float) -> np.ndarray:
        """mean_w d_D(w, ∪V) for every category at once.

        A library point farther than ε from every instance point contributes
        exactly 1, so each search stops at ε. One nearest-neighbour query per
        library point, not every pair within ε: a dense laser (0.25° beams)
        puts hundreds of instance points within ε of each library point.
        """
        nearest, _ = inst.tree.query(lib.points, k=1, distance_upper_bound=eps)
        np.minimum(nearest, eps, out=nearest)  # inf: nothing within ε
        deficit = np.bincount(lib.point_group, weights=1.0 - nearest / eps, minlength=len(lib.group_sizes))
        per_group = 1.0 - deficit / lib.group_sizes
        return np.bincount(lib.group_cat, weights=per_group, minlength=len(lib.cat_sizes)) / lib.cat_sizes

    def classify(self, image: StandardImage, complete: bool, member=None) -> Classification:
        """Classify `image` (see module doc); founds a category when it must.

        `member` (e.g. the tracker id) is recorded in the matched or new
        category.
        """
        d = self.distances(image, complete)
        candidates = tuple(int(c) for c in np.flatnonzero(d < self.cfg.delta_C))
        dist = tuple(float(x) for x in d)
        if len(candidates) == 1:
            self.add_member(candidates[0], member)
            return Classification(candidates[0], CLASSIFIED, dist, candidates)
        if len(candidates) > 1:
            return Classification(None, UNCERTAIN, dist, candidates)
        if not complete:
            return Classification(None, UNKNOWN, dist, candidates)
        cid = self.add(image, () if member is None else (member,))
        return Classification(cid, NEW, dist, candidates)

    # ------------------------------------------------------------ persistence
    def to_json(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "epsilon_m": self.epsilon_m,
            "delta_C": self.cfg.delta_C,
            "categories": [
                {"id": c.id, "members": list(c.members), **c.image.to_json()} for c in self._categories
            ],
        }

    def save(self, path: str | Path) -> None:
        """Write the library as JSON, atomically (temp file + os.replace)."""
        path = Path(path)
        write_json(path, self.to_json(), indent=None)

    @classmethod
    def load(cls, path: str | Path, cfg: CategorizationConfig | None = None,
             epsilon_m: float | None = None) -> CategoryLibrary:
        """Read a library written by :meth:`save`; ε defaults to the file's."""
        path = Path(path)
        data = load_json_file(path, _LoadError, "category library", max_bytes=LIBRARY_MAX_BYTES,
                              object_hook=_snapshots_as_arrays)
        return cls.from_json(data, path, cfg, epsilon_m)

    @classmethod
    def from_json(cls, data, source: str | Path = "<json>", cfg: CategorizationConfig | None = None,
                  epsilon_m: float | None = None) -> CategoryLibrary:
        def fail(field: str, problem: str):
            raise LibraryFileError(source, field, problem)

        if not isinstance(data, dict):
            fail("", f"expected a JSON object at the top level, got {type(data).__name__}")
        if data.get("format") != FORMAT_NAME:
            fail("format", f"expected {FORMAT_NAME!r}, got {data.get('format')!r}")
        if data.get("version") != FORMAT_VERSION:
            fail("version", f"unsupported version {data.get('version')!r} (this build reads {FORMAT_VERSION})")
        eps = data.get("epsilon_m")
        if not _is_number(eps) or eps <= 0:
            fail("epsilon_m", f"expected a positive number, got {eps!r}")
        cats = data.get("categories")
        if not isinstance(cats, list):
            fail("categories", f"expected a list, got {type(cats).__name__}")
        lib = cls(cfg, float(eps) if epsilon_m is None else epsilon_m)
        for k, c in enumerate(cats):
            where = f"categories[{k}]"
            if not isinstance(c, dict):
                fail(where, f"expected an object, got {type(c).__name__}")
            if c.get("id") != k:
                fail(f"{where}.id", f"expected {k} (ids are consecutive), got {c.get('id')!r}")
            members = c.get("members", [])
            if not isinstance(members, list):
                fail(f"{where}.members", f"expected a list, got {type(members).__name__}")
            theta = c.get("rotation_rad")
            if not _is_number(theta) or not math.isfinite(theta):
                fail(f"{where}.rotation_rad", f"expected a finite number, got {theta!r}")
            radius = c.get("radius_m")
            if not _is_number(radius) or radius < 0:
                fail(f"{where}.radius_m", f"expected a non-negative number, got {radius!r}")
            t = c.get("translation")
            if not (isinstance(t, list) and len(t) == 2 and all(_is_number(v) for v in t)):
                fail(f"{where}.translation", f"expected [x, y], got {t!r}")
            snaps = c.get("snapshots")
            if not isinstance(snaps, list) or not snaps:
                fail(f"{where}.snapshots", "expected a non-empty list of snapshots")
            arrays = []
            for j, s in enumerate(snaps):
                arrays.append(_point_array(s, f"{where}.snapshots[{j}]", fail))
            image = StandardImage(tuple(arrays), float(theta), np.array(t, dtype=np.float64), float(radius))
            lib._categories.append(Category(k, image, tuple(_member(m) for m in members)))
        return lib


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _member(m):
    """Members are stored hashable; JSON brings sequences back as lists."""
    return tuple(m) if isinstance(m, list) else m


def _snapshots_as_arrays(obj: dict) -> dict:
    """A category's snapshots as arrays as soon as the parser has read them:
    as nested lists a point costs ~120 bytes (a 48 MB library took ~550 MB),
    as an array 16. What does not convert to points is left for
    :meth:`CategoryLibrary.from_json` to name."""
    snaps = obj.get("snapshots")
    if isinstance(snaps, list):
        obj["snapshots"] = [_as_points(s) for s in snaps]
    return obj


def _as_points(s):
    if not isinstance(s, list) or not s:
        return s
    try:
        a = np.array(s, dtype=np.float64)
    except (TypeError, ValueError):
        return s
    return a if a.ndim == 2 and a.shape[1] == 2 else s


def _point_array(s, field: str, fail) -> np.ndarray:
    if isinstance(s, np.ndarray):  # already converted while parsing (its shape checked there)
        if not np.all(np.isfinite(s)):
            fail(field, "contains non-finite coordinates")
        return s
    if not isinstance(s, list) or not s:
        fail(field, "expected a non-empty list of [x, y] points")
    try:
        a = np.array(s, dtype=np.float64)
    except (TypeError, ValueError):
        fail(field, "expected a list of [x, y] number pairs")
    if a.ndim != 2 or a.shape[1] != 2:
        fail(field, f"expected [x, y] pairs, got an array of shape {a.shape}")
    if not np.all(np.isfinite(a)):
        fail(field, "contains non-finite coordinates")
    return a
