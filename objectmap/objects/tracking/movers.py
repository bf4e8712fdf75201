"""Which trackers are movers: the motion evidence and the learned mover model."""

from __future__ import annotations

import math

import numpy as np

from objectmap.types import Snapshot

_FEATURE_HISTORY = 8  # recent snapshots whose median features the mover filter judges

#: A first-sight tracker has shown motion against free space once this share of its snapshot lies on cells the
#: grid saw free (it walked onto floor seen empty), or of the readings it had one moving window ago the scan now
#: sees through (the floor it stood on is empty now).
MOTION_EVIDENCE = 0.5
#: How far beyond a point a beam must return for the point to be seen through (the grid's free margin).
SEE_THROUGH_M = 0.1


def _features(snapshot: Snapshot) -> tuple[float, float]:
    # Logs: sizes and radii vary multiplicatively with range; 1 cm floors a one-reading snapshot.
    return math.log(max(snapshot.radius, 0.01)), math.log(snapshot.size)


class MoverModel:
    """What movers' snapshots look like, learned online without labels.

    The bootstrap step in the paper's spirit: trackers that have moved far
    (``mover_filter_confident_travel_m``) are movers beyond doubt, and their
    snapshots teach the model, a running mean and variance (Welford) of log
    radius, log number of returns and speed. A tracker that turns moving is
    then confirmed a mover only when the median of its recent snapshots' log
    radius and log returns lies within ``sigma`` standard deviations of the
    learned means and so does its speed, on either side: clutter that
    jitters just past the moving threshold "moves" at a crawl (0.3–0.7 m/s on
    general_tracking_moving_1, where the confident movers walk at
    1.3 ± 0.2 m/s), and a jump is faster than any walk. A mover confirmed
    before the model had learned enough loses the verdict when its shape does
    not fit (its speed is not held against it: people stand). Once
    learned, the model also accepts a young tracker at its first moving
    verdict, where ``mover_min_moving_frames`` asks an unvouched one for
    several in a row. Wall
    patches and clutter that jitter into "moving" are larger, carry more
    returns, or jump or crawl where people walk. Until ``min_samples`` snapshots
    are learned it accepts everything (there is nothing to compare with), and
    so it does until ``min_trackers`` distinct trackers have taught it: one
    walker's mean and spread say nothing of how fast the next one walks.
    """

    def __init__(self, min_samples: int, sigma: float, min_trackers: int = 1) -> None:
        self.min_samples = min_samples
        self.min_trackers = min_trackers
        self.sigma = sigma
        self.n = 0
        self._teachers: set[int] = set()
        self.mean = np.zeros(3)
        self._m2 = np.zeros(3)

    def learn(self, log_radius: float, log_size: float, speed: float, teacher: int = 0) -> None:
        x = np.array([log_radius, log_size, speed])
        if len(self._teachers) < self.min_trackers:  # only their number matters: the set stays small
            self._teachers.add(teacher)
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self._m2 += d * (x - self.mean)

    @property
    def ready(self) -> bool:
        return self.n >= self.min_samples and len(self._teachers) >= self.min_trackers

    @property
    def std(self) -> np.ndarray:
        # A floor keeps a model learned from near-identical snapshots from rejecting everything else.
        return np.maximum(np.sqrt(self._m2 / max(self.n - 1, 1)), (0.1, 0.1, 0.05))

    def accepts(self, features, speed: float | None) -> bool:
        """Whether recent snapshot ``features`` (and ``speed``, m/s; None: shape only) look like a mover's."""
        if not self.ready or not features:
            return True
        z_shape = np.abs(np.median(np.asarray(features), axis=0) - self.mean[:2]) / self.std[:2]
        if not np.all(z_shape <= self.sigma):
            return False
        return speed is None or abs(speed - self.mean[2]) <= self.sigma * self.std[2]
