"""Figures 1 and 2 of Modayil & Kuipers, from the scans of a run re-read with
its labels: individuation (one scan's readings, static or dynamic, and their
δ_I clusters with their trackers) and tracking (trackers over time, and the
snapshots of one moving and one still object)."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from objectmap.types import Pose, ReadingLabel
from objectmap.viz.canvas import (
    DYNAMIC_COLOUR,
    FONT_SIZE,
    PERMANENT_COLOUR,
    STATIC_COLOUR,
    TRACK_COLOURS,
    TRACKER_DEFAULT_RADIUS_M,
    UNLABELLED_COLOUR,
    Sheet,
    Window,
    draw_grid,
    draw_permanent,
    known_window,
    metres,
    note,
    relative_time,
    robot,
    spread,
    track_colour,
)
from objectmap.viz.placement import distinct_colours
from objectmap.viz.run_folder import Frame, ObjectView, RunFolder, ScanReadings, finite_radius


def _dynamic_clusters(readings: ScanReadings, delta_I: float) -> tuple[np.ndarray, np.ndarray]:
    """The scan's dynamic readings and their δ_I cluster labels (as individuation makes them)."""
    from objectmap.objects.individuation import cluster

    dyn = readings.points[readings.labels == ReadingLabel.DYNAMIC]
    return dyn, cluster(dyn, delta_I) if len(dyn) else np.zeros(0, dtype=np.int64)


def _tracker_snapshot(readings: ScanReadings, x: float, y: float, radius: float, delta_I: float) -> np.ndarray | None:
    """The points of the δ_I cluster the tracker at (x, y) followed in this scan:
    the cluster whose centre is nearest it, within its radius or δ_I."""
    from objectmap.objects.individuation import cluster_extents

    dyn, labels = _dynamic_clusters(readings, delta_I)
    if not len(dyn):
        return None
    centres, _ = cluster_extents(dyn, labels)
    d = np.hypot(centres[:, 0] - x, centres[:, 1] - y)
    k = int(np.argmin(d))
    if d[k] > max(radius if math.isfinite(radius) else 0.0, delta_I):
        return None
    return dyn[labels == k]


# ----------------------------------------------------------- Figure 1
def _pick_individuation_scan(run: RunFolder) -> int:
    """The scan that shows individuation best: most moving trackers, then
    most trackers, then most dynamic readings."""
    _, rows = run.labels
    dyn = np.array([np.count_nonzero(r == ReadingLabel.DYNAMIC) for r in rows])
    if run.has("tracks.jsonl") and len(run.frames) == len(rows):
        n_moving = np.array([sum(t.moving for t in f.tracks) for f in run.frames])
        n_tracks = np.array([len(f.tracks) for f in run.frames])
    else:
        n_moving = n_tracks = np.zeros(len(rows))
    score = 1e6 * np.minimum(n_moving, 5) + 1e3 * np.minimum(n_tracks, 20) + np.minimum(dyn, 999)
    return int(np.argmax(score)) if len(score) else 0


def _readings_panel(sheet: Sheet, ax: Axes, run: RunFolder, readings: ScanReadings, box: Window, index: int) -> None:
    """Figure 1(b): one scan's readings by label over the faint grid."""
    draw_grid(ax, run, box, alpha=0.25)
    # Markers shrink as the box grows, so a dense scan stays legible.
    shrink = float(np.clip(8.0 / box.width, 0.35, 1.0))
    style = {ReadingLabel.STATIC: ("+", STATIC_COLOUR, "static", 40 * shrink, 1.2),
             ReadingLabel.DYNAMIC: ("s", DYNAMIC_COLOUR, "dynamic", 34 * shrink, 1.2),
             ReadingLabel.UNLABELLED: (".", UNLABELLED_COLOUR, "unlabelled", 20 * shrink, 1.0)}
    for label, (marker, colour, name, size, lw) in style.items():
        pts = readings.points[readings.labels == label]
        pts = pts[box.contains(pts)]
        if label == ReadingLabel.DYNAMIC:
            ax.scatter(pts[:, 0], pts[:, 1], s=size, marker=marker, facecolors="none", edgecolors=colour,
                       linewidths=lw, label=f"{name} ({len(pts)})", zorder=3)
        else:
            ax.scatter(pts[:, 0], pts[:, 1], s=size, marker=marker, c=colour, linewidths=lw,
                       label=f"{name} ({len(pts)})", zorder=2)
    robot(ax, readings.pose, size=box.width / 30)
    box.apply(ax)
    sheet.legend(ax, fontsize=FONT_SIZE - 1)
    metres(ax, f"(b) scan {index} at t = {relative_time(run, readings.stamp):.1f} s: static + / dynamic □")


