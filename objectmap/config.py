"""Typed configuration.

Every parameter of the method is named exactly once, here, with its unit and
a pointer to the section of Modayil & Kuipers, *Towards Bootstrap Learning for
Object Discovery* that defines it; docs/parameters.md says why each default is
what it is. ``configs/default.yaml`` is generated from this schema
(``python -m objectmap.config --write-default``).

A user's file holds the paper's symbols, the sensor and a few budgets. The
rest (tuning of the SLAM front and back end, the ablation switches that
reproduce the paper's plain reading, the live driver's timings) is marked
:func:`experimental`: a file writes it under ``experimental:`` at the same
path (``experimental.grid.neighbour_rule``), while the loaded :class:`Config`
keeps it in its own section (``cfg.grid.neighbour_rule``), so a stage reads one
section. Unknown keys (with the closest valid ones), wrong types, out-of-range
values and settings that conflict are rejected with a :class:`ConfigError`
that names the file and the dotted keys.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import reprlib
import sys
import textwrap
from functools import cache
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from objectmap.errors import InputError
from objectmap.userfile import load_yaml_file, parse_yaml, refuse_bools_for_numbers


class ConfigError(InputError, ValueError):
    """A configuration file or override is invalid."""


class _Section(BaseModel):
    # No field of the method is meaningfully NaN or infinite; upper bounds
    # (le=...) are what a 2D laser robot can physically mean, so that a typo
    # fails here rather than as gigabytes of grid in the run.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


EXPERIMENTAL = "experimental"


def experimental(default: Any, **kwargs: Any) -> Any:
    """A field (or a whole section) that a file writes under ``experimental:``."""
    return Field(default, json_schema_extra={EXPERIMENTAL: True}, **kwargs)


# Limits of the stages that a configuration must respect; tests/test_config.py
# holds them equal to the stages' own.
RIM_MAX_CELLS = 2  # the occupancy grid's margin of cells (objectmap/slam/grid/cells.py _MARGIN_CELLS)
REFERENCE_MAX_CELLS = 64_000_000  # largest correlative reference raster (objectmap/slam/matching/reference.py MAX_GRID_CELLS)


# --------------------------------------------------------------------- sensor
class SensorConfig(_Section):
    """How readings are turned into valid returns."""

    min_range_m: float = Field(0.05, ge=0.0, le=10.0, description="Readings at or below this are invalid.")
    max_range_m: float | None = Field(
        None, gt=0.0, le=1000.0,
        description="Override of the log's max range (null: the log's); readings at or beyond it are no-returns.",
    )
    physical_max_range_m: float = Field(
        250.0, gt=0.0, le=10000.0,
        description="Readings beyond this are no-returns whatever the log's max range says; they are counted in "
        "run.json input_quality.",
    )
    max_beams: int = Field(
        20_000, ge=1, le=10_000_000,
        description="A scan with more beams is refused (the densest 2D lasers give 3600 per turn).",
    )
    no_return_sentinels: bool = Field(
        True,
        description="Detect a fixed 'no return' value below max range (e.g. 32.767 m, int16 max in mm) that many "
        "beams repeat exactly in the first scans, far from the sensor, and treat it as no-return "
        "(objectmap/io/sentinel.py); reported by `objectmap info` and in run.json.",
    )


# ----------------------------------------------------------------------- SLAM
class MatcherConfig(_Section):
    """Scan-to-local-map matching (front end)."""

    name: Literal["correlative", "icp"] = experimental(
        "correlative",
        description="'correlative': multi-resolution correlative search refined by point-to-line ICP; "
        "'icp': point-to-line ICP from the prior alone.",
    )
    search_xy_m: float = Field(0.3, gt=0.0, le=10.0, description="Half-width of the correlative search window.")
    search_theta_deg: float = Field(25.0, gt=0.0, le=180.0, description="Half-width of the rotation search.")
    coarse_resolution_m: float = experimental(0.1, ge=0.005, le=2.0, description="Cell size of the coarse correlative level.")
    fine_resolution_m: float = experimental(0.025, ge=0.001, le=1.0, description="Cell size of the fine correlative level.")
    angle_step_deg: float = experimental(0.5, ge=0.01, le=10.0, description="Rotation step of the correlative search.")
    icp_iterations: int = experimental(20, ge=1, le=200, description="Most point-to-line ICP iterations of one refinement.")
    icp_max_correspondence_m: float = experimental(
        0.3, gt=0.0, le=10.0, description="ICP pairs a scan point with the local map only within this distance."
    )
    point_sigma_m: float = experimental(0.03, gt=0.0, le=1.0, description="Range noise used for the match covariance.")
    min_score: float = experimental(
        0.2, ge=0.0, le=1.0, description="Below this inlier fraction a match failed, and the step takes the "
        "odometry's heading instead."
    )
    voxel_m: float = experimental(0.05, ge=0.001, le=1.0, description="Scan points are thinned to one per voxel before matching.")
    max_point_range_m: float = experimental(
        60.0, gt=0.0, le=1000.0,
        description="Returns farther than this are not matched (they cost raster area: time and memory).",
    )
    local_map_keyframes: int = experimental(12, ge=1, le=1000, description="Keyframes that make the local map matched against.")
    prior_window_sigmas: float = experimental(
        3.0, gt=0.0, le=20.0, description="The window around an odometry guess is this many σ of the step's odometry "
        "noise (slam.motion), never narrower than search_xy_m."
    )
    wide_search_xy_m: float = experimental(
        2.5, gt=0.0, le=50.0, description="When no guess matches, or the best pose lies on the edge of its window, the "
        "search is repeated from the best guess this wide (by branch and bound)."
    )
    wide_search_theta_deg: float = experimental(45.0, gt=0.0, le=180.0, description="Rotation half-width of the wide search.")
    wide_search_points: int = experimental(
        128, ge=20, le=100_000, description="The wide search scores an even subsample of this many points (the "
        "refinement uses them all)."
    )
    max_search_nodes: int = Field(
        60_000, ge=1000, le=10_000_000, description="Budget: branch-and-bound nodes one search may score; beyond it the "
        "best pose found so far stands (a bound on one scan's cost that is the same on every machine)."
    )


class KeyframeConfig(_Section):
    """When a scan becomes a keyframe (a pose-graph node and part of the map)."""

    distance_m: float = Field(0.4, gt=0.0, le=100.0, description="A scan this far from the last keyframe is a keyframe.")
    rotation_deg: float = Field(15.0, gt=0.0, le=360.0, description="A scan turned this much from the last keyframe is a keyframe.")
    interval_s: float = experimental(5.0, gt=0.0, le=3600.0, description="A scan this long after the last keyframe is a keyframe.")


class MotionPriorConfig(_Section):
    """Odometry noise, or the prior used when a log has no odometry."""

    odom_xy_sigma_m: float = Field(0.05, gt=0.0, le=10.0, description="σ of a step's x, y per metre travelled (plus a floor of 1 cm).")
    odom_theta_sigma_deg: float = Field(3.0, gt=0.0, le=180.0, description="σ of a step's heading per radian turned (plus a floor of 0.5°).")
    odom_theta_sigma_deg_per_m: float = experimental(
        3.0, ge=0.0, le=90.0, description="Heading noise per metre driven (wheel slip and a wheel-base error turn the "
        "robot while it drives straight)."
    )
    model: Literal["constant_velocity", "stationary"] = Field(
        "constant_velocity", description="Initial guess for logs without odometry."
    )


class GraphConfig(_Section):
    """The GTSAM pose graph (back end)."""

    prior_xy_sigma_m: float = Field(0.01, gt=0.0, le=10.0, description="σ (x, y) of the prior on the first keyframe.")
    prior_theta_sigma_deg: float = Field(0.1, gt=0.0, le=180.0, description="σ (θ) of the prior on the first keyframe.")
    isam2_relinearize_threshold: float = Field(0.01, gt=0.0, le=10.0, description="iSAM2's relinearization threshold.")
    final_batch: bool = Field(True, description="Run batch Levenberg–Marquardt when the log ends.")
    match_min_xy_sigma_m: float = Field(
        0.01, gt=0.0, description="Floor of a sequential match factor's σ (x, y) (a fit's curvature is optimistic)."
    )
    match_min_theta_sigma_deg: float = Field(0.25, gt=0.0, description="Floor of a sequential match factor's σ (θ).")


class LoopClosureConfig(_Section):
    """Loop closures: matches of a new keyframe against old ones, verified before they enter the graph."""

    enabled: bool = Field(True, description="Search for loop closures.")
    min_keyframe_gap: int = experimental(30, ge=1, le=1_000_000, description="Closures only to keyframes this many keyframes older.")
    search_sigma: float = experimental(3.0, gt=0.0, le=100.0, description="Search window = this many marginal σ.")
    min_search_radius_m: float = experimental(1.0, gt=0.0, le=1000.0, description="The search window is at least this wide.")
    max_search_radius_m: float = experimental(8.0, gt=0.0, le=1000.0, description="The search window is at most this wide.")
    place_radius_m: float = experimental(
        0.0, ge=0.0, le=100.0, description="A keyframe this much farther than its search window from the new one is "
        "still a candidate (0: only keyframes within the window); the match's window stays the uncertainty's own."
    )
    max_candidates: int = experimental(3, ge=1, le=1000, description="Candidates matched per keyframe at most.")
    submap_keyframes: int = experimental(10, ge=1, le=10_000, description="Keyframes either side that form a candidate's map.")
    min_score: float = experimental(0.55, ge=0.0, le=1.0, description="Inlier fraction a closure's match needs.")
    accept_degenerate: bool = experimental(
        False, description="A closure whose match pins only some directions (a corridor) constrains those: along the "
        "blind axis its pose is the graph's own estimate, its covariance there as wide as the search window."
    )
    robust_kernel: Literal["cauchy", "huber", "dcs"] = experimental("cauchy", description="Robust kernel of closure factors.")
    robust_kernel_width: float = experimental(1.0, gt=0.0, le=1000.0, description="Width of the robust kernel (in σ).")
    verification: Literal["consistency", "none"] = experimental(
        "consistency", description="Accept a closure only when a second one agrees with it ('none': accept each)."
    )
    consistency_xy_m: float = experimental(0.3, gt=0.0, le=100.0, description="Two closures agree within this (x, y).")
    consistency_theta_deg: float = experimental(3.0, gt=0.0, le=180.0, description="Two closures agree within this (θ).")
    every_n_keyframes: int = experimental(1, ge=1, le=1_000_000, description="Search for closures at every n-th keyframe.")
    on_next_scan: bool = experimental(
        True, description="Search for a keyframe's closures at the start of the scan after it, not in the keyframe's own "
        "scan (the graph sees the same updates in the same order, so no scan pays for both)."
    )
    matches_per_keyframe: int = experimental(
        3, ge=1, le=100, description="Budget: candidate matches run per keyframe; candidates beyond it wait in a queue "
        "for the next keyframes (oldest first)."
    )
    informative_sigma_m: float = experimental(
        0.02, ge=0.0, le=10.0, description="A candidate whose pose relative to the keyframe the graph already knows to "
        "within this (√λ_max of the joint marginal) and informative_sigma_deg is not matched."
    )
    informative_sigma_deg: float = experimental(0.5, ge=0.0, le=180.0, description="See informative_sigma_m.")
    max_search_nodes: int = experimental(
        20_000, ge=1000, le=10_000_000, description="Budget: branch-and-bound nodes one closure match may score; beyond "
        "it the best pose so far is refined and verified like any other."
    )
    resolution_m: float = experimental(
        0.05, gt=0.0, le=1.0, description="Fine cell of a closure's correlative search (at least the front end's)."
    )
    max_point_range_m: float = experimental(
        30.0, gt=0.0, le=250.0, description="A closure matches the keyframe's returns within this range."
    )
    search_points: int = experimental(
        96, ge=20, le=100_000, description="A closure's search scores an even subsample of this many scan points (the "
        "refinement and verification use all)."
    )


class LocalGridConfig(_Section):
    """The robot-centred local grid that labels the readings where the map is blind (objectmap/slam/local_grid.py)."""

    mode: Literal["auto", "map", "local"] = Field(
        "auto", description="Which grid labels the readings: 'map' (the paper's: transient if ever seen free in the "
        "map), 'local' (a robot-centred grid with a short memory: static if it holds occupied now, dynamic if seen "
        "free lately), or 'auto': the local grid while more than blind_fraction of the scans of the last "
        "blind_window_s were not pinned (the match failed, or was degenerate while the robot moved without "
        "odometry to fill in what the match could not see), the map again once fewer than half that were.",
    )
    size_m: float = Field(20.0, gt=1.0, le=200.0, description="Side of the local grid's square window, centred on the robot.")
    resolution_m: float = Field(0.05, ge=0.01, le=1.0, description="Cell size of the local grid.")
    shift_m: float = Field(0.5, gt=0.0, le=100.0, description="The window moves (by whole cells) once the robot is this far from its centre.")
    memory_s: float = Field(
        2.0, gt=0.0, le=3600.0, description="Time constant of the local grid's memory: every cell's evidence decays by "
        "e in this time."
    )
    blind_window_s: float = Field(5.0, gt=0.0, le=3600.0, description="mode auto: the recent stretch of scan matches judged.")
    blind_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="mode auto: the share of scans not pinned above which the map is blind."
    )


class GridConfig(_Section):
    """Occupancy grid and the paper's transient/permanent cell labels (section Individuation)."""

    resolution_m: float = Field(0.05, ge=0.005, le=10.0, description="Cell size of the occupancy grid.")
    # The grid keeps log-odds in thousandths (int16: 2 bytes a cell, exact sums,
    # the same map on every machine): these are used to 0.001, and |l| ≤ 16
    # (p within 1e-7 of 0 or 1) is all a cell holds.
    log_odds_occupied: float = experimental(0.85, ge=0.001, le=16.0, description="Log-odds a return adds to its cell.")
    log_odds_free: float = experimental(-0.4, le=-0.001, ge=-16.0, description="Log-odds a beam adds to a cell it crosses.")
    log_odds_min: float = experimental(-4.0, le=-0.001, ge=-16.0, description="Lower clamp of a cell's log-odds.")
    log_odds_max: float = experimental(4.0, ge=0.001, le=16.0, description="Upper clamp of a cell's log-odds.")
    unoccupied_probability: float = Field(
        0.2, gt=0.0, lt=0.5, description="A cell whose probability falls below this has been 'unoccupied' (paper "
        "§Individuation leaves it open); it becomes transient for good."
    )
    occupied_probability: float = experimental(0.65, gt=0.5, lt=1.0, description="map.pgm 'occupied' threshold.")
    max_range_clear_m: float = experimental(
        0.0, ge=0.0, le=1000.0, description="No-return beams clear free space up to this (0: they clear nothing).",
    )
    free_margin_m: float = experimental(
        0.1, ge=0.0, le=10.0, description="The free part of a beam stops this short of its return, so endpoint jitter does not carve walls."
    )
    grazing_margin_max_m: float = experimental(
        3.0, ge=0.0, le=10.0, description="The free part of a return's beam stops free_margin_m short of the surface "
        "it hit, not only of the return: free_margin_m / sin(incidence), the incidence taken from the chord through "
        "its neighbouring returns, at most this far (0, or at most free_margin_m: the plain margin along the beam).",
    )
    grazing_one_sided: bool = experimental(
        True, description="grazing_margin_max_m also for a return whose two neighbours do not both lie on its surface: "
        "the incidence from a triple of returns on one surface that it ends (it and the next two on one side).",
    )
    clear_flanked_no_returns: bool = experimental(
        True,
        description="A no-return beam between two valid returns clears up to min(r_L, r_R)·cos(gap) − free_margin_m, "
        "short of any straight surface through its neighbours' returns (Scan.flanked_free_points).",
    )
    neighbour_rule: bool = experimental(
        True, description="Footnote 1: a cell turns transient only if its 8 neighbours are unoccupied too."
    )
    max_extent_m: float = Field(
        100.0, gt=0.0, le=10000.0,
        description="Beams are integrated at most this far from the sensor (a farther return is dropped, its free "
        "part stops here), so the map stays within this distance of the trajectory.",
    )
    rim_rule: Literal["simultaneous", "ever_free", "permanent_only"] = experimental(
        "simultaneous",
        description="How footnote 1's 'may also require unoccupied neighbours' is read (with neighbour_rule): "
        "'simultaneous' — every neighbour below the threshold at the same moment (the plain reading); 'ever_free' — "
        "every neighbour below it now or at some earlier moment; 'permanent_only' — the rim lies only next to "
        "permanent cells: a cell qualifies unless a neighbour was observed and never unoccupied.",
    )
    rim_width_m: float | None = experimental(
        None, gt=0.0, le=1.0, description="Neighbourhood of the rim rule in metres, rounded to whole cells, at most "
        f"{RIM_MAX_CELLS} cells (null: the 8 neighbours, one cell, whatever the resolution).",
    )
    submap_keyframes: int = experimental(20, ge=1, le=100_000, description="Keyframes per submap; the grid is re-composed from them.")
    recompose_cells_per_scan: int = experimental(
        1_000_000, ge=0, le=1_000_000_000, description="Budget: after loop closures the grid is re-composed into a "
        "shadow buffer, about this many cells per scan, and swapped in when done (0: at once)."
    )
    recompose_every_keyframes: int = experimental(
        10, ge=1, le=1_000_000, description="After loop closures, re-compose the grid at most once per this many keyframes (and at the end)."
    )
    local: LocalGridConfig = experimental(LocalGridConfig())


