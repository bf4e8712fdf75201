"""The paper's figures, and the SLAM ones, drawn from any run folder.

One function per figure, ``fig_xxx(run, path) -> path``: each draws a
matplotlib figure of the pixel size in :data:`SIZES` (the grids of panels,
Figures 3 and 4, as tall as their panels need, at most that) and writes it
as a PNG atomically. Legends and labels never sit on the data they explain
(:mod:`objectmap.viz.placement`). Styles follow Modayil & Kuipers:

* Figure 1 – individuation: the occupancy grid; one scan's readings, static
  (+) and dynamic (□), the robot as ▷; the dynamic readings clustered (δ_I)
  with their trackers (circles).
* Figure 2 – tracking: tracked objects at a few instants over a faint drawing
  of the permanent cells; the snapshots of one moving (amorphous) object and
  of one still object over time.
* Figure 3 – a shape model growing snapshot by snapshot, each snapshot
  coloured by the order it was added.
* Figure 4 – the standard shape image of every learned category, with the
  hull of its densest readings.
* Figure 5(d) – the iconic world description.
* SLAM – trajectory and loop closures on the map, the pose graph, the error
  against a true trajectory when one is known; time per stage.

A panel whose data the run does not hold (no log to re-read, nothing moved,
no category learned) says so in words instead of being left out, so every
figure exists for every run and the report's layout never changes.

This module is the list of figures (:data:`FIGURES`); they are drawn in
:mod:`~objectmap.viz.figs_objects` (1, 2), :mod:`~objectmap.viz.figs_shapes`
(3, 4), :mod:`~objectmap.viz.figs_scene` (5(d)) and
:mod:`~objectmap.viz.figs_slam` (SLAM, timings), with what they share in
:mod:`~objectmap.viz.canvas`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from objectmap.viz.canvas import SIZES
from objectmap.viz.figs_objects import fig_individuation, fig_tracking
from objectmap.viz.figs_scene import fig_scene
from objectmap.viz.figs_shapes import fig_categories, fig_shape_model
from objectmap.viz.figs_slam import fig_slam, fig_timings, truth_error
from objectmap.viz.run_folder import RunFolder

__all__ = ["FIGURES", "SIZES", "FigureSpec", "fig_categories", "fig_individuation", "fig_scene", "fig_shape_model",
           "fig_slam", "fig_timings", "fig_tracking", "truth_error"]


# ------------------------------------------------------------- registry
@dataclass(frozen=True)
class FigureSpec:
    name: str
    title: str
    caption: str
    draw: Callable[[RunFolder, str | Path], Path]

    @property
    def filename(self) -> str:
        return f"fig_{self.name}.png"


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("individuation", "Figure 1 — individuation",
               "(a) The occupancy grid. (b) One scan's readings, static (+) or dynamic (□) by the cell they fall in; "
               "the robot is the triangle. (c) Dynamic readings clustered with δ_I into snapshots, each assigned to a "
               "tracker (circles; dashed: no snapshot this scan).", fig_individuation),
    FigureSpec("tracking", "Figure 2 — tracking",
               "Top: tracked objects at four instants over a faint drawing of the permanent cells (filled: moving). "
               "Middle: snapshots of one moving object over its life. Bottom: snapshots of one still object "
               "(+: the tracker's position).", fig_tracking),
    FigureSpec("shape_model", "Figure 3 — a shape model",
               "One object's shape model growing snapshot by snapshot; a snapshot's colour says when it was added "
               "(colour bar), its marker tells it from its neighbours in that order.",
               fig_shape_model),
    FigureSpec("categories", "Figure 4 — learned categories",
               "The standard shape image of every category: its model's snapshots in the canonical frame "
               "(primary axis along y, minimax centre at the origin), coloured by the order they joined; the hull "
               "of its densest 95 % of readings (a lone outlier does not stretch it) and its enclosing circle.",
               fig_categories),
    FigureSpec("scene", "Figure 5(d) — world description",
               "Permanent cells, the robot (triangle), amorphous moving objects with their trajectories, "
               "classified objects as the convex hull of the densest 95 % of their shape model with their category, "
               "other still objects as their current snapshot.", fig_scene),
    FigureSpec("slam", "SLAM", "The optimized trajectory with its loop closures, the pose graph (keyframes and "
               "factors), and the position error against a true trajectory when one is known.", fig_slam),
    FigureSpec("timings", "Time per stage", "Processing time per scan of each pipeline stage (run.json).",
               fig_timings),
)