def _clusters_panel(sheet: Sheet, ax: Axes, run: RunFolder, readings: ScanReadings | None, frame: Frame | None,
                    pose: Pose, box: Window, problem: str | None) -> None:
    """Figure 1(c): the scan's dynamic readings clustered with δ_I, with the trackers."""
    if readings is None and frame is None:
        note(ax, f"(c) clusters not shown: {problem}; the run has no tracks.jsonl")
        return
    delta_I = run.config.objects.individuation.delta_I_m
    handles = []
    if readings is not None:
        dyn, labels = _dynamic_clusters(readings, delta_I)
        n = int(labels.max()) + 1 if len(labels) else 0
        parts = [dyn[labels == k] for k in range(n)]
        # Neighbouring clusters never share a colour, however many there are.
        colours = distinct_colours([p.mean(axis=0) for p in parts], TRACK_COLOURS, near=4 * delta_I + 1.0)
        for pts, colour in zip(parts, colours):
            ax.scatter(pts[:, 0], pts[:, 1], s=18, marker="s", color=colour, zorder=3)
        if n:
            handles.append(Line2D([], [], ls="none", marker="s", color=TRACK_COLOURS[0],
                                  label=rf"{n} clusters ($\delta_I$ = {delta_I:g} m)"))
    if frame is not None:
        for t in frame.tracks:
            r = finite_radius(t, TRACKER_DEFAULT_RADIUS_M) + 0.1
            ax.add_patch(Circle((t.x, t.y), r, fill=False, lw=2, edgecolor="black",
                                ls="-" if math.isfinite(t.radius) else "--", zorder=4))
            sheet.label(ax, f"T{t.id}", (t.x, t.y), clear_m=r)
        handles.append(Line2D([], [], ls="none", marker="o", markerfacecolor="none", markeredgecolor="black",
                              markersize=12, label=f"{len(frame.tracks)} trackers"))
    robot(ax, pose, size=box.width / 30)
    if readings is None:
        ax.text(0.02, 0.02, f"readings not shown: {problem}", transform=ax.transAxes, fontsize=9)
    box.apply(ax)
    if handles:
        sheet.legend(ax, handles=handles, fontsize=FONT_SIZE - 1)
    metres(ax, "(c) dynamic readings clustered, with trackers")


def fig_individuation(run: RunFolder, path: str | Path) -> Path:
    """Figure 1: (a) the occupancy grid, (b) one scan's readings labelled static
    or dynamic, (c) the dynamic readings clustered, with their trackers."""
    sheet = Sheet("individuation")
    ax_a, ax_b, ax_c = sheet.fig.subplots(1, 3)
    index = _pick_individuation_scan(run)
    readings = None
    problem = run.log_problem
    if problem is None:
        readings = run.readings([index]).get(index)
        if readings is None:
            problem = f"scan {index} of the run is not in the input log"
    frame: Frame | None = run.frames[index] if run.has("tracks.jsonl") and index < len(run.frames) else None
    pose = readings.pose if readings is not None else (frame.pose if frame is not None
                                                        else Pose.from_array(run.trajectory[1][index]))

    # The boxed region: the scan's dynamic readings, its trackers and the robot.
    focus = [np.array([[pose.x, pose.y]])]
    if readings is not None:
        dyn = readings.points[readings.labels == ReadingLabel.DYNAMIC]
        focus.append(dyn if len(dyn) else readings.points)
    if frame is not None and frame.tracks:
        focus.append(np.array([[t.x, t.y] for t in frame.tracks]))
    box = Window.around(np.concatenate(focus), pad=1.0, min_size=6.0)

    draw_grid(ax_a, run, known_window(run))
    known_window(run).apply(ax_a)
    ax_a.add_patch(box.rectangle(edgecolor=DYNAMIC_COLOUR, lw=2, zorder=5))
    robot(ax_a, pose, size=max(0.4, box.width / 20))
    metres(ax_a, "(a) occupancy grid (box: panels b, c)")
    if readings is None:
        note(ax_b, f"(b) readings of scan {index} not shown: {problem}")
    else:
        _readings_panel(sheet, ax_b, run, readings, box, index)
    _clusters_panel(sheet, ax_c, run, readings, frame, pose, box, problem)
    return sheet.save(path)


