"""The SLAM figures: the trajectory and its loop closures on the map, the
pose graph, the error against a true trajectory when one is known; and the
time per stage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes

from objectmap.viz.canvas import FONT_SIZE, LOOP_COLOUR, STATIC_COLOUR, Sheet, Window, draw_grid, metres, note
from objectmap.viz.run_folder import RunFolder, RunFolderError


def truth_error(run: RunFolder):
    """(stamps, position error after SE(2) alignment, ATE result) against the
    run's truth, or None when no truth is known."""
    from objectmap.eval.trajectory import absolute_trajectory_error, associate

    truth = run.truth_trajectory
    if truth is None:
        return None
    _, ts, tp = truth
    es, ep = run.trajectory
    try:
        ate = absolute_trajectory_error(ts, tp, es, ep)
    except ValueError as exc:
        raise RunFolderError(f"{truth[0]}: cannot be compared with {run.path / 'trajectory.tum'} ({exc})") from None
    ir, _ = associate(ts, es)
    return np.sort(ts[ir]), ate.errors_m, ate


def _trajectory_panel(sheet: Sheet, ax: Axes, run: RunFolder, view: Window, err) -> None:
    """SLAM (a): the estimate, the aligned truth and the loop closures on the grid."""
    _, poses = run.trajectory
    graph = run.graph
    loops = graph.loop_closures
    draw_grid(ax, run, view, alpha=0.6)
    ax.plot(poses[:, 0], poses[:, 1], color=STATIC_COLOUR, lw=1.6, label=f"estimate ({len(poses)} scans)", zorder=3)
    if err is not None:
        _, _, tp = run.truth_trajectory  # type: ignore[misc]
        # Bring the truth into the map frame: the inverse of the estimate-to-truth alignment.
        moved = err[2].alignment.inverse().transform(tp[:, :2])
        ax.plot(moved[:, 0], moved[:, 1], color="black", lw=1.0, ls="--", label="truth (aligned)", zorder=2)
    for n, (i, j) in enumerate(loops):
        a, b = graph.pose_of(np.array([i, j]))
        ax.plot([a[0], b[0]], [a[1], b[1]], color=LOOP_COLOUR, lw=1.2, zorder=4,
                label=f"loop closures ({len(loops)})" if n == 0 else None)
    ax.plot(*poses[0, :2], marker="o", color="black", ms=6, ls="none", label="start", zorder=5)
    view.apply(ax)
    sheet.legend(ax)
    metres(ax, "(a) trajectory and loop closures")


def _graph_panel(sheet: Sheet, ax: Axes, run: RunFolder, view: Window) -> None:
    """SLAM (b): keyframes and factors."""
    graph = run.graph
    for n, rows in enumerate((graph.sequential, graph.loop_closures)):
        if not len(rows):
            continue
        a, b = graph.pose_of(rows[:, 0]), graph.pose_of(rows[:, 1])
        xs = np.column_stack((a[:, 0], b[:, 0], np.full(len(a), np.nan))).ravel()
        ys = np.column_stack((a[:, 1], b[:, 1], np.full(len(a), np.nan))).ravel()
        ax.plot(xs, ys, color="#888888" if n == 0 else LOOP_COLOUR, lw=0.8 if n == 0 else 1.2,
                label=f"{'sequential' if n == 0 else 'loop-closure'} factors ({len(rows)})", zorder=2 + n)
    ax.scatter(graph.poses[:, 0], graph.poses[:, 1], s=9, color=STATIC_COLOUR, zorder=4,
               label=f"keyframes ({len(graph.keys)})")
    if graph.fixed:
        f = graph.pose_of(np.array(graph.fixed))
        ax.plot(f[:, 0], f[:, 1], marker="*", ms=14, color="black", ls="none", label="fixed (prior)", zorder=5)
    view.apply(ax)
    sheet.legend(ax)
    metres(ax, "(b) pose graph")


def _error_panel(ax: Axes, run: RunFolder, err) -> None:
    """SLAM (c): the position error against the truth over time."""
    if err is None:
        note(ax, "(c) no true trajectory is known for this run (truth.tum in the run folder or next to the "
                 "log, or report --truth FILE): error against truth not drawn")
        return
    ts_, e, ate = err
    ax.plot(ts_ - float(run.trajectory[0][0]), e, color=STATIC_COLOUR, lw=1.3)
    ax.axhline(ate.rmse_m, color="black", ls="--", lw=1,
               label=f"RMSE {ate.rmse_m:.3f} m (max {ate.max_m:.3f} m)\nheading RMSE {ate.rot_rmse_deg:.2f}°")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error after SE(2) alignment (m)")
    ax.set_ylim(0, max(float(e.max()) * 1.3, 1e-3))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=FONT_SIZE - 1)
    ax.set_title(f"(c) error against {run.truth_trajectory[0].name}", fontsize=FONT_SIZE + 1)  # type: ignore[index]


def fig_slam(run: RunFolder, path: str | Path) -> Path:
    """SLAM: (a) the trajectory on the map with its loop closures (and the
    true trajectory when known), (b) the pose graph, (c) the position error
    against the truth (after SE(2) alignment) when known."""
    sheet = Sheet("slam")
    ax_a, ax_b, ax_c = sheet.fig.subplots(1, 3)
    poses = run.trajectory[1]
    view = Window.around(np.concatenate([poses[:, :2], run.graph.poses[:, :2]]), pad=2.0, min_size=6.0)
    err = truth_error(run)
    _trajectory_panel(sheet, ax_a, run, view, err)
    _graph_panel(sheet, ax_b, run, view)
    _error_panel(ax_c, run, err)
    return sheet.save(path)


def fig_timings(run: RunFolder, path: str | Path) -> Path:
    """Time per stage (run.json ``stage_seconds``), in milliseconds per scan."""
    sheet = Sheet("timings")
    ax = sheet.fig.subplots(1, 1)
    stages = run.stage_seconds
    scans = max(1, int(run.counts.get("scans", 0) or len(run.trajectory[0])))
    if not stages:
        note(ax, "run.json records no stage timings")
        return sheet.save(path)
    totals = [k for k in stages if "." not in k]
    order = []
    for top in totals:
        order += sorted((k for k in stages if k.startswith(top + ".")), key=lambda k: -stages[k])
        order.append(top)
    order += [k for k in stages if k not in order]
    ms = np.array([1000.0 * stages[k] / scans for k in order])
    y = np.arange(len(order))[::-1]
    colours = ["#444444" if k in totals else STATIC_COLOUR for k in order]
    ax.barh(y, ms, color=colours, height=0.7)
    ax.set_yticks(y, [f"{k} (total)" if k in totals else k for k in order])
    for yi, v in zip(y, ms):
        ax.text(v, yi, f" {v:.2f}", va="center", fontsize=FONT_SIZE - 2)
    ax.set_xlim(0, ms.max() * 1.15 if ms.max() > 0 else 1)
    ax.set_xlabel("milliseconds per scan")
    ax.grid(True, axis="x", alpha=0.3)
    secs = run.info.get("seconds") or {}
    rtf = run.info.get("realtime_factor")
    extra = f"; {secs.get('wall', 0):.1f} s wall for {secs.get('data', 0):.1f} s of data" if secs else ""
    extra += f" ({rtf:g}× real time)" if rtf else ""
    ax.set_title(f"time per stage over {scans} scans{extra}", fontsize=FONT_SIZE + 1)
    return sheet.save(path)
