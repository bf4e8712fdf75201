"""The dissimilarity of point sets (Modayil & Kuipers, §Image Description).

Every decision about a shape model goes through one asymmetric measure,

    d_D(S_new, S_old) = 1/|S_new| Σ_{s ∈ S_new} min(1, min_{t ∈ S_old} ‖s − t‖ / ε),

the mean, over the new points, of how far each is from the old set, in units
of ε and saturated at 1: the fraction of S_new that S_old does not explain,
softened near ε. It is asymmetric on purpose: a small snapshot inside a big
one is fully explained (d_D = 0) while the converse is not.

Here: d_D itself, :class:`PointGroups` (several snapshots stacked, with cached
KD-trees) and the batched forms the shape stage and categorization use.
Beyond ε every term saturates, so each KD-tree search stops at ε.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from objectmap.compiled import njit_cached
from scipy.spatial import cKDTree

from objectmap.geometry import as_points, pca_normals

def d_D(new: np.ndarray, old: np.ndarray, epsilon_m: float) -> float:
    """The paper's d_D(S_new, S_old) for (n, 2) point arrays (see module doc).

    An empty `old` explains nothing (d_D = 1); an empty `new` is an error.
    """
    new = as_points(new, "d_D new")
    old = as_points(old, "d_D old")
    if len(new) == 0:
        raise ValueError("d_D: the new snapshot has no points (|S_new| = 0)")
    if not epsilon_m > 0:
        raise ValueError(f"d_D: epsilon_m must be > 0, got {epsilon_m}")
    if len(old) == 0:
        return 1.0
    # Beyond ε the term saturates, so the search can stop there (inf ⇒ 1).
    dist, _ = cKDTree(old).query(new, k=1, distance_upper_bound=epsilon_m)
    return float(np.minimum(1.0, dist / epsilon_m).mean())


class PointGroups:
    """Several snapshots stacked into one array, with each point's group.

    Keeps a KD-tree of the union and one per group, each built on first use
    and reused until the groups change (the owner then makes a new
    PointGroups). Comparing point sets is then a handful of C-level KD-tree
    queries, one per group of the *target* side, over all points of the
    source side at once; the saturation at ε lets each search stop at ε.
    """

    def __init__(self, groups: Sequence[np.ndarray], *, checked: bool = False) -> None:
        # `checked`: the caller guarantees float (n, 2), finite, non-empty arrays.
        arrays = list(groups) if checked else [as_points(g, f"group {k}") for k, g in enumerate(groups)]
        if not checked:
            for k, g in enumerate(arrays):
                if len(g) == 0:
                    raise ValueError(f"PointGroups: group {k} has no points")
        self.groups = arrays
        self.sizes = np.array([len(g) for g in arrays], dtype=np.int64)
        self.starts = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.int64)
        self.points = np.concatenate(arrays) if arrays else np.empty((0, 2))
        self.labels = np.repeat(np.arange(len(arrays)), self.sizes)
        self._tree: cKDTree | None = None
        self._trees: list[cKDTree | None] = [None] * len(arrays)
        self._normals: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n_groups(self) -> int:
        return len(self.sizes)

    @property
    def tree(self) -> cKDTree:
        """KD-tree of all points of all groups."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface normals of the union (:func:`objectmap.geometry.pca_normals`), cached."""
        if self._normals is None:
            self._normals = pca_normals(self.points, self.tree)
        return self._normals

    def group_tree(self, k: int) -> cKDTree:
        if self._trees[k] is None:
            self._trees[k] = cKDTree(self.groups[k])
        return self._trees[k]

    def group_means(self, per_point: np.ndarray) -> np.ndarray:
        """Mean of a per-point quantity over each group."""
        return np.add.reduceat(per_point, self.starts) / self.sizes


def saturated(tree: cKDTree, points: np.ndarray, epsilon_m: float) -> np.ndarray:
    """min(1, distance to the tree's nearest point / ε) for each point."""
    dist, _ = tree.query(points, k=1, distance_upper_bound=epsilon_m)
    return np.minimum(1.0, dist / epsilon_m)  # inf (nothing within ε) ⇒ 1


def d_D_table(a: PointGroups, b: PointGroups, epsilon_m: float) -> np.ndarray:
    """(d_D(a_i, b_j))_{ij}: one KD-tree query of all of a's points per group of b."""
    if not epsilon_m > 0:
        raise ValueError(f"epsilon_m must be > 0, got {epsilon_m}")
    out = np.empty((a.n_groups, b.n_groups))
    for j in range(b.n_groups):
        out[:, j] = a.group_means(saturated(b.group_tree(j), a.points, epsilon_m))
    return out


def d_D_to_union(a: PointGroups, b: np.ndarray | PointGroups, epsilon_m: float) -> np.ndarray:
    """(d_D(a_i, ∪_j b_j))_i, a lower bound of min_j d_D(a_i, b_j).

    The union explains at least as much of a_i as any single b_j does
    (each point's nearest neighbour can only be nearer), so this bounds the
    per-snapshot minimum from below at the cost of one query.
    """
    tree = b.tree if isinstance(b, PointGroups) else cKDTree(as_points(b, "union"))
    return a.group_means(saturated(tree, a.points, epsilon_m))


def d_D_to_each(new: np.ndarray, model: PointGroups, epsilon_m: float, new_tree: cKDTree | None = None) -> np.ndarray:
    """(d_D(new, m_j))_j for every group of `model`, from one range search.

    Every pair (new point, model point) closer than ε is found at once; the
    nearest partner per (new point, group) is a scatter-min, and points with
    no partner in a group saturate at 1. Good for one snapshot against one
    model (pairs stay few); a whole library is better served group by group.
    """
    new = as_points(new, "new")
    if len(new) == 0:
        raise ValueError("d_D: the new snapshot has no points (|S_new| = 0)")
    tree = new_tree if new_tree is not None else cKDTree(new)
    pairs = tree.sparse_distance_matrix(model.tree, epsilon_m, output_type="ndarray")
    best = np.ones((len(new), model.n_groups))
    _scatter_min(best, pairs["i"], model.labels[pairs["j"]], pairs["v"] / epsilon_m)
    return best.mean(axis=0)


@njit_cached(nogil=True)
def _scatter_min(best, rows, cols, values):
    """best[r, c] = min(best[r, c], v) over the pairs: ``np.minimum.at``,
    which a dense laser's snapshots (hundreds of pairs a point) made the
    shape stage's largest cost."""
    for k in range(rows.shape[0]):
        r, c = rows[k], cols[k]
        if values[k] < best[r, c]:
            best[r, c] = values[k]