# ----------------------------------------------------------- Figure 2
def _frames_of(run: RunFolder) -> tuple[Frame, ...]:
    return run.frames if run.has("tracks.jsonl") else ()


def _moving_tracker(run: RunFolder) -> int | None:
    """The mover (``kind == "mover"``, as eval scores it) in the most frames; for
    a run of an older objectmap, whose tracks carry no kind, the tracker flagged
    moving in the most frames."""
    frames = _frames_of(run)
    by_kind = bool(frames) and run.track_log.has_kind
    counts: dict[int, int] = {}
    for f in frames:
        for t in f.tracks:
            if (t.kind == "mover") if by_kind else t.moving:
                counts[t.id] = counts.get(t.id, 0) + 1
    return max(counts, key=lambda k: (counts[k], -k)) if counts else None


def _still_object(run: RunFolder, exclude: int | None = None) -> ObjectView | None:
    """The best-modelled still object (not a mover, as eval counts movers, nor
    moving at its end): classified first, then the most model snapshots, then
    the longest life."""
    cands = [o for o in run.objects if o.id != exclude and o.kind != "mover" and not o.moving]
    if not cands:
        return None
    return max(cands, key=lambda o: (o.category is not None, len(o.shape_snapshots), len(o.shape_model),
                                     len(o.trajectory), -o.id))


def _track_frames(run: RunFolder, track_id: int) -> list[tuple[Frame, object]]:
    return [(f, t) for f in _frames_of(run) for t in f.tracks if t.id == track_id]


def _instants_row(sheet: Sheet, run: RunFolder, axes: Sequence[Axes], chosen: Sequence[Frame], mover: int | None,
                  named: tuple[int | None, ...]) -> None:
    """Figure 2, top: every tracker at a few instants, over the faint permanent cells."""
    pts = [np.array([[f.pose.x, f.pose.y] for f in chosen])]
    pts += [np.array([[t.x, t.y]]) for f in chosen for t in f.tracks]
    view = Window.around(np.concatenate(pts), pad=1.5, min_size=5.0, aspect=1.2)
    trail = np.array([(f.stamp, t.x, t.y) for f, t in _track_frames(run, mover)]) if mover is not None else None
    for ax, f in zip(axes, chosen):
        draw_permanent(ax, run, view, alpha=0.3)
        if trail is not None:
            past = trail[trail[:, 0] <= f.stamp]
            ax.plot(past[:, 1], past[:, 2], color=track_colour(mover), lw=1.2, alpha=0.7, zorder=2)
        for t in f.tracks:
            r = finite_radius(t, TRACKER_DEFAULT_RADIUS_M) + 0.05
            ax.add_patch(Circle((t.x, t.y), r, fill=t.moving, alpha=0.8 if t.moving else 1.0, lw=1.5,
                                facecolor=track_colour(t.id), edgecolor=track_colour(t.id), zorder=3))
            if t.id in named:
                sheet.label(ax, f"T{t.id}", (t.x, t.y), clear_m=r)
        robot(ax, f.pose, size=view.width / 25)
        view.apply(ax)
        n = len(f.tracks)
        metres(ax, f"t = {relative_time(run, f.stamp):.1f} s ({n} tracker{'' if n == 1 else 's'})")
    for ax in axes[len(chosen):]:
        ax.set_visible(False)
    # The key of the whole row, above it: no panel of four small maps has a corner to spare.
    sheet.fig.legend(handles=[
        Line2D([], [], ls="none", marker="o", color=TRACK_COLOURS[0], markersize=9, label="moving tracker"),
        Line2D([], [], ls="none", marker="o", markerfacecolor="none", markeredgecolor=TRACK_COLOURS[0],
               markersize=9, label="still tracker"),
        Rectangle((0, 0), 1, 1, color=PERMANENT_COLOUR, alpha=0.3, label="permanent cells"),
        Line2D([], [], color=TRACK_COLOURS[0], lw=1.2, alpha=0.7, label="the moving object's path")],
        loc="outside upper center", ncol=4, fontsize=FONT_SIZE - 1, frameon=False)


