"""Can the shape of a leg-sized cluster tell people from clutter on an annotated bag?

    python -m bench.people_shapes RUN_DIR BAG [--sector -80 12] [--walker-min-travel-m 1.0]

A mover is an object seen to move; a person who stands is not one, and the
benchmark counts them. The only unsupervised way to them would be a shape
learned from the movers (bootstrap learning) and applied to every cluster of
a scan, static readings included. This script measures how far that could go,
generously: the model is fitted to the clusters on the annotated *walkers*
themselves (what a model bootstrapped from movers could at best learn), not to
anything the pipeline found.

Every scan's valid returns are split into clusters where consecutive returns
are more than 0.13 m apart or beams are missing between them (leg_tracker's
clustering distance). Clusters of 3–40 returns and at most 0.5 m across, with
their centre in the sector, are kept. Each is labelled by the annotation of
its scan within 0.35 m: a walker (moved at least ``--walker-min-travel-m`` in
the map while annotated; the run folder gives the poses), a person who stands,
"other" on an annotated scan, or "unannotated" on a scan without annotations.
Features: returns × range (an angular size), width end to end, the residual
of a line fit, and the radius of an algebraic circle fit. A Gaussian is fitted
to the walkers' clusters, and every cluster within k standard deviations
(Mahalanobis) is accepted, for several k.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from bench.annotated_bag import arguments, load
from objectmap.eval.bag import in_sector, bag_file
from objectmap.io import open_log

CLUSTER_GAP_M = 0.13
NEAR_M = 0.35
KINDS = ("walker", "stands", "other", "unannotated")


def clusters(scan) -> list[np.ndarray]:
    """Sensor-frame clusters of a scan's valid returns."""
    idx = np.flatnonzero(np.asarray(scan.valid))
    if len(idx) < 3:
        return []
    r, a = np.asarray(scan.ranges)[idx], np.asarray(scan.angles)[idx]
    pts = np.column_stack((r * np.cos(a), r * np.sin(a)))
    cut = (np.hypot(*np.diff(pts, axis=0).T) > CLUSTER_GAP_M) | (np.diff(idx) > 1)
    bounds = np.r_[0, np.flatnonzero(cut) + 1, len(pts)]
    return [pts[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:]) if 3 <= hi - lo <= 40]


def features(c: np.ndarray) -> np.ndarray | None:
    width = float(np.hypot(*(c[-1] - c[0])))
    if width > 0.5:
        return None
    centre = c.mean(0)
    line_residual = np.linalg.svd(c - centre, compute_uv=False)[1] / np.sqrt(len(c))
    sol = np.linalg.lstsq(np.column_stack((2 * c, np.ones(len(c)))), (c**2).sum(1), rcond=None)[0]
    circle = min(float(np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0.0))), 1.0)
    return np.array([len(c) * float(np.hypot(*centre)), width, line_residual, circle])


def main(argv=None) -> int:
    a = arguments(__doc__).parse_args(argv)
    ar = load(a.run, a.bag)
    walkers = {i for i, t in ar.travel().items() if t >= a.walker_min_travel_m}
    a_sensor = ar.to_sensor(ar.a_xy)
    sector = tuple(np.radians(a.sector))
    rows, kinds = [], []
    with bag_file(a.bag) as path, open_log(path) as log:
        for k, scan in enumerate(log):
            here = ar.a_scan == k
            for c in clusters(scan):
                centre = c.mean(0)
                if not in_sector(ar.to_sensor(centre)[None], sector)[0] or (f := features(c)) is None:
                    continue
                kind = "unannotated" if not here.any() else "other"
                if here.any():
                    d = np.hypot(*(a_sensor[here] - centre).T)
                    if d.min() < NEAR_M:
                        kind = "walker" if int(ar.a_id[here][np.argmin(d)]) in walkers else "stands"
                rows.append(f)
                kinds.append(kind)
    x, kinds = np.array(rows), np.array(kinds)
    counts = Counter(kinds.tolist())
    print(f"clusters in the sector: {dict(counts)}")
    print("median features (returns x range, width m, line residual m, circle radius m):")
    for kind in KINDS:
        if counts[kind]:
            print(f"  {kind}: {np.round(np.median(x[kinds == kind], axis=0), 3).tolist()}")
    w = x[kinds == "walker"]
    if len(w) < 5:
        raise SystemExit("fewer than 5 clusters on walkers: no model to fit")
    mu, inv = w.mean(0), np.linalg.inv(np.cov(w.T) + 1e-9 * np.eye(x.shape[1]))
    d = np.sqrt(np.einsum("ij,jk,ik->i", x - mu, inv, x - mu))
    print("| accepted within | " + " | ".join(KINDS) + " |")
    print("| ---: |" + " ---: |" * len(KINDS))
    for k in (1.0, 1.5, 2.0, 2.5, 3.0):
        cells = [f"{int(((d <= k) & (kinds == kind)).sum())} of {counts[kind]}" for kind in KINDS]
        print(f"| {k} σ | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
