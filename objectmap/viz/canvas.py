"""What every figure is drawn with: the figure itself (:class:`Sheet`, whose
legends and labels are placed once the data is drawn), the metric view
(:class:`Window`), the map layers (occupancy grid, permanent cells), the
robot, and the shared colours and sizes.

Only the object-oriented matplotlib API is used (``Figure`` + the Agg
canvas), never pyplot's global state, so figures can be drawn from threads
and never need a display.
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display, ever: figures are files

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
from matplotlib.transforms import Bbox

from objectmap.io.atomic import write_bytes
from objectmap.types import Pose
from objectmap.viz import placement
from objectmap.viz.run_folder import RunFolder

DPI = 100
# Pixel size (width, height) of each figure. The grids of panels (Figures 3
# and 4) are as tall as their panels need, at most this high; the others are
# exactly this size. A test checks every PNG against it.
SIZES: dict[str, tuple[int, int]] = {
    "individuation": (1500, 560),
    "tracking": (1400, 1000),
    "shape_model": (1400, 420),
    "categories": (1400, 720),
    "scene": (1400, 720),
    "slam": (1500, 560),
    "timings": (1000, 560),
}

STATIC_COLOUR = "#1f4e99"
DYNAMIC_COLOUR = "#d62728"
UNLABELLED_COLOUR = "#9a9a9a"
PERMANENT_COLOUR = (0.25, 0.25, 0.25)
LOOP_COLOUR = "#d62728"
CLASSIFIED_COLOUR = "#2ca02c"
OTHER_COLOUR = "#1f77b4"
TRACK_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
                 "#d62728", "#7f7f7f")
SNAPSHOT_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "*", "h", "p")
TRACKER_DEFAULT_RADIUS_M = 0.25  # drawn for a tracker that had no snapshot in a frame
FONT_SIZE = 11
CROP_MARGIN_PX = 6  # white kept around what a cropped figure holds


def track_colour(track_id: int) -> str:
    return TRACK_COLOURS[track_id % len(TRACK_COLOURS)]


class Sheet:
    """A figure whose legends and labels wait until its data is drawn.

    :meth:`legend` and :meth:`label` only record what to place; :meth:`save`
    lays the figure out, then puts each legend in the emptiest corner of its
    panel (or below the panel when every corner covers data) and each label
    where it covers neither data nor another label (see
    :mod:`objectmap.viz.placement`), freezes the layout and writes the PNG.
    ``tight`` crops the PNG to what was drawn (grids of panels, whose height
    follows their content), never beyond the canvas of :data:`SIZES`.
    """

    def __init__(self, name: str, size: tuple[int, int] | None = None, tight: bool = False):
        w, h = size or SIZES[name]
        self.fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, layout="constrained")
        FigureCanvasAgg(self.fig)
        self.tight = tight
        self._legends: list[tuple[Axes, dict]] = []
        self._labels: list[placement.Label] = []

    def legend(self, ax: Axes, **style) -> None:
        self._legends.append((ax, {"fontsize": FONT_SIZE - 2, "framealpha": 0.9} | style))

    def label(self, ax: Axes, text: str, xy: Sequence[float], clear_m: float = 0.0, clear_px: float = 0.0,
              **style) -> None:
        """``text`` next to the data point ``xy``, outside a circle of ``clear_m``
        metres (and at least ``clear_px`` pixels) around it."""
        self._labels.append(placement.Label(ax, text, (float(xy[0]), float(xy[1])), clear_m,
                                            {"fontsize": FONT_SIZE - 1} | style, clear_px))

    def save(self, path: str | Path) -> Path:
        """The PNG, written atomically, with every legend and label placed."""
        fig = self.fig
        if self._legends:
            fig.canvas.draw()
            busy = placement.busy_pixels(fig)
            below = [placement.place_legend(ax, busy, style) for ax, style in self._legends]
            if any(below):
                fig.canvas.draw()  # a legend below its panel takes one more pass of the layout to settle
        if self._labels or self.tight:
            fig.canvas.draw()
            fig.set_layout_engine("none")  # labels and the crop are in pixels: nothing may move after this
        if self._labels:
            placement.place_labels(self._labels, placement.busy_pixels(fig))
        buf = io.BytesIO()
        extra = {"bbox_inches": self._drawn_part()} if self.tight else {}
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None}, **extra)
        path = Path(path)
        write_bytes(path, buf.getvalue())
        return path


    def _drawn_part(self) -> Bbox:
        """The part of the canvas holding everything drawn, with a small margin (inches)."""
        rgb = np.asarray(self.fig.canvas.buffer_rgba())[..., :3]
        rows, cols = np.nonzero(rgb.min(axis=-1) < 250)
        h, w = rgb.shape[:2]
        if not len(rows):
            return Bbox.from_extents(0, 0, w / DPI, h / DPI)
        x0, x1 = max(cols.min() - CROP_MARGIN_PX, 0), min(cols.max() + 1 + CROP_MARGIN_PX, w)
        top, bottom = max(rows.min() - CROP_MARGIN_PX, 0), min(rows.max() + 1 + CROP_MARGIN_PX, h)
        return Bbox.from_extents(x0 / DPI, (h - bottom) / DPI, x1 / DPI, (h - top) / DPI)


def note(ax: Axes, text: str) -> None:
    """A panel that explains what is missing instead of showing it."""
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ax.spines.values():
        side.set_color("#bbbbbb")
    ax.text(0.5, 0.5, "\n".join(textwrap.wrap(text, 38)), ha="center", va="center", transform=ax.transAxes,
            fontsize=FONT_SIZE, color="#555555")


def metres(ax: Axes, title: str | None = None) -> None:
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=FONT_SIZE + 1)


@dataclass(frozen=True)
class Window:
    """An axis-aligned view (metres), square-ish so equal aspect fills the panel."""

    x0: float
    x1: float
    y0: float
    y1: float

    @classmethod
    def around(cls, points: np.ndarray, pad: float, min_size: float = 1.0, aspect: float = 1.0) -> Window:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            pts = np.zeros((1, 2))
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        c = (lo + hi) / 2
        w, h = max(hi[0] - lo[0], min_size), max(hi[1] - lo[1], min_size)
        # Widen the short side so the panel's aspect is filled at equal scale.
        if w / h < aspect:
            w = h * aspect
        else:
            h = w / aspect
        return cls(c[0] - w / 2, c[0] + w / 2, c[1] - h / 2, c[1] + h / 2)

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    def apply(self, ax: Axes) -> None:
        ax.set_xlim(self.x0, self.x1)
        ax.set_ylim(self.y0, self.y1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points).reshape(-1, 2)
        return (p[:, 0] >= self.x0) & (p[:, 0] <= self.x1) & (p[:, 1] >= self.y0) & (p[:, 1] <= self.y1)

    def rectangle(self, **style) -> Rectangle:
        return Rectangle((self.x0, self.y0), self.x1 - self.x0, self.y1 - self.y0, fill=False, **style)


def draw_grid(ax: Axes, run: RunFolder, window: Window | None = None, alpha: float = 1.0) -> None:
    """The occupancy grid as map_server shows it: black occupied, white free, grey unknown."""
    m = run.map
    image = m.image
    left, right, bottom, top = m.extent()
    if window is not None:  # crop first: a building's grid is millions of cells
        res = m.resolution
        c0 = int(np.clip(math.floor((window.x0 - left) / res), 0, image.shape[1]))
        c1 = int(np.clip(math.ceil((window.x1 - left) / res), 0, image.shape[1]))
        r0 = int(np.clip(math.floor((top - window.y1) / res), 0, image.shape[0]))
        r1 = int(np.clip(math.ceil((top - window.y0) / res), 0, image.shape[0]))
        if c1 <= c0 or r1 <= r0:
            return
        image = image[r0:r1, c0:c1]
        left, right, top, bottom = left + c0 * res, left + c1 * res, top - r0 * res, top - r1 * res
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, origin="upper", extent=(left, right, bottom, top),
              interpolation="nearest", alpha=alpha, zorder=0)
    # Beyond the grid nothing was observed: show it as unknown, not as free.
    grey = 1.0 - alpha * (1.0 - 205.0 / 255.0)
    ax.set_facecolor((grey, grey, grey))


def known_window(run: RunFolder, pad: float = 1.0, aspect: float = 1.0) -> Window:
    """The part of the grid that was ever observed."""
    m = run.map
    rows, cols = np.nonzero(m.image != 205)
    if len(rows) == 0:
        return Window.around(np.zeros((1, 2)), pad, 4.0, aspect)
    left, _, _, top = m.extent()
    xs = left + np.array([cols.min(), cols.max() + 1]) * m.resolution
    ys = top - np.array([rows.max() + 1, rows.min()]) * m.resolution
    return Window.around(np.column_stack((xs, ys)), pad, 4.0, aspect)


def draw_permanent(ax: Axes, run: RunFolder, window: Window, alpha: float = 1.0,
                   colour=PERMANENT_COLOUR) -> None:
    """The permanent cells of scene.json, cropped to the window, as a raster."""
    scene = run.scene
    st = scene.static
    mask = scene.permanent_mask()
    ox, oy = st.origin
    res = st.resolution_m
    c0 = int(np.clip(math.floor((window.x0 - ox) / res), 0, mask.shape[1]))
    c1 = int(np.clip(math.ceil((window.x1 - ox) / res), 0, mask.shape[1]))
    r0 = int(np.clip(math.floor((window.y0 - oy) / res), 0, mask.shape[0]))
    r1 = int(np.clip(math.ceil((window.y1 - oy) / res), 0, mask.shape[0]))
    if c1 <= c0 or r1 <= r0:
        return
    sub = mask[r0:r1, c0:c1]
    rgba = np.zeros(sub.shape + (4,), dtype=np.float32)
    rgba[sub] = (*colour, alpha)
    ax.imshow(rgba, origin="lower", extent=(ox + c0 * res, ox + c1 * res, oy + r0 * res, oy + r1 * res),
              interpolation="nearest", zorder=0)


def robot(ax: Axes, pose: Pose, size: float, **style) -> None:
    """The robot as a triangle (▷) pointing along its heading."""
    tri = pose.transform(np.array([[0.6, 0.0], [-0.4, 0.45], [-0.4, -0.45]]) * size)
    style = {"facecolor": "#ffd400", "edgecolor": "black", "lw": 1.2, "zorder": 6} | style
    ax.add_patch(Polygon(tri, closed=True, **style))


def relative_time(run: RunFolder, stamp: float) -> float:
    stamps = run.trajectory[0]
    return stamp - float(stamps[0]) if len(stamps) else stamp


def spread(items: Sequence, k: int) -> list:
    """Up to k items evenly spread over a sequence, first and last included."""
    if len(items) <= k:
        return list(items)
    return [items[round(float(i))] for i in np.linspace(0, len(items) - 1, k)]
