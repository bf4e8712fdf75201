"""Checks across keys: settings that each validate but together would fail a stage, or the machine."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from objectmap.config.layout import key
from objectmap.config.sections import REFERENCE_MAX_CELLS, RIM_MAX_CELLS

if TYPE_CHECKING:
    from objectmap.config.model import Config

# Bytes per grid cell: log-odds (8), flags (1), scratch and slot indices (4 + 4).
_GRID_CELL_BYTES = 3  # int16 log-odds + uint8 flags (objectmap/slam/grid/cells.py)
# Bytes per (angle, point) of the correlative search's rotated scan: x and y as float64.
_ROTATION_BYTES = 16
# Points a scan may bring to the matcher after voxel thinning (a 1081-beam laser, generously).
_SCAN_POINTS = 4096


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _conflicts(cfg: Config) -> list[str]:
    """What a stage would refuse at run time, as lines that name the keys."""
    out = []
    s, m, lc, g, tr = cfg.sensor, cfg.slam.matcher, cfg.slam.loop_closure, cfg.grid, cfg.objects.tracking
    if s.max_range_m is not None and s.max_range_m <= s.min_range_m:
        out.append(f"sensor.max_range_m = {s.max_range_m:g} must be above sensor.min_range_m = {s.min_range_m:g}: "
                   "no reading would be valid")
    if s.physical_max_range_m <= s.min_range_m:
        out.append(f"sensor.physical_max_range_m = {s.physical_max_range_m:g} must be above sensor.min_range_m = "
                   f"{s.min_range_m:g}: no reading would be valid")
    if m.coarse_resolution_m < m.fine_resolution_m:
        out.append(f"{key('slam.matcher.coarse_resolution_m')} = {m.coarse_resolution_m:g} must not be finer than "
                   f"{key('slam.matcher.fine_resolution_m')} = {m.fine_resolution_m:g}")
    # The correlative reference spans the local map's returns (within max_point_range_m of a scan, all round)
    # at the fine resolution; a loop closure's at the coarser of its own and the front end's.
    for what, reach, res, named in (
        ("the front end's", m.max_point_range_m, m.fine_resolution_m,
         (key("slam.matcher.max_point_range_m"), key("slam.matcher.fine_resolution_m"))),
        ("a loop closure's", lc.max_point_range_m, max(m.fine_resolution_m, lc.resolution_m),
         (key("slam.loop_closure.max_point_range_m"), key("slam.loop_closure.resolution_m"))),
    ):
        cells = math.ceil(2 * reach / res) ** 2
        if cells > REFERENCE_MAX_CELLS:
            out.append(f"{named[0]} = {reach:g} m at {named[1]} = {res:g} m: {what} reference of a scan that sees "
                       f"that far all round would be {cells:,} cells, more than the matcher's {REFERENCE_MAX_CELLS:,}")
    if lc.min_search_radius_m > lc.max_search_radius_m:
        out.append(f"{key('slam.loop_closure.min_search_radius_m')} = {lc.min_search_radius_m:g} must not exceed "
                   f"{key('slam.loop_closure.max_search_radius_m')} = {lc.max_search_radius_m:g}")
    if g.log_odds_min >= _logit(g.unoccupied_probability):
        out.append(f"{key('grid.log_odds_min')} = {g.log_odds_min:g} cannot reach grid.unoccupied_probability = "
                   f"{g.unoccupied_probability:g} (log-odds {_logit(g.unoccupied_probability):.3f}): no cell could "
                   "ever become transient")
    if g.log_odds_max <= _logit(g.occupied_probability):
        out.append(f"{key('grid.log_odds_max')} = {g.log_odds_max:g} cannot reach {key('grid.occupied_probability')} = "
                   f"{g.occupied_probability:g} (log-odds {_logit(g.occupied_probability):.3f}): no cell could ever "
                   "be occupied")
    if g.rim_width_m is not None:
        rim = max(1, round(g.rim_width_m / g.resolution_m))
        if rim > RIM_MAX_CELLS:
            out.append(f"{key('grid.rim_width_m')} = {g.rim_width_m:g} m is {rim} cells at grid.resolution_m = "
                       f"{g.resolution_m:g} m; at most {RIM_MAX_CELLS} cells "
                       f"({RIM_MAX_CELLS * g.resolution_m:g} m) are supported")
    if tr.smoothing.predict_in_dS and not tr.smoothing.enabled:
        out.append(f"{key('objects.tracking.smoothing.predict_in_dS')} needs "
                   f"{key('objects.tracking.smoothing.enabled')}: the prediction comes from the Kalman filter")
    return out


def _memory_problem(cfg: Config) -> str | None:
    """The first size derived from several keys that exceeds ``limits.memory_budget_mb``, as a line naming them."""
    budget = cfg.limits.memory_budget_mb * (1 << 20)
    m, g = cfg.slam.matcher, cfg.grid
    angles = 2 * m.search_theta_deg / m.angle_step_deg + 1
    window = (2 * m.search_xy_m / m.fine_resolution_m + 1) ** 2
    theta, step = key("slam.matcher.search_theta_deg"), key("slam.matcher.angle_step_deg")
    xy, fine = key("slam.matcher.search_xy_m"), key("slam.matcher.fine_resolution_m")
    checks = [
        (f"{theta} / {step}: rotations of the correlative search", angles * _SCAN_POINTS * _ROTATION_BYTES),
        (f"{xy} / {fine} × the rotations: candidate poses", window * angles * 8),
        (f"{key('grid.max_extent_m')} / {key('grid.resolution_m')}: the grid around one scan",
         (2 * g.max_extent_m / g.resolution_m) ** 2 * _GRID_CELL_BYTES),
        (f"{key('slam.matcher.max_point_range_m')} / {fine}: the local map raster",
         (2 * m.max_point_range_m / m.fine_resolution_m) ** 2),
    ]
    for what, need in checks:
        if not math.isfinite(need) or need > budget:
            return (f"{what} need {need / (1 << 20):,.0f} MiB, more than limits.memory_budget_mb = "
                    f"{cfg.limits.memory_budget_mb:g}")
    return None