class SlamConfig(_Section):
    matcher: MatcherConfig = MatcherConfig()
    keyframes: KeyframeConfig = KeyframeConfig()
    motion: MotionPriorConfig = MotionPriorConfig()
    graph: GraphConfig = experimental(GraphConfig())
    loop_closure: LoopClosureConfig = LoopClosureConfig()
    use_odometry: bool = Field(True, description="Use the log's odometry when it has some.")


# ------------------------------------------------------------------- objects
class IndividuationConfig(_Section):
    delta_I_m: float = Field(0.5, gt=0.0, le=100.0, description="δ_I: two dynamic endpoints are close below this (paper §Individuation).")
    claims: bool = experimental(
        True, description="Tracking feeds individuation: each confirmed mover claims the readings of its next "
        "snapshot within its gate around its predicted position, whatever the grid calls them, and those readings "
        "are kept out of the grid's occupied evidence, so a mover that stops stays one and its cells do not fill in. "
        "Readings on cells the grid holds occupied are never claimed unless they are dynamic, and a reading nearer "
        "another tracker's last snapshot than the mover's extent is left to it.",
    )
    claim_margin_m: float = experimental(
        0.3, gt=0.0, le=10.0, description="With claims: a mover's gate reaches this far beyond its last snapshot's "
        "radius around its predicted centre, once more for every scan it has missed.",
    )
    first_sight: bool = experimental(
        True, description="A cluster of readings on cells the grid does not hold occupied (never seen, or seen free "
        "without turning transient yet), none of them dynamic, is a snapshot too when no other reading lies within "
        "δ_I of it, it stands in front of what lies behind it (the beams on either side reach "
        "first_sight_flank_jump_m farther, or return nothing), it lies on a surface (neighbouring beams at nearly "
        "one range) and is no wider than first_sight_max_radius_m. Its tracker may become a mover only once it "
        "shows motion against free space (it stands on floor seen free, or the scan sees through where it stood a "
        "moving window ago), and until then is not part of the world description. Such readings next to a "
        "dynamic cluster join it.",
    )
    first_sight_max_radius_m: float = experimental(
        0.35, gt=0.0, le=10.0, description="With first_sight: the largest radius of a first-sight snapshot."
    )
    min_points: int = experimental(
        3, ge=1, le=10_000, description="The fewest readings of a claimed or a first-sight snapshot (which must also "
        "lie partly on one surface: two neighbouring beams at nearly one range): a mover seen by fewer misses the scan."
    )
    first_sight_flank_jump_m: float = experimental(
        0.3, ge=0.0, le=100.0, description="With first_sight: how much farther than the cluster the beams on either "
        "side of it must reach (or return nothing)."
    )
    pose_aware: bool = experimental(
        False,
        description="A scan whose SLAM pose is not CONSTRAINED (LocalizedScan.pose_quality: a degenerate or failed "
        "match) gives no dynamic evidence: no snapshots, and tracking holds (no miss counted, no tracker started).",
    )


