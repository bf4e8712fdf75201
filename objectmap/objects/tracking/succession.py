"""The paper's successor rule: the distance d_S between snapshots and the unique clear successor."""

from __future__ import annotations

import enum
import math

import numpy as np

from objectmap.types import Snapshot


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
