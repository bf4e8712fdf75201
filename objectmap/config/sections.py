"""The schema: every section of a configuration and its keys, with unit, range and description.

:class:`ConfigSchema` is the tree of sections a file holds; the loaded
:class:`~objectmap.config.model.Config` adds to it the file layout and the
checks that span several keys.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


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
    fold_after_submaps: int | None = experimental(
        5, ge=1, le=1_000_000, description="A submap this many submaps older than the newest is folded into the "
        "base layer: its cell changes join one record per 64-cell tile, which follows the anchor nearest to it, so "
        "the grid's records grow with the area mapped, not with the scans (null: every submap keeps its own record "
        "and moves on its own at every re-composition).",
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
    missing_seconds_tolerated: float = experimental(
        0.6, ge=0.0, le=3600.0, description="A tracker also survives as many missed frames as this time spans at the "
        "log's frame rate (the median of its recent frame periods), when that is more than missing_frames_tolerated; "
        "0: off.",
    )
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
    mover_sure_travel_m: float = experimental(
        0.6, ge=0.0, le=100.0, description="A tracker this far from where it started, seen over more than one frame "
        "step of its moving window, needs one moving verdict, not mover_min_moving_frames, to become a mover (0: off).",
    )
    mover_missing_frames_tolerated: int | None = experimental(
        3, ge=0, le=1000, description="Missed frames a mover survives (null: as many as any other tracker).",
    )
    movers_survive_merges: bool = experimental(
        True, description="A mover whose successor is claimed by other trackers too (a merge) or is ambiguous (a "
        "split, e.g. two legs) continues on its nearest snapshot instead of ending; in a merge the other claimants "
        "that are movers miss the frame, the rest end. A merge with no mover among the claimants goes to a clear "
        "nearest predecessor (nearer than every other by δ_R), and the others miss the frame; false: every merge "
        "ends all its claimants, as in the paper.",
    )
    report_hidden_movers: bool = experimental(
        False, description="Report a mover that missed this scan at its last position even when no reading of the "
        "scan lies within its gate (hidden behind something, or out of view), as leg_tracker's publish_occluded "
        "does; false: such a mover stays tracked but is left out of the scan's tracks until a reading shows it.",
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


class ChangesConfig(_Section):
    """What changed since the session ``--from`` names: its objects against this session's (changes.json)."""

    same_place_m: float = experimental(
        0.5, gt=0.0, le=100.0, description="An object classified within this distance of where a known object stood "
        "is that object when the two models explain each other (the mean of d_D both ways at most delta_M); "
        "otherwise it has taken the known object's place.",
    )
    min_scans: int = experimental(
        3, ge=1, le=1_000_000, description="Scans that must see a known object's place empty before it is gone, or "
        "occupied before it is present though nothing was classified there.",
    )
    min_points: int = experimental(
        3, ge=1, le=10_000, description="A scan sees a known object's place occupied when this many of its surface "
        "points are hit, empty when none is and this many are seen through.",
    )


class ObjectsConfig(_Section):
    enabled: bool = Field(True, description="Run the object stages (individuation, tracking, shape, categorization).")
    individuation: IndividuationConfig = IndividuationConfig()
    tracking: TrackingConfig = TrackingConfig()
    shape: ShapeConfig = ShapeConfig()
    categorization: CategorizationConfig = CategorizationConfig()
    changes: ChangesConfig = ChangesConfig()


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



class ConfigSchema(_Section):
    """The sections of a configuration, in the order a file writes them."""

    sensor: SensorConfig = SensorConfig()
    slam: SlamConfig = SlamConfig()
    grid: GridConfig = GridConfig()
    objects: ObjectsConfig = ObjectsConfig()
    output: OutputConfig = OutputConfig()
    live: LiveConfig = LiveConfig()
    limits: LimitsConfig = LimitsConfig()