class SmoothingConfig(_Section):
    enabled: bool = Field(False, description="Constant-velocity Kalman filter per tracker (filterpy).")
    measurement_sigma_m: float = Field(0.1, gt=0.0, le=100.0, description="σ of a snapshot centre as a measurement.")
    acceleration_sigma_mps2: float = Field(1.0, gt=0.0, le=1000.0, description="σ of the white-noise acceleration.")
    rts_offline: bool = Field(True, description="RTS-smooth each finished track.")
    predict_in_dS: bool = Field(False, description="Use the filter's prediction instead of the raw centre in d_S (needs enabled).")


class TrackingConfig(_Section):
    tracker: Literal["unique_clear_successor", "kalman_gated"] = experimental(
        "unique_clear_successor", description="The paper's tracker, or one gated by a Kalman prediction."
    )
    delta_T_m: float = Field(1.0, gt=0.0, le=100.0, description="δ_T: a successor must be closer than this in d_S (paper §Tracking).")
    delta_R_m: float = Field(0.01, ge=0.0, le=100.0, description="δ_R: every rival must be farther by this margin (paper §Tracking).")
    missing_frames_tolerated: int = Field(2, ge=0, le=100_000, description="Paper §Tracking: two missing frames tolerated, the third ends.")
    new_track_min_points: int = experimental(
        3, ge=1, le=1_000_000, description="Fewest readings of a 'large' unexplained snapshot that starts a tracker "
        "(paper leaves it open)."
    )
    moving_window_s: float = Field(1.0, gt=0.0, le=3600.0, description="Time window over which a tracker's displacement is judged.")
    moving_displacement_m: float = Field(0.3, gt=0.0, le=100.0, description="Displacement over the window that makes a tracker moving.")
    moving_needs_displaced_snapshot: bool = experimental(
        True,
        description="Moving also needs d_D(snapshot now, snapshot at the window start) > δ_M (objects.shape): a centre "
        "that shifts because another part of a still object became visible or dynamic is not motion.",
    )
    displaced_both_ways: bool = experimental(
        True, description="With moving_needs_displaced_snapshot, the old snapshot must be unexplained by the new one "
        "too: min(d_D(new, old), d_D(old, new)) > δ_M (false: the paper's one-way d_D).",
    )
    moving_min_straightness: float = experimental(
        0.0, ge=0.0, le=1.0, description="Moving also needs the displacement over the window to be at least this "
        "fraction of the path the position took within it (0: off, the paper's plain displacement).",
    )
    gate_sigma: float = experimental(3.0, gt=0.0, le=1000.0, description="kalman_gated: Mahalanobis gate on the prediction.")
    mover_min_travel_m: float = experimental(
        0.0, ge=0.0, le=100.0, description="A tracker becomes a mover (kind 'mover', for good) at a moving verdict only once it "
        "has been this far from where it started (0: the first moving verdict, the plain reading).",
    )
    mover_min_moving_frames: int = experimental(
        2, ge=1, le=1000, description="A tracker becomes a mover only after this many consecutive moving verdicts (1: the "
        "first, the plain reading).",
    )
    mover_missing_frames_tolerated: int | None = experimental(
        3, ge=0, le=1000, description="Missed frames a mover survives (null: missing_frames_tolerated).",
    )
    movers_survive_merges: bool = experimental(
        True, description="A mover whose successor is claimed by other trackers too (a merge) or is ambiguous (a "
        "split, e.g. two legs) continues on its nearest snapshot instead of ending; in a merge the other claimants "
        "that are movers miss the frame, the rest end. A merge with no mover among the claimants goes to a clear "
        "nearest predecessor (nearer than every other by δ_R), and the others miss the frame; false: every merge "
        "ends all its claimants, as in the paper.",
    )
    mover_filter: bool = experimental(
        True, description="Bootstrap-learned mover filter: learn online, without labels, what the snapshots of "
        "confidently moving trackers look like (log radius, log number of returns, speed) and confirm a tracker as "
        "a mover only when its recent snapshots and its speed fit that model (within mover_filter_sigma, speed on "
        "either side), at its first moving verdict (mover_min_moving_frames applies until the model has learned); "
        "a mover whose shape stops fitting is no longer one. Until enough is learned, every moving tracker "
        "qualifies (false: every moving verdict confirms, the paper's reading).",
    )
    mover_filter_confident_travel_m: float = experimental(
        1.5, gt=0.0, le=100.0, description="mover_filter: a moving tracker this far from its start teaches the filter."
    )
    mover_filter_min_samples: int = experimental(30, ge=2, le=1_000_000, description="mover_filter: snapshots learned before it filters.")
    mover_filter_min_trackers: int = experimental(
        3, ge=1, le=1000, description="mover_filter: distinct trackers it has learned from before it filters.",
    )
    mover_filter_sigma: float = experimental(3.0, gt=0.0, le=100.0, description="mover_filter: accepted distance from the learned mean, in standard deviations per feature.")
    smoothing: SmoothingConfig = experimental(SmoothingConfig())


