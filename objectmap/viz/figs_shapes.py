"""Figures 3 and 4 of Modayil & Kuipers: a shape model growing snapshot by
snapshot, and the standard shape image of every learned category.

A model holds tens of snapshots, more than any palette has distinct colours,
so a snapshot's colour says *when* it joined the model (a sequential colour
map, with its colour bar), and its marker tells neighbours in that order
apart. Both figures are grids of panels as tall as their panels need: their
height follows the number of panels and the shape drawn, and the PNG is
cropped to what was drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon
from scipy.spatial import ConvexHull, QhullError, cKDTree

from objectmap.viz.canvas import FONT_SIZE, SIZES, SNAPSHOT_MARKERS, Sheet, Window, metres, note
from objectmap.viz.run_folder import ObjectView, RunFolder

# viridis without its palest yellows, which vanish on white
ORDER_COLOURS = ListedColormap(colormaps["viridis"](np.linspace(0.0, 0.88, 256)), name="snapshot_order")
HULL_KEEP = 0.95  # share of a category's readings, the densest, whose hull is drawn
HULL_NEIGHBOUR = 4  # density of a reading: the distance to its 4th nearest neighbour

# Room around a square panel for its title, tick labels and axis labels, and for the colour bar (pixels).
PANEL_MARGIN_PX = (75, 80)
COLOUR_BAR_PX = 110
GRID_COLUMNS = 4  # panels across the full width: Figure 3's stages, Figure 4's categories per row


def order_colour(k: int, n: int):
    """The colour of the k-th of n snapshots (0 = first added)."""
    return ORDER_COLOURS(k / (n - 1) if n > 1 else 0.0)


def _colour_bar(fig, axes, n: int | None) -> None:
    """The colour bar of snapshot order: numbered for one model, first-to-last for several."""
    top = max(n or 2, 2)
    bar = fig.colorbar(ScalarMappable(norm=Normalize(1, top), cmap=ORDER_COLOURS), ax=list(axes), aspect=25,
                       fraction=0.03, pad=0.02)
    if n is None:
        bar.set_ticks([1, top], labels=["first", "last"])
    bar.set_label("snapshot (order added)", fontsize=FONT_SIZE - 1)


def robust_hull(points: np.ndarray, keep: float = HULL_KEEP, k: int = HULL_NEIGHBOUR) -> np.ndarray:
    """The convex hull (vertices, counter-clockwise) of the densest ``keep``
    share of ``points``.

    A reading's density is measured by the distance to its ``k``-th nearest
    neighbour; the ``1 - keep`` share of readings farthest from theirs — a
    stray return, a snapshot that caught a passer-by — is left out, so a single
    outlier cannot stretch the hull far beyond the object. A dense shape loses
    almost nothing: its sparsest readings still have neighbours on the hull.
    With fewer than 2k readings every one is kept; collinear readings give
    their two ends.
    """
    pts = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 2), axis=0)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) >= 2 * k:
        dist, _ = cKDTree(pts).query(pts, k=k + 1)
        pts = pts[dist[:, -1] <= np.quantile(dist[:, -1], keep)]
    if len(pts) < 3:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except QhullError:  # collinear: the segment between the two farthest-apart ends
        axis = pts[-1] - pts[0]
        t = (pts - pts[0]) @ axis
        return pts[[int(np.argmin(t)), int(np.argmax(t))]]


# ----------------------------------------------------------- Figure 3
def _shape_object(run: RunFolder) -> ObjectView | None:
    with_model = [o for o in run.objects if len(o.shape_model)]
    if not with_model:
        return None
    return max(with_model, key=lambda o: (o.category is not None, len(o.shape_snapshots), len(o.shape_model), -o.id))


def _grid_size(name: str, nrows: int, ncols: int, aspect: float, extra_px: int = 0) -> tuple[int, int]:
    """The (width, height) that fits ``nrows`` x ``ncols`` panels of
    width/height ``aspect``, each as wide as one of :data:`GRID_COLUMNS`
    across the figure's width in SIZES, within that size."""
    width, most = SIZES[name]
    panel_w = (width - COLOUR_BAR_PX) / GRID_COLUMNS - PANEL_MARGIN_PX[0]
    w = ncols * (panel_w + PANEL_MARGIN_PX[0]) + COLOUR_BAR_PX
    h = nrows * (panel_w / aspect + PANEL_MARGIN_PX[1]) + extra_px
    return int(min(w, width)), int(min(h, most))


