"""Figure 5(d) of Modayil & Kuipers: the iconic world description — the
permanent cells, the robot, movers with their trajectories, classified
objects as the hull of the densest 95 % of their shape model with their
category, other still objects as their current snapshot."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon, Rectangle

from objectmap.viz.canvas import (
    CLASSIFIED_COLOUR,
    DYNAMIC_COLOUR,
    FONT_SIZE,
    OTHER_COLOUR,
    PERMANENT_COLOUR,
    Sheet,
    Window,
    draw_permanent,
    metres,
    relative_time,
    robot,
)
from objectmap.viz.figs_shapes import HULL_KEEP, robust_hull
from objectmap.viz.run_folder import RunFolder, SceneEntity

SCENE_RADIUS_M = 12.0  # entities this far from the robot make up its surroundings
KIND_COLOURS = {"moving": DYNAMIC_COLOUR, "classified": CLASSIFIED_COLOUR, "other": OTHER_COLOUR}


def _reach(e: SceneEntity) -> float:
    """How far the entity's outline reaches from its position (m): its label goes beyond."""
    if not len(e.outline):
        return 0.05
    return float(np.hypot(*(e.outline - e.position).T).max())


def _outline(e: SceneEntity, models: dict[int, np.ndarray]) -> np.ndarray:
    """A classified object's hull: of the densest readings of its shape model
    (:func:`~objectmap.viz.figs_shapes.robust_hull`) when objects.json holds
    the model, else scene.json's hull of all of them."""
    model = models.get(e.id)
    return robust_hull(model) if model is not None and len(model) else e.outline


def _draw_entity(sheet: Sheet, ax: Axes, e: SceneEntity) -> None:
    if e.kind == "moving":
        ax.plot(e.outline[:, 0], e.outline[:, 1], color=DYNAMIC_COLOUR, lw=1.5, zorder=3)
        ax.plot(*e.position, marker="o", color=DYNAMIC_COLOUR, ms=10, zorder=4)
        sheet.label(ax, f"T{e.id} (moving)", e.position, clear_px=8, color=DYNAMIC_COLOUR)
    elif e.kind == "classified":
        # A known object keeps its place once out of sight (its tracker ended): dashed.
        ls = "--" if e.ended else "-"
        if len(e.outline) >= 3:
            ax.add_patch(Polygon(e.outline, closed=True, facecolor="#98df8a", edgecolor=CLASSIFIED_COLOUR, lw=2,
                                 ls=ls, zorder=3))
        else:
            ax.plot(e.outline[:, 0], e.outline[:, 1], color=CLASSIFIED_COLOUR, lw=3, ls=ls, zorder=3)
        sheet.label(ax, f"category {e.category}", e.position, clear_m=_reach(e), fontsize=FONT_SIZE,
                    weight="bold", color="#1a6e1a")
    else:
        ax.scatter(e.outline[:, 0], e.outline[:, 1], s=10, color=OTHER_COLOUR, zorder=3)
        sheet.label(ax, f"T{e.id}", e.position, clear_m=_reach(e), fontsize=FONT_SIZE - 2, color=OTHER_COLOUR)


def fig_scene(run: RunFolder, path: str | Path) -> Path:
    """Figure 5(d): the iconic world description — permanent cells, the robot
    (▷), amorphous movers with their trajectories, classified objects as the
    hull of the densest readings of their shape model with their category,
    other still objects as their current snapshot. Left: the whole map; right: the robot's surroundings."""
    sheet = Sheet("scene")
    ax_all, ax = sheet.fig.subplots(1, 2)
    scene = run.scene
    here = np.array([scene.robot.x, scene.robot.y])
    near = [e for e in scene.entities if np.hypot(*(e.position - here)) < SCENE_RADIUS_M]
    pts = [here[None]] + [e.position[None] for e in near] + [e.outline for e in near if e.kind != "moving"]
    pts += [e.outline[-20:] for e in near if e.kind == "moving"]
    view = Window.around(np.concatenate(pts), pad=1.5, min_size=8.0)

    whole = Window.around(scene.static.cell_centres(), pad=1.0, min_size=8.0) if scene.static.n_cells else view
    draw_permanent(ax_all, run, whole, alpha=1.0)
    for e in scene.entities:
        ax_all.plot(*e.position, marker="o", color=KIND_COLOURS[e.kind], ms=5, ls="none", zorder=3)
    robot(ax_all, scene.robot, size=max(0.3, whole.width / 40))
    ax_all.add_patch(view.rectangle(edgecolor=DYNAMIC_COLOUR, lw=2, zorder=5))
    whole.apply(ax_all)
    metres(ax_all, f"the whole map ({scene.static.n_cells} permanent cells); box: right panel")

    draw_permanent(ax, run, view, alpha=0.55)
    models = {o.id: o.shape_model for o in run.objects} if run.has("objects.json") else {}
    for e in near:
        if e.kind == "classified":
            e = dataclasses.replace(e, outline=_outline(e, models))
        _draw_entity(sheet, ax, e)
    robot(ax, scene.robot, size=view.width / 35)
    view.apply(ax)
    kinds = {k: sum(e.kind == k for e in near) for k in KIND_COLOURS}
    sheet.legend(ax, handles=[
        Rectangle((0, 0), 1, 1, color=PERMANENT_COLOUR, alpha=0.55, label="permanent cells"),
        Line2D([], [], ls="none", marker=">", markerfacecolor="#ffd400", markeredgecolor="black", markersize=11,
               label="robot"),
        Line2D([], [], color=DYNAMIC_COLOUR, marker="o", label=f"moving, amorphous ({kinds['moving']})"),
        Rectangle((0, 0), 1, 1, facecolor="#98df8a", edgecolor=CLASSIFIED_COLOUR,
                  label=f"classified ({kinds['classified']}; hull of the densest {HULL_KEEP:.0%}; "
                        "dashed: out of sight)"),
        Line2D([], [], ls="none", marker=".", color=OTHER_COLOUR, markersize=9,
               label=f"other objects ({kinds['other']})"),
    ])
    when = "" if scene.stamp is None else f" at t = {relative_time(run, scene.stamp):.1f} s"
    metres(ax, f"world description{when}")
    return sheet.save(path)