class ShapeConfig(_Section):
    delta_M: float = Field(0.5, ge=0.0, le=1.0, description="δ_M: d_D above this means the object moved (paper §Image Description).")
    delta_N: float = Field(0.1, ge=0.0, le=1.0, description="δ_N: d_D at least this from every model snapshot is distinctive (paper §Image Description).")
    epsilon_m: float = Field(0.1, gt=0.0, le=10.0, description="ε of d_D: distance at which a point counts as fully unexplained (paper leaves it open).")
    pose_buckets: int = Field(6, ge=1, le=360, description="Paper footnote 3: six 60° bearing buckets make a model complete.")
    align_with_slam: bool = experimental(True, description="Re-project snapshots with optimized poses and refine them by ICP in a small GTSAM graph.")
    max_model_snapshots: int = experimental(60, ge=1, le=100_000, description="Most distinctive snapshots a shape model keeps.")
    align_after_snapshots: int = experimental(
        4, ge=1, le=10_000, description="With align_with_slam: a model is re-aligned once this many snapshots were added since "
        "its last alignment (it is also aligned whenever it fills a new bearing bucket, before categorization, and "
        "whenever a complete model grows)."
    )
    max_alignments_per_scan: int = experimental(
        1, ge=0, le=10_000, description="Budget, with align_with_slam: at most this many models are aligned in one scan "
        "(0: no limit); a model due beyond it waits for a later scan, the longest-waiting first."
    )
    entropy_bins_m: float = experimental(0.05, ge=0.001, le=10.0, description="Bin width of the x-projection histogram for the standard shape image.")