def fig_shape_model(run: RunFolder, path: str | Path) -> Path:
    """Figure 3: one object's shape model after more and more of its
    snapshots, each snapshot coloured by the order it was added."""
    stages = GRID_COLUMNS
    obj = _shape_object(run)
    if obj is None:
        sheet = Sheet("shape_model", (SIZES["shape_model"][0], SIZES["shape_model"][1] // 2))
        for ax in sheet.fig.subplots(1, stages):
            note(ax, "no tracker built a shape model in this run (no still object was seen long enough)")
        return sheet.save(path)
    lo, hi = obj.shape_model.min(axis=0) - 0.15, obj.shape_model.max(axis=0) + 0.15
    aspect = float(np.clip((hi[0] - lo[0]) / max(hi[1] - lo[1], 1e-6), 0.6, 3.0))
    snaps = obj.shape_snapshots or (obj.shape_model,)
    n = len(snaps)
    counts = sorted({max(1, math.ceil(n * (k + 1) / stages)) for k in range(stages)})
    sheet = Sheet("shape_model", _grid_size("shape_model", 1, len(counts), aspect), tight=True)
    axes = np.atleast_1d(sheet.fig.subplots(1, len(counts)))
    view = Window.around(obj.shape_model, pad=0.15, min_size=0.5, aspect=aspect)
    what = f"T{obj.id}" + (f", category {obj.category}" if obj.category is not None else "")
    for ax, upto in zip(axes, counts):
        for k in range(upto):
            s = snaps[k]
            ax.scatter(s[:, 0], s[:, 1], s=30, facecolors="none", linewidths=1.2, edgecolors=[order_colour(k, n)],
                       marker=SNAPSHOT_MARKERS[k % len(SNAPSHOT_MARKERS)], zorder=3)
        view.apply(ax)
        metres(ax, f"{what}: {upto} of {n} snapshot{'s' if n > 1 else ''}")
    _colour_bar(sheet.fig, axes, n)
    if not obj.shape_snapshots:
        axes[0].text(0.03, 0.03, "objects.json has no shape_snapshot_sizes:\nthe model is shown as one set",
                     transform=axes[0].transAxes, fontsize=8)
    return sheet.save(path)


# ----------------------------------------------------------- Figure 4
MAX_CATEGORY_PANELS = 8


def fig_categories(run: RunFolder, path: str | Path) -> Path:
    """Figure 4: the standard shape image of every learned category (canonical
    frame: primary axis along y, minimax centre at the origin), its snapshots
    coloured by the order they joined, with the hull of its densest readings
    (:func:`robust_hull`) and its enclosing circle."""
    cats = run.categories
    if not cats:
        sheet = Sheet("categories", (SIZES["categories"][0], SIZES["categories"][1] // 2))
        note(sheet.fig.subplots(1, 1), "no category was learned in this run: a category is founded by a "
                                       "complete shape model (seen from every bearing bucket)")
        return sheet.save(path)
    shown = cats[:MAX_CATEGORY_PANELS]
    ncols = min(GRID_COLUMNS, len(shown))
    nrows = math.ceil(len(shown) / ncols)
    legend_cols = 3 if ncols >= 3 else 1  # the legend's three entries side by side when the grid is that wide
    legend_px = (40 if legend_cols == 3 else 90) + (30 if len(cats) > len(shown) else 0)
    sheet = Sheet("categories", _grid_size("categories", nrows, ncols, 1.0, legend_px), tight=True)
    fig = sheet.fig
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    reach = max(max(c.radius_m for c in shown), 0.2) * 1.2
    for ax, c in zip(axes, shown):
        n = len(c.snapshots)
        for k, s in enumerate(c.snapshots):
            ax.scatter(s[:, 0], s[:, 1], s=16, facecolors="none", edgecolors=[order_colour(k, n)],
                       marker=SNAPSHOT_MARKERS[k % len(SNAPSHOT_MARKERS)], linewidths=1.0, zorder=3)
        hull = robust_hull(np.concatenate(c.snapshots)) if n else c.hull
        if len(hull) >= 3:
            ax.add_patch(Polygon(hull, closed=True, fill=False, edgecolor="black", lw=1.5, zorder=4))
        ax.add_patch(Circle((0, 0), c.radius_m, fill=False, ls="--", edgecolor="#777777", lw=1))
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        members = ", ".join(f"T{m}" for m in c.members[:4]) + (" ..." if len(c.members) > 4 else "")
        metres(ax, f"category {c.id}: {len(c.members)} member{'s' if len(c.members) != 1 else ''} ({members})")
    for ax in axes[len(shown):]:
        ax.set_visible(False)
    _colour_bar(fig, axes[:len(shown)], None)
    fig.legend(handles=[
        Line2D([], [], ls="none", marker="o", markerfacecolor="none", markeredgecolor=order_colour(0, 2),
               label="snapshots (colour: order added)"),
        Line2D([], [], color="black", label=f"convex hull of the densest {HULL_KEEP:.0%} of readings"),
        Line2D([], [], color="#777777", ls="--", label="enclosing circle")],
        loc="outside lower center", ncol=legend_cols, fontsize=FONT_SIZE - 1, frameon=False)
    if len(cats) > len(shown):
        fig.suptitle(f"first {len(shown)} of {len(cats)} categories", fontsize=FONT_SIZE)
    return sheet.save(path)

