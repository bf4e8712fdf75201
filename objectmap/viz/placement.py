"""Where legends and labels go: never on the data they explain.

Both work on the figure as drawn so far (:func:`busy_pixels`): a pixel is
*busy* when it is dark or coloured — map walls, readings, trajectories,
hulls — and free when it is white or the pale grey of free or unknown space.
A legend takes the corner (or edge) of its panel where it covers the fewest
busy pixels, or goes below the panel when every place covers data. Labels
are placed one by one, greedily: of the positions on rings around the point
they name (outside the object's own circle), each takes the one that covers
the fewest busy pixels and no label placed before it, preferring the nearest;
a label pushed away from its point gets a leader line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

# A legend may cover this share of busy pixels inside its panel before it moves below the panel.
LEGEND_MAX_COVER = 0.005
LEGEND_PLACES = ("upper right", "upper left", "lower left", "lower right", "center right", "center left",
                 "upper center", "lower center")
LABEL_GAPS_PX = (2, 6, 12, 20, 32, 48, 70, 100)  # rings around the point's clear circle
LABEL_DIRECTIONS = 16
LEADER_FROM_PX = 12  # a label at least this far from its point's circle gets a leader line
# A label's cost: the share of its box on data, weighed so that covering 1 % of the box costs as much as
# moving 100 px further away; another label under it costs more than any place on data.
COVER_COST = 20.0
DISTANCE_COST_PER_PX = 0.002
LABEL_ON_LABEL_COST = 50.0


@dataclass(frozen=True)
class Box:
    """A rectangle in display pixels (origin bottom left)."""

    x0: float
    y0: float
    x1: float
    y1: float

    @classmethod
    def centred(cls, cx: float, cy: float, w: float, h: float) -> Box:
        return cls(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)

    def overlaps(self, other: Box) -> bool:
        return self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1

    def inside(self, other: Box) -> bool:
        return self.x0 >= other.x0 and self.x1 <= other.x1 and self.y0 >= other.y0 and self.y1 <= other.y1


class BusyPixels:
    """Busy pixels of a rendered figure, with the busy share of any box in O(1)
    (a summed-area table)."""

    def __init__(self, busy: np.ndarray):
        self.height, self.width = busy.shape
        table = np.zeros((self.height + 1, self.width + 1), dtype=np.int64)
        table[1:, 1:] = np.cumsum(np.cumsum(busy[::-1], axis=0), axis=1)  # row 0 at the bottom, as display y
        self._table = table

    def share(self, box: Box) -> float:
        x0, x1 = (int(np.clip(round(v), 0, self.width)) for v in (box.x0, box.x1))
        y0, y1 = (int(np.clip(round(v), 0, self.height)) for v in (box.y0, box.y1))
        if x1 <= x0 or y1 <= y0:
            return 0.0
        t = self._table
        return float(t[y1, x1] - t[y0, x1] - t[y1, x0] + t[y0, x0]) / ((x1 - x0) * (y1 - y0))


def busy_pixels(fig: Figure) -> BusyPixels:
    """The busy pixels of ``fig`` as last drawn (``fig.canvas.draw()`` first)."""
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(np.float32) / 255.0
    lo, hi = rgb.min(axis=-1), rgb.max(axis=-1)
    return BusyPixels((lo < 0.8) | (hi - lo > 0.2))


def _box(bbox) -> Box:
    return Box(bbox.x0, bbox.y0, bbox.x1, bbox.y1)


def place_legend(ax: Axes, busy: BusyPixels, style: dict) -> bool:
    """The legend in the place of ``ax`` where it covers the least data, or
    below ``ax`` (clear of its tick labels) when every place covers data;
    True when below."""
    renderer = ax.figure.canvas.get_renderer()
    legend = ax.legend(loc=LEGEND_PLACES[0], **style)
    best: tuple[float, str] | None = None
    for loc in LEGEND_PLACES:
        legend.set_loc(loc)
        cover = busy.share(_box(legend.get_window_extent(renderer)))
        if best is None or cover < best[0] - 1e-9:
            best = (cover, loc)
    if best is not None and best[0] <= LEGEND_MAX_COVER:
        legend.set_loc(best[1])
        return False
    legend.remove()
    # Below the panel, clear of its tick labels and x label. The panel shrinks to make room for the
    # legend once it is there, so the gap (pixels) is given as a share of the panel's height after that.
    gap_px = ax.bbox.y0 - ax.get_tightbbox(renderer).y0 + 4
    n = len(style["handles"]) if "handles" in style else len(ax.get_legend_handles_labels()[1])
    for ncol in range(max(n, 1), 0, -1):  # as many columns as fit under the panel
        legend = ax.legend(loc="upper center", ncol=ncol, **style)
        size = legend.get_window_extent(renderer)
        legend.remove()
        if ncol == 1 or size.width <= ax.bbox.width * 1.15:
            break
    shrunk = max(ax.bbox.height - size.height, ax.bbox.height / 2)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -gap_px / shrunk), ncol=ncol, **style)
    return True


@dataclass(frozen=True)
class Label:
    """A text to place near the data point ``xy`` of ``ax``, outside a circle
    of ``clear_m`` metres around it (the object it names)."""

    ax: Axes
    text: str
    xy: tuple[float, float]
    clear_m: float = 0.0
    style: dict = field(default_factory=dict)
    clear_px: float = 0.0  # at least this: the radius of a marker, which does not scale with the data


def _candidates(anchor: np.ndarray, clear_px: float, w: float, h: float):
    """(gap, box) of every position tried, nearest first; above the point first on each ring."""
    angles = math.pi / 2 + np.arange(LABEL_DIRECTIONS) * 2 * math.pi / LABEL_DIRECTIONS
    for gap in LABEL_GAPS_PX:
        r = clear_px + gap
        for a in angles:
            c, s = math.cos(a), math.sin(a)
            # The box touches the ring: its centre is pushed out by half its size along the direction.
            yield gap, Box.centred(anchor[0] + c * r + c * w / 2, anchor[1] + s * r + s * h / 2, w, h)


def _best_place(label: Label, anchor: np.ndarray, clear_px: float, size: tuple[float, float],
                busy: BusyPixels, taken: Sequence[Box]) -> tuple[int, Box] | None:
    frame = _box(label.ax.bbox)
    frame = Box(frame.x0 + 2, frame.y0 + 2, frame.x1 - 2, frame.y1 - 2)
    best: tuple[float, int, Box] | None = None
    for gap, box in _candidates(anchor, clear_px, *size):
        if not box.inside(frame):
            continue
        cost = COVER_COST * busy.share(box) + DISTANCE_COST_PER_PX * gap
        if any(box.overlaps(t) for t in taken):
            cost += LABEL_ON_LABEL_COST
        if best is None or cost < best[0] - 1e-12:
            best = (cost, gap, box)
    return None if best is None else (best[1], best[2])


def place_labels(labels: Sequence[Label], busy: BusyPixels) -> list[Box]:
    """Draw every label where it covers the least data and no other label;
    returns their boxes (display pixels). A label whose point is outside its
    panel is not drawn."""
    taken: list[Box] = []
    for label in labels:
        ax = label.ax
        renderer = ax.figure.canvas.get_renderer()
        anchor = ax.transData.transform(label.xy)
        if not ax.bbox.contains(*anchor):
            continue
        edge = ax.transData.transform((label.xy[0] + label.clear_m, label.xy[1]))
        clear_px = max(abs(float(edge[0] - anchor[0])), label.clear_px)
        probe = ax.text(0, 0, label.text, **label.style)
        extent = probe.get_window_extent(renderer)
        probe.remove()
        size = (extent.width + 4, extent.height + 2)
        place = _best_place(label, anchor, clear_px, size, busy, taken)
        if place is None:  # the panel is smaller than the label: above the point, as it comes
            place = (0, Box.centred(anchor[0], anchor[1] + clear_px + size[1] / 2, *size))
        gap, box = place
        to_points = 72.0 / ax.figure.dpi
        offset = ((box.x0 + box.x1) / 2 - anchor[0]) * to_points, ((box.y0 + box.y1) / 2 - anchor[1]) * to_points
        arrow = None
        if gap >= LEADER_FROM_PX:
            arrow = {"arrowstyle": "-", "lw": 0.8, "color": label.style.get("color", "black"), "shrinkA": 0,
                     "shrinkB": clear_px * to_points + 1}
        ax.annotate(label.text, label.xy, xytext=offset, textcoords="offset points", ha="center", va="center",
                    arrowprops=arrow, zorder=7, **label.style)
        taken.append(box)
    return taken


def distinct_colours(centres: np.ndarray, palette: Sequence[str], near: float) -> list[str]:
    """A colour per point such that points closer than ``near`` differ in
    colour as long as the palette allows (greedy, in the given order)."""
    pts = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    chosen: list[int] = []
    for i, p in enumerate(pts):
        close = [chosen[j] for j in range(i) if np.hypot(*(pts[j] - p)) < near]
        uses = np.bincount(np.array(close, dtype=np.int64), minlength=len(palette))
        chosen.append(int(np.argmin(uses)))  # the first colour no near point has, else the least used
    return [palette[k] for k in chosen]
