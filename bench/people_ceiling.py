"""What a perfect tracker of the annotated bag's walkers would score, under the benchmark's protocol.

    python -m bench.people_ceiling RUN_DIR BAG [--sector -80 12] [--walker-min-travel-m 1.0]

No tracker is run: the hypotheses are the annotations themselves, so the
scores are ceilings set by the annotation and the protocol alone. The run
folder (any `objectmap run` of the bag) gives only the poses that carry an
annotation between scans through the map frame.

Rows, each scored exactly as `objectmap eval mot --bag --sector` scores a run:

- *walkers, annotated scans only*: every walker (a person who moves at least
  ``--walker-min-travel-m`` in the map while annotated), matched on exactly
  the scans that carry their annotation. No tracker can know those scans.
- *walkers, whole annotated span*: a tracker that follows each walker
  continuously from their first annotated scan to their last, positions
  interpolated in the map frame between annotations. The annotators skipped
  scans; a hypothesis on a skipped scan is a false positive.
- *everyone, whole annotated span*: the same for the people who stand too.

Then three rows that do read the run's tracks (``tracks.jsonl``), to say how
much of the gap lies in the verdict on trackers and how much in trackers that
never form:

- *the run's movers in hindsight*: a tracker that is ever a mover counts as
  one from its first scan, not from its verdict (what an offline pass that
  relabels whole tracks could do at best with today's verdicts), every row,
  then only the rows that saw it (``missed`` 0).
- *the run's trackers, an oracle*: every row of every tracker, of any kind,
  on the scans that saw it, kept only when an in-sector annotation of that
  scan lies within the gate. No classifier of the run's trackers can score
  more; the annotations it leaves as misses have no tracker near them.

These are the figures behind the README's "the goal needs the standing people".
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from bench.annotated_bag import arguments, load
from objectmap.eval.bag import in_sector
from objectmap.eval.mot import GATE_M, MOTFrame, clear_mot
from objectmap.eval.runfiles import read_tracks
from objectmap.runfolder.reader import run_file


def _frames(scans: int, hyps: dict[int, list[tuple[int, np.ndarray]]], gt, sector):
    """One MOTFrame per scan: the in-sector annotations and the in-sector hypotheses (laser frame)."""
    g_scan, g_id, g_xy = gt
    out = []
    for s in range(scans):
        m = g_scan == s
        h = hyps.get(s, [])
        h_ids = np.array([i for i, _ in h], dtype=np.int64)
        h_xy = np.array([p for _, p in h], dtype=np.float64).reshape(-1, 2)
        inside = in_sector(h_xy, sector)
        out.append(MOTFrame(g_id[m], g_xy[m], h_ids[inside], h_xy[inside], float(s)))
    return out


def main(argv=None) -> int:
    a = arguments(__doc__).parse_args(argv)
    ar = load(a.run, a.bag)
    a_scan, a_id, a_xy = ar.a_scan, ar.a_id, ar.a_xy
    sector = tuple(np.radians(a.sector))
    inside = in_sector(a_xy, sector)
    gt = (a_scan[inside], a_id[inside], a_xy[inside])
    to_map, to_laser = ar.to_map, ar.to_laser

    track: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
    for s, i, xy in zip(a_scan, a_id, a_xy):
        track[int(i)][int(s)] = to_map(int(s), xy)
    travel = ar.travel()
    walkers = {i for i, t in travel.items() if t >= a.walker_min_travel_m}

    def hypotheses(ids, span: bool):
        hyps: dict[int, list[tuple[int, np.ndarray]]] = defaultdict(list)
        for i in ids:
            d = track[i]
            scans = sorted(d)
            xy = np.array([d[s] for s in scans])
            for s in range(scans[0], scans[-1] + 1) if span else scans:
                p = np.array([np.interp(s, scans, xy[:, 0]), np.interp(s, scans, xy[:, 1])])
                hyps[s].append((i, to_laser(s, p)))
        return hyps

    n_walk = int(sum(np.isin(gt[1], list(walkers))))
    moved = sorted(travel[i] for i in walkers)
    still = sorted(travel[i] for i in set(track) - walkers)
    print(f"{len(gt[1])} annotations in the sector: {n_walk} of {len(walkers)} walkers (moved "
          f"{moved[0]:.2f}-{moved[-1]:.2f} m while annotated), {len(gt[1]) - n_walk} of {len(still)} people who "
          f"stand ({still[0]:.2f}-{still[-1]:.2f} m)" if moved and still else f"{len(gt[1])} annotations")
    print("| perfect tracker of | MOTA | matches | misses | FP |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for label, ids, span in (
        ("walkers, on their annotated scans only", walkers, False),
        ("walkers, over their whole annotated span", walkers, True),
        ("everyone, over their whole annotated span", set(track), True),
    ):
        r = clear_mot(_frames(ar.scans, hypotheses(sorted(ids), span), gt, sector), gate_m=GATE_M,
                      rules="benchmark")
        print(f"| {label} | {100 * r.mota:.1f} % | {r.matches} | {r.misses} | {r.false_positives} |")

    tracks = read_tracks(run_file(a.run, "tracks.jsonl"))
    if tracks.kind is None or tracks.missed is None:
        raise SystemExit(f"{a.run}: its tracks carry no \"kind\" or \"missed\" (an older objectmap); re-run it")
    if tracks.scans != ar.scans:
        raise SystemExit(f"{a.run} has {tracks.scans} scans in tracks.jsonl, {a.bag} {ar.scans}")
    ever_mover = np.isin(tracks.track_id, np.unique(tracks.track_id[tracks.kind == "mover"]))
    seen = tracks.missed == 0

    def run_hypotheses(rows: np.ndarray, oracle: bool = False):
        hyps: dict[int, list[tuple[int, np.ndarray]]] = defaultdict(list)
        for k in np.flatnonzero(rows):
            s = int(tracks.scan[k])
            h = to_laser(s, tracks.xy[k])
            if oracle:
                here = gt[0] == s
                if not here.any() or np.hypot(*(gt[2][here] - h).T).min() > GATE_M:
                    continue
            hyps[s].append((int(tracks.track_id[k]), h))
        return hyps

    print()
    print("| the run's | MOTA | matches | misses | FP | id switches |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for label, rows, oracle in (
        ("movers, kind in hindsight, every row", ever_mover, False),
        ("movers, kind in hindsight, rows that saw them", ever_mover & seen, False),
        ("trackers of any kind, rows that saw them, kept by an oracle", seen, True),
    ):
        r = clear_mot(_frames(ar.scans, run_hypotheses(rows, oracle), gt, sector), gate_m=GATE_M,
                      rules="benchmark")
        print(f"| {label} | {100 * r.mota:.1f} % | {r.matches} | {r.misses} | {r.false_positives} | {r.id_switches} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