class CategorizationConfig(_Section):
    delta_C: float = Field(0.33, ge=0.0, le=1.0, description="δ_C: category distance threshold (paper §Categorization).")
    incomplete_min_buckets: int = experimental(
        3, ge=1, le=360, description="An incomplete model is compared with known categories once it fills this many bearing buckets (never founds one)."
    )


class ObjectsConfig(_Section):
    enabled: bool = Field(True, description="Run the object stages (individuation, tracking, shape, categorization).")
    individuation: IndividuationConfig = IndividuationConfig()
    tracking: TrackingConfig = TrackingConfig()
    shape: ShapeConfig = ShapeConfig()
    categorization: CategorizationConfig = CategorizationConfig()


# -------------------------------------------------------------------- output
class OutputConfig(_Section):
    map: bool = Field(True, description="Write map.pgm and map.yaml.")
    graph: bool = Field(True, description="Write the pose graph (graph.g2o).")
    tracks: bool = Field(True, description="Write tracks.jsonl and the scene.")
    reading_labels: bool = Field(True, description="Write labels.npz: every beam's label (-1 no reading, 0 static, 1 dynamic, 2 unlabelled), for `objectmap eval`.")
    state: bool = Field(True, description="Write state.npz and state.json: what `objectmap run --from` continues or localizes in (docs/state-format.md).")
    progress: bool = Field(True, description="Show a progress bar.")


# ---------------------------------------------------------------------- live
class LiveConfig(_Section):
    """``objectmap live``: a serial laser through the same pipeline as ``run``
    (objectmap/live/session.py). Recording never waits for processing."""

    queue_scans: int = experimental(
        256, ge=1, le=1_000_000, description="Scans the reader thread may queue for the pipeline; when full, the oldest queued "
        "scan is not processed (it is already recorded)."
    )
    skip_stale: bool = experimental(True, description="Skip processing (never recording) of scans older than max_lag_s.")
    max_lag_s: float = Field(
        1.0, gt=0.0, le=3600.0, description="A scan whose turn comes this long after it was received is stale."
    )
    snapshot_period_s: float = Field(
        5.0, gt=0.0, le=3600.0, description="Map, trajectory, tracks and scene are rewritten (atomically) this often."
    )
    snapshot_in_child: bool = experimental(
        True, description="Write each snapshot from a forked child process (Linux), a consistent copy of the pipeline "
        "at that scan, so processing does not wait for it; false, or on other systems (where numpy after fork is "
        "not safe), writes it between two scans."
    )
    fsync_period_s: float = experimental(
        0.5, gt=0.0, le=1.0, description="recording.clf is flushed and fsync'd at least this often (≤ 1 s)."
    )
    read_timeout_s: float = experimental(0.1, gt=0.0, le=1.0, description="Longest one driver read blocks.")
    stall_s: float = experimental(1.0, gt=0.0, le=3600.0, description="No byte for this long while streaming counts as a stall.")
    reconnect_max_s: float = experimental(2.0, gt=0.0, le=3600.0, description="Longest wait between attempts to reopen a vanished port.")
    stamps: Literal["host", "sensor"] = Field(
        "host", description="Scan stamps: host receive time, or the sensor clock plus the estimated offset "
        "(sensors with a clock, e.g. Hokuyo)."
    )


class LimitsConfig(_Section):
    """What one run may ask of the machine, checked before anything is allocated."""

    memory_budget_mb: float = Field(
        8192.0, gt=0.0, description="Largest array a configuration may imply (search window, grid): beyond it the "
        "configuration is refused, naming the keys, instead of exhausting memory during the run."
    )


# Bytes per grid cell: log-odds (8), flags (1), scratch and slot indices (4 + 4).
_GRID_CELL_BYTES = 3  # int16 log-odds + uint8 flags (objectmap/slam/grid/cells.py)
# Bytes per (angle, point) of the correlative search's rotated scan: x and y as float64.
_ROTATION_BYTES = 16
# Points a scan may bring to the matcher after voxel thinning (a 1081-beam laser, generously).
_SCAN_POINTS = 4096