def fig_tracking(run: RunFolder, path: str | Path) -> Path:
    """Figure 2: top, tracked objects at a few instants over the faint permanent
    cells; middle, the snapshots of one moving object; bottom, those of one
    still object."""
    sheet = Sheet("tracking")
    cols = 4
    axes = sheet.fig.subplots(3, cols)
    frames = _frames_of(run)
    mover = _moving_tracker(run)
    still = _still_object(run, exclude=mover)
    delta_I = run.config.objects.individuation.delta_I_m

    # Instants for the top row: over the mover's life, else the still object's, else the busiest frames.
    if mover is not None:
        chosen = [f for f, _ in spread(_track_frames(run, mover), cols)]
    elif still is not None:
        chosen = [f for f, _ in spread(_track_frames(run, still.id), cols)]
    else:
        chosen = sorted(sorted(frames, key=lambda f: -len(f.tracks))[:cols], key=lambda f: f.index)
    if not chosen:
        for ax in axes[0]:
            note(ax, "no trackers in this run" if frames else "the run has no tracks.jsonl")
    else:
        _instants_row(sheet, run, axes[0], chosen, mover, (mover, still.id if still else None))
    for row, track_id, what in ((1, mover, "moving object"), (2, still.id if still else None, "still object")):
        _snapshot_row(run, axes[row], track_id, what, delta_I)
    return sheet.save(path)


def _snapshot_row(run: RunFolder, axes: Sequence[Axes], track_id: int | None, what: str, delta_I: float) -> None:
    """One tracker's snapshots at a few instants of its life, re-individuated
    from the log (the points of the cluster it followed), each panel centred
    on it at one scale."""
    if track_id is None:
        for ax in axes:
            note(ax, f"no {what} was tracked in this run")
        return
    frames = _track_frames(run, track_id)
    # Frames where the tracker had a snapshot (a missed frame has no radius).
    life = spread([ft for ft in frames if math.isfinite(ft[1].radius)] or frames, len(axes))
    if not life:
        for ax in axes:
            note(ax, f"tracker T{track_id} appears in no frame")
        return
    readings = run.readings([f.index for f, _ in life]) if run.log_problem is None else {}
    snaps = []
    for f, t in life:
        r = readings.get(f.index)
        snaps.append(None if r is None else _tracker_snapshot(r, t.x, t.y, t.radius, delta_I))
    extent = max([np.ptp(s, axis=0).max() for s in snaps if s is not None and len(s) > 1] +
                 [2 * finite_radius(t, TRACKER_DEFAULT_RADIUS_M) for _, t in life] + [0.6])
    half = extent / 2 + 0.25
    colour = track_colour(track_id)
    for ax, (f, t), s in zip(axes, life, snaps):
        centre = np.array([t.x, t.y]) if s is None else s.mean(axis=0)
        view = Window(centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half)
        if s is not None:
            ax.scatter(s[:, 0], s[:, 1], s=28, marker="s", facecolors="none", edgecolors=colour, linewidths=1.3,
                       zorder=3)
            ax.plot([t.x], [t.y], marker="+", color="black", ms=10, zorder=4)
            label = f"{len(s)} readings"
        else:
            ax.add_patch(Circle((t.x, t.y), finite_radius(t, TRACKER_DEFAULT_RADIUS_M), fill=False, lw=1.5,
                                edgecolor=colour, ls="--"))
            label = "no snapshot" if run.log_problem is None else "log not available"
        view.apply(ax)
        metres(ax, f"T{track_id} ({what}), t = {relative_time(run, f.stamp):.1f} s")
        ax.text(0.03, 0.04, label, transform=ax.transAxes, fontsize=FONT_SIZE - 2)
    for ax in axes[len(life):]:
        ax.set_visible(False)
    if run.log_problem is not None:
        axes[0].text(0.03, 0.92, "snapshots need the input log:\n" + "\n".join(textwrap.wrap(run.log_problem, 40)),
                     transform=axes[0].transAxes, fontsize=8, va="top")
