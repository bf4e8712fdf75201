"""Occupancy grid with the paper's transient / permanent cell labels.

The grid
--------
Each cell holds the log-odds ``l = log(p / (1 - p))`` that it is occupied
(Moravec 1988). A beam is evidence that every cell it crosses is empty and
that the cell of its endpoint is occupied, so one scan adds ``log_odds_free``
(< 0) to the crossed cells and ``log_odds_occupied`` (> 0) to the endpoint
cells, then clamps ``l`` to ``[log_odds_min, log_odds_max]``. The clamp is
what makes the grid forget: a cell that was occupied for a long time needs
only ``(l_max - l_threshold) / |l_free|`` free observations to look empty, which
is the paper's "changes in occupancy are quickly washed out". A cell with
``l = 0`` (p = 0.5) that no beam has touched is *unknown*. Log-odds are
stored in thousandths as int16, so every update is an exact integer sum (and
replaying records, below, gives back the live grid bit for bit), and a cell
costs 3 bytes with its flags: an outdoor campus log maps tens of millions. Only
the tiles of 64 × 64 cells that a beam or a replay wrote are stored
(:mod:`objectmap.slam.grid.tiles`), so the cells cost what was seen, not the
bounding box, most of which a long trajectory never sees. A record entry (below) costs 7 bytes: int16 offsets of its cell from the
record's base, its int16 change and its flags.

Within one scan a cell gets at most one free and one occupied update, however
many beams cross it (beams fan out from one point, so cells near the sensor
are crossed by dozens of them); when a cell is both crossed and hit, the hit
wins, because the endpoint is the only direct evidence a beam gives.

A beam with no return is evidence of free space only as far as it can be
trusted: up to ``max_range_clear_m`` (0 by default: dark surfaces, glass and
dropouts make such beams pass through real walls), and, between two valid
returns, up to the bound its neighbours give (``bounded_free_sensor``, see
:meth:`objectmap.types.Scan.flanked_free_points`), which stops short of any
straight surface through those returns.

Beams are traversed exactly (Amanatides & Woo): the cells a segment visits are
the start cell plus the cell entered at each crossing of a vertical or a
horizontal grid line. The crossings with the vertical lines are at known
parameters ``t = (x_k - x_0) / dx``, so the cell entered there is
``(floor(y(t)), x_k ± 1)`` — no marching loop, no sort, one vectorized
expression for all beams of a scan.

The paper's labels (section Individuation)
------------------------------------------
A cell is *transient* once its probability has *ever* fallen below
``unoccupied_probability``, i.e. ``l < logit(unoccupied_probability)``, and it
stays transient for good; an observed cell that never did is *permanent*.
Footnote 1 adds, against small localization errors, that a cell turns
transient only if all its 8 neighbours are below the threshold at the same
moment; a cell that was below the threshold alone is left on the thin *rim*
of unlabelled cells around permanent structure. The footnote says a cell
"may also require" this, and ``grid.rim_rule`` chooses among readings of it:
the neighbours below the threshold at the same moment (``simultaneous``), or
each now or at some earlier moment (``ever_free``: a person standing where
the robot once saw free space fills some neighbours back in, which would
keep their cells on the rim), or the rim only next to permanent cells
(``permanent_only``: a neighbour blocks only when it was observed and never
unoccupied); ``grid.rim_width_m`` sets the neighbourhood in metres rather than
in cells. Only the cells a scan touches
are checked, so labelling costs as much as the scan, never the map.

A reading is *static* when its endpoint lies in a permanent cell, *dynamic* in
a transient one, unlabelled otherwise (unknown cell or rim).

Following the pose graph (submaps)
----------------------------------
After a loop closure the keyframe poses move, and the grid must move with
them without re-casting a single ray. Each scan belongs to a submap anchored
on a keyframe; the grid keeps, per submap, a sparse record of what the
submap's scans did: for every cell they touched, the change in log-odds they
*actually applied* (after clamping), and the labels they *raised* (observed,
below threshold, transient). Records are merged per cell as scans arrive, so
a record holds one entry per cell its submap touched.

Why applied changes, replayed in order: the live grid is
``l_k = clamp(l_{k-1} + Δ_k)`` scan after scan, and the applied changes
``l_k − l_{k−1}`` telescope, so replaying the records in the order they were
made, ``l ← clamp(l + Δ_record)``, gives back the live grid exactly when no
anchor moved (given that submaps are filled one after another, as SLAM does). (Summing raw increments and clamping once would not: a wall
seen 1000 times would sum to +850 and never clear again.) When anchors
moved, every record is rigidly re-placed and the same replay gives the
corrected grid. Why only the labels a scan raised: while the grid is
misaligned, a cell may be below the threshold only through another submap's
evidence; attributing that to this submap would carry a transient flag onto
its walls once the misalignment is corrected.

A record lives on the world lattice as it was when its scans were inserted
with anchor pose ``R`` (its *reference*; equivalently, cells in the anchor's
frame via ``R⁻¹``); placed with a new anchor ``Q`` its cells move by
``T = Q ∘ R⁻¹``. Re-placing is done by pulling, not pushing: every
destination cell takes the value of the record cell nearest to
``T⁻¹(destination centre)``, nearest-neighbour image resampling. Pushing
each record cell to its nearest destination cell would leave holes and
double-counted cells in a moiré pattern as soon as ``T`` rotates the lattice.
If a submap's anchor estimate drifts by more than the move tolerance between
two of its scans, its later scans start a new record with the new reference.

The base layer (settled submaps folded)
---------------------------------------
Every submap keeps one entry per cell it touched, so a place seen on a
hundred passes costs a hundred entries a cell, and the records grow with the
scans. With ``grid.fold_after_submaps`` = N, a submap N submaps older than
the newest gives up its records: their changes are added, at their current
placement, into the base tiles under them (squares of 64 cells on the world
lattice), and each tile is a record of its own whose anchor is the settled
anchor nearest to its centre. A cell then costs one entry in the base layer
plus one for each recent submap that touched it. Folding changes no cell of
the grid, and as long as nothing moves the replay stays exact: the folded
submaps are a prefix of every cell's history (they are folded oldest first),
so their summed changes telescope as the records' do. What it gives up: after
a later closure, a folded submap moves with its tile's anchor instead of its
own, and a tile rotated by that closure is resampled from a resampled image.
"""

from __future__ import annotations

from objectmap.slam.grid.beams import grazing_margins, traverse
from objectmap.slam.grid.cells import (
    _MARGIN_CELLS,
    _OBSERVED,
    _TRANSIENT,
    _WAS_FREE,
    MOVE_TOLERANCE_CELLS,
    MOVE_TOLERANCE_DEG,
    GridStats,
    MapMetadata,
    _logit,
)
from objectmap.slam.grid.occupancy import OccupancyGrid

__all__ = ["MOVE_TOLERANCE_CELLS", "MOVE_TOLERANCE_DEG", "GridStats", "MapMetadata", "OccupancyGrid", "traverse"]