class Config(_Section):
    sensor: SensorConfig = SensorConfig()
    slam: SlamConfig = SlamConfig()
    grid: GridConfig = GridConfig()
    objects: ObjectsConfig = ObjectsConfig()
    output: OutputConfig = OutputConfig()
    live: LiveConfig = LiveConfig()
    limits: LimitsConfig = LimitsConfig()

    @model_validator(mode="before")
    @classmethod
    def _from_file_layout(cls, data: Any, info: ValidationInfo) -> Any:
        """A file's ``experimental:`` section, merged into the sections its keys belong to."""
        migrate = bool((info.context or {}).get("migrate"))
        return from_layout(data, migrate) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        """Settings that each validate but together would fail a stage at run time."""
        problems = _conflicts(self)
        if problems:
            raise ValueError("\n".join(problems))
        return self

    @model_validator(mode="after")
    def _fits_memory(self) -> Config:
        """Sizes derived from several keys, against ``limits.memory_budget_mb``."""
        budget = self.limits.memory_budget_mb * (1 << 20)
        m, g = self.slam.matcher, self.grid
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
                raise ValueError(f"{what} need {need / (1 << 20):,.0f} MiB, more than limits.memory_budget_mb = "
                                 f"{self.limits.memory_budget_mb:g}")
        return self

    def to_dict(self) -> dict[str, Any]:
        """The configuration in the file layout: the user's sections, then ``experimental``."""
        tree = self.model_dump(mode="json")
        moved: dict = {}
        for path in experimental_roots():
            *parents, leaf = path.split(".")
            node = tree
            for part in parents:
                node = node[part]
            _set_path(moved, path, node.pop(leaf))
        return {**_pruned(tree), EXPERIMENTAL: moved}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, allow_unicode=True)

    def digest(self) -> str:
        """A stable hash of the effective configuration (independent of where a file writes a key)."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# -------------------------------------------------------------- key layout
def _section_of(field) -> type[_Section] | None:
    kind = field.annotation
    return kind if isinstance(kind, type) and issubclass(kind, _Section) else None


def _is_experimental(field) -> bool:
    extra = field.json_schema_extra
    return isinstance(extra, dict) and extra.get(EXPERIMENTAL) is True


def _walk(model: type[_Section], prefix: str = "", inside: bool = False):
    """(dotted path, field, experimental) for every field, sections before their keys, in schema order."""
    for name, field in model.model_fields.items():
        path, exp = f"{prefix}{name}", inside or _is_experimental(field)
        yield path, field, exp
        section = _section_of(field)
        if section is not None:
            yield from _walk(section, path + ".", exp)


@cache
def experimental_roots() -> tuple[str, ...]:
    """Paths of the fields and sections marked experimental (not the keys inside such a section)."""
    return tuple(path for path, field, _ in _walk(Config) if _is_experimental(field))


@cache
def user_keys() -> tuple[str, ...]:
    """Every key as a file writes it, in schema order: the user's, then the experimental ones."""
    leaves = [(path, exp) for path, field, exp in _walk(Config) if _section_of(field) is None]
    return tuple(p for p, exp in leaves if not exp) + tuple(f"{EXPERIMENTAL}.{p}" for p, exp in leaves if exp)


@cache
def key(path: str) -> str:
    """The key as a file writes it, for a dotted path of the loaded :class:`Config` (in messages)."""
    parts = path.split(".")
    roots = set(experimental_roots())
    if any(".".join(parts[:n]) in roots for n in range(1, len(parts) + 1)):
        return f"{EXPERIMENTAL}.{path}"
    return path


def closest_keys(written: str, n: int = 3) -> list[str]:
    """The valid keys nearest to ``written`` (a dotted key as a file writes it): by the whole path, then by its last part."""
    keys = user_keys()
    near = difflib.get_close_matches(written, keys, n=n, cutoff=0.75)
    names = difflib.get_close_matches(written.rpartition(".")[2], {k.rpartition(".")[2] for k in keys}, n=n, cutoff=0.75)
    near += [k for k in keys if k.rpartition(".")[2] in names and k not in near]
    near.sort(key=lambda k: -difflib.SequenceMatcher(None, written, k).ratio())
    return near[:n]


def _unknown(written: str) -> str:
    near = closest_keys(written)
    return f"{written}: unknown key" + (f"; did you mean {', '.join(near)}?" if near else "")


def _set_path(tree: dict, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    node = tree
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def _pruned(tree: dict) -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            v = _pruned(v)
            if not v:
                continue
        out[k] = v
    return out


def _as_tree(value: Any) -> Any:
    return value.model_dump() if isinstance(value, BaseModel) else value


def from_layout(data: dict, migrate: bool = False) -> dict:
    """The file layout (the user's sections plus ``experimental``) as the nested sections of :class:`Config`.

    An experimental key written in the user's sections is refused with where it
    moved, unless ``migrate`` (a run folder's ``config.yaml`` written before the
    ``experimental`` section existed): then it is moved there."""
    data = dict(data)
    extra = data.pop(EXPERIMENTAL, None)
    problems: list[str] = []
    found: list[tuple[str, Any]] = []

    def user_side(node: dict, model: type[_Section], prefix: str) -> dict:
        node = dict(node)
        for name in list(node):
            field = model.model_fields.get(name) if isinstance(name, str) else None
            if field is None:
                continue  # unknown: the schema reports it, with the closest keys
            path = prefix + name
            if _is_experimental(field):
                if migrate:
                    found.append((path, node.pop(name)))
                else:
                    problems.append(f"{path}: moved to {EXPERIMENTAL}.{path}")
            elif _section_of(field) is not None and isinstance(node[name], dict):
                node[name] = user_side(node[name], _section_of(field), path + ".")
        return node

    def experimental_side(node: Any, model: type[_Section], prefix: str) -> None:
        if not isinstance(node, dict):
            problems.append(f"{EXPERIMENTAL}.{prefix.rstrip('.')}: expected a mapping of keys, got {type(node).__name__}"
                            if prefix else f"{EXPERIMENTAL}: expected a mapping of sections, got {type(node).__name__}")
            return
        for name, value in node.items():
            path = f"{prefix}{name}"
            field = model.model_fields.get(name) if isinstance(name, str) else None
            if field is None:
                problems.append(_unknown(f"{EXPERIMENTAL}.{path}"))
            elif _is_experimental(field):
                found.append((path, value))
            elif _section_of(field) is not None:
                experimental_side(value, _section_of(field), path + ".")
            else:
                problems.append(f"{EXPERIMENTAL}.{path}: not an experimental key; write it as {path}")

    data = user_side(data, Config, "")
    if extra is not None:
        experimental_side(extra, Config, "")
    if problems:
        raise ValueError("\n".join(problems))
    for path, value in found:
        *parents, leaf = path.split(".")
        node = data
        for part in parents:  # a section written as a value is the schema's to report; its experimental keys wait
            child = _as_tree(node.get(part, {}))
            if not isinstance(child, dict):
                break
            node[part] = child = dict(child)
            node = child
        else:
            old = _as_tree(node.get(leaf))
            node[leaf] = {**old, **value} if isinstance(old, dict) and isinstance(value, dict) else value
    return data


# --------------------------------------------------------- cross-field checks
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
# ------------------------------------------------------------------- loading
def _describe(err: dict) -> str:
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "literal_error":
        return f"expected one of {ctx.get('expected', '')}"
    for bound, word in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
        if bound in ctx:
            return f"{err.get('msg', '')} (allowed: {word} {ctx[bound]})"
    return err.get("msg", kind)


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxstring, _SHOW.maxother = 2, 4, 60, 60

_MAX_REPORTED = 20


def _short(item: str, limit: int = 80) -> str:
    return item if len(item) <= limit else item[: limit - 3] + "..."


def _format_errors(source: str, exc: ValidationError, overrides: list[tuple[str, str]] = ()) -> str:
    """One line per problem; a value is shown cut short (never expanded: an
    alias bomb's repr alone is gigabytes), and a problem with a key that a
    ``--set`` gave names that ``--set``."""
    lines = []
    errors = exc.errors()
    ours = exc.title == Config.__name__  # other schemas (a sweep spec) have their own keys
    for err in errors[:_MAX_REPORTED]:
        loc = [str(p) for p in err.get("loc", ())]
        got = err.get("input")
        shown = "" if isinstance(got, dict) else f", got {_SHOW.repr(got)}"
        if not loc:  # the layout or a check across keys: one problem a line, each naming its --set
            for msg in str(err.get("msg", "")).removeprefix("Value error, ").splitlines():
                named = [f"--set {_short(item)}" for item, dotted in overrides if _names(msg, dotted)
                         or _within(msg.partition(":")[0], dotted)]
                lines.append(f"{', '.join(named) or source}: {msg}")
            continue
        written = key(".".join(loc)) if ours else ".".join(loc)
        where = source
        for item, dotted in overrides:
            parts, mine = dotted.split("."), written.split(".")
            if parts[: len(mine)] == mine or mine[: len(parts)] == parts:
                where = f"--set {_short(item)}"
        if err.get("type") == "extra_forbidden" and ours:
            lines.append(f"{where}: {_unknown(written)}")
        else:
            lines.append(f"{where}: {written}: {_describe(err)}{shown}")
    if len(errors) > _MAX_REPORTED:
        lines.append(f"{source}: ... and {len(errors) - _MAX_REPORTED} more problems")
    return "\n".join(lines)


def _names(msg: str, dotted: str) -> bool:
    """Whether a message names the key ``dotted`` (not merely one that starts with it)."""
    at = msg.find(dotted)
    while at >= 0:
        end = at + len(dotted)
        if (at == 0 or not (msg[at - 1].isalnum() or msg[at - 1] in "._")) and (
                end == len(msg) or not (msg[end].isalnum() or msg[end] == "_")):
            return True
        at = msg.find(dotted, at + 1)
    return False


def _within(head: str, dotted: str) -> bool:
    """Whether a layout problem about key (or section) ``head`` concerns the key ``dotted``."""
    mine, theirs = head.split("."), dotted.split(".")
    return " " not in head and (theirs[: len(mine)] == mine or mine[: len(theirs)] == theirs)


def _parse_value(text: str, source: str) -> Any:
    """An override value is read as YAML so numbers, booleans and null work;
    text that is not YAML stays a string (the schema then says what it wanted)."""
    try:
        list(yaml.parse(text, Loader=yaml.SafeLoader))  # syntax only: the parser does not recurse
    except yaml.YAMLError:
        return text
    return parse_yaml(text, source, ConfigError)


def _set_dotted(tree: dict, dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {dotted}: '{part}' is a value, not a section")
        node = child
    node[parts[-1]] = value


def _override_keys(overrides) -> list[tuple[str, str]]:
    """(the --set as given, its dotted key) for each override, checked for shape."""
    out = []
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key = item.partition("=")[0].strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key; expected section.key=value")
        if any(not part.strip() for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: key {key!r} has an empty part; expected section.key=value")
        out.append((item, key))
    return out


def parse_overrides(overrides: list[str] | tuple[str, ...]) -> dict:
    tree: dict = {}
    for item, key in _override_keys(overrides):
        where = f"--set {_short(item)}"
        _set_dotted(tree, key, _parse_value(item.partition("=")[2], where), where)
    return tree


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    data = load_yaml_file(path, ConfigError, "configuration")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level, got {type(data).__name__}")
    return data


def validate(tree: dict, source: str = "config", overrides: list[tuple[str, str]] = (), *,
             migrate: bool = False) -> Config:
    """A tree in the file layout as a :class:`Config`; ``migrate``: see :func:`from_layout`."""
    # The experimental section has the sections' own layout: it is checked against the same model.
    refuse_bools_for_numbers({k: v for k, v in tree.items() if k != EXPERIMENTAL}, Config, source, ConfigError)
    if isinstance(tree.get(EXPERIMENTAL), dict):
        refuse_bools_for_numbers(tree[EXPERIMENTAL], Config, f"{source}: {EXPERIMENTAL}", ConfigError)
    try:
        return Config.model_validate(tree, context={"migrate": migrate})
    except ValidationError as exc:
        raise ConfigError(_format_errors(source, exc, overrides)) from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (), *,
                migrate: bool = False) -> Config:
    """Load a YAML config (or the defaults) and apply ``section.key=value`` overrides.

    ``migrate``: an experimental key written where it was before the
    ``experimental`` section existed is moved there, not refused (for reading
    the ``config.yaml`` of an old run folder)."""
    return ConfigLoader(path, migrate=migrate)(overrides)


class ConfigLoader:
    """:func:`load_config` of one file under many lists of overrides: the file
    is read and checked once and each distinct override's value parsed once
    (a sweep validates up to 10^6 configurations, and parsing the values as
    YAML was most of the time)."""

    def __init__(self, path: str | Path | None = None, *, migrate: bool = False) -> None:
        self._tree = read_yaml(path) if path is not None else {}
        self._source = str(path) if path is not None else "defaults"
        self._migrate = migrate
        self._values: dict[str, Any] = {}  # override text -> its parsed value
        # report file errors against the file, before overrides mix in
        self._plain = validate(self._tree, self._source, migrate=migrate)

    def __call__(self, overrides: list[str] | tuple[str, ...] = ()) -> Config:
        if not overrides:
            return self._plain
        keys = _override_keys(overrides)
        tree: dict = {}
        for item, dotted in keys:  # as parse_overrides, each value parsed once
            where = f"--set {_short(item)}"
            if item not in self._values:
                self._values[item] = _parse_value(item.partition("=")[2], where)
            _set_dotted(tree, dotted, copy.deepcopy(self._values[item]), where)
        return validate(_merge(self._tree, tree), f"{self._source} + --set", keys, migrate=self._migrate)


# ------------------------------------------------------- generated files
_UNITS = (("_deg_per_m", "°/m"), ("_mps2", "m/s²"), ("_deg", "°"), ("_mb", "MiB"), ("_m", "m"), ("_s", "s"))


def unit(path: str) -> str:
    """The unit of a key, from its name's suffix ('' for counts, ratios, switches and names)."""
    return next((u for suffix, u in _UNITS if path.endswith(suffix)), "")


def _scalar(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True, allow_unicode=True).removesuffix("\n...\n").strip()


@cache
def _described() -> dict[str, tuple[str, Any]]:
    """Every key or section as a file writes it -> (description, type)."""
    out = {}
    for path, field, _ in _walk(Config):
        section = _section_of(field)
        text = field.description or (section.__doc__ or "" if section is not None else "")
        out[key(path)] = (" ".join(text.split()), field.annotation)
    return out


def default_yaml() -> str:
    """``configs/default.yaml``: every key with its default and what it does."""
    lines = [
        "# objectmap default configuration: every key, with its default.",
        "# GENERATED from objectmap/config.py by `python -m objectmap.config --write-default`; do not edit.",
        "# A config file needs only the keys it changes. docs/parameters.md says what each key does, its",
        "# unit, and why its default is what it is. Paper: Modayil & Kuipers, \"Towards Bootstrap Learning",
        "# for Object Discovery\"; its symbols (δ_I, δ_T, …) are named in the keys and their comments.",
        "# The experimental section holds the tuning and the ablation switches: change them to reproduce",
        "# an experiment, not to use the method.",
    ]
    described = _described()

    def emit(tree: dict, prefix: str, depth: int) -> None:
        pad = "  " * depth
        for name, value in tree.items():
            path = f"{prefix}{name}"
            text = described.get(path, ("",))[0]
            if path == EXPERIMENTAL:
                text = "Tuning and ablation switches, at the paths of the sections they belong to."
            if depth == 0:
                lines.append("")
            if text:
                u = unit(path) if not isinstance(value, dict) else ""
                text = f"{text} [{u}]" if u else text
                lines.extend(textwrap.wrap(text, 100 - len(pad) - 2, initial_indent=f"{pad}# ",
                                           subsequent_indent=f"{pad}# ", break_on_hyphens=False))
            if isinstance(value, dict):
                lines.append(f"{pad}{name}:")
                emit(value, f"{path}.", depth + 1)
            else:
                lines.append(f"{pad}{name}: {_scalar(value)}")

    emit(Config().to_dict(), "", 0)
    return "\n".join(lines) + "\n"


PARAMETERS_BEGIN = "<!-- BEGIN generated by `python -m objectmap.config --write-docs` -->"
PARAMETERS_END = "<!-- END generated -->"


def parameters_table() -> str:
    """The reference part of docs/parameters.md: one table per section, every key."""
    out = [PARAMETERS_BEGIN]
    defaults = Config().to_dict()
    described = _described()
    rows: dict[str, list[str]] = {}
    for written in user_keys():
        node: Any = defaults
        for part in written.split("."):
            node = node[part]
        section = written.rpartition(".")[0]
        text = described[written][0].replace("|", "\\|")
        rows.setdefault(section, []).append(
            f"| `{written.rpartition('.')[2]}` | {unit(written)} | `{_scalar(node)}` | {text} |")
    for section, body in rows.items():
        doc = described.get(section, ("",))[0]
        out += ["", f"### `{section}`", *([doc] if doc else []), "",
                "| key | unit | default | what it does |", "| --- | --- | --- | --- |", *body]
    out += ["", PARAMETERS_END]
    return "\n".join(out)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    import argparse

    root = Path(__file__).resolve().parents[1]
    parser = argparse.ArgumentParser(prog="python -m objectmap.config",
                                     description="write the files generated from the configuration schema")
    parser.add_argument("--write-default", nargs="?", const=root / "configs" / "default.yaml", type=Path,
                        metavar="PATH", help="write the default configuration (default: configs/default.yaml)")
    parser.add_argument("--write-docs", nargs="?", const=root / "docs" / "parameters.md", type=Path, metavar="PATH",
                        help="replace the generated reference in docs/parameters.md")
    args = parser.parse_args(argv)
    if args.write_default is None and args.write_docs is None:
        parser.error("nothing to do: give --write-default and/or --write-docs")
    if args.write_default is not None:
        _write(args.write_default, default_yaml())
    if args.write_docs is not None:
        text = args.write_docs.read_text(encoding="utf-8")
        begin, end = text.find(PARAMETERS_BEGIN), text.find(PARAMETERS_END)
        if begin < 0 or end < begin:
            print(f"{args.write_docs}: no generated block ({PARAMETERS_BEGIN} ... {PARAMETERS_END})", file=sys.stderr)
            return 2
        _write(args.write_docs, text[:begin] + parameters_table() + text[end + len(PARAMETERS_END):])
    return 0


if __name__ == "__main__":
    sys.exit(main())
