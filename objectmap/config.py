"""Typed configuration.

Every parameter of the method is named exactly once, here, with its unit and
a pointer to the section of Modayil & Kuipers, *Towards Bootstrap Learning for
Object Discovery* that defines it. ``configs/default.yaml`` mirrors these
defaults. Unknown keys, wrong types and out-of-range values are rejected with
a :class:`ConfigError` that names the file and the dotted key.
"""

from __future__ import annotations

import hashlib
import json
import math
import reprlib
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from objectmap.errors import InputError
from objectmap.userfile import load_yaml_file, parse_yaml, refuse_bools_for_numbers


class ConfigError(InputError, ValueError):
    """A configuration file or override is invalid."""


class _Section(BaseModel):
    # No field of the method is meaningfully NaN or infinite; upper bounds
    # (le=...) are what a 2D laser robot can physically mean, so that a typo
    # fails here rather than as gigabytes of grid in the run.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


# --------------------------------------------------------------------- sensor
class SensorConfig(_Section):
    """How readings are turned into valid returns."""

    min_range_m: float = Field(0.05, ge=0.0, le=10.0, description="Readings at or below this are invalid.")
    max_range_m: float | None = Field(
        None, gt=0.0, le=1000.0, description="Override of the log's max range; readings at or beyond it are no-return."
    )
    physical_max_range_m: float = Field(
        250.0, gt=0.0, le=10000.0,
        description="Readings beyond this are no-returns whatever the log's max range says (no 2D laser returns "
        "from farther), counted in run.json input_quality: one bogus reading at 1e8 m must not demand a map of "
        "gigabytes.",
    )
    max_beams: int = Field(
        20_000, ge=1, le=10_000_000,
        description="A scan with more beams is refused (the densest 2D lasers give 3600 per turn): a corrupt "
        "message of a million beams would otherwise take gigabytes and minutes per scan.",
    )
    no_return_sentinels: bool = Field(
        True,
        description="Detect a fixed 'no return' value below max range (e.g. 32.767 m, int16 max in mm) that many "
        "beams repeat exactly in the first scans, far from the sensor, and treat it as no-return "
        "(objectmap/io/sentinel.py); reported by `objectmap info` and in run.json. Of the shipped logs it fires "
        "on acapulco only (51.15 m, the log's largest reading, 2.5 % of them), where ATE RMSE against the "
        "corrected poses went 0.162 → 0.218 m (one run each).",
    )


# ----------------------------------------------------------------------- SLAM
class MatcherConfig(_Section):
    """Scan-to-local-map matching (front end)."""

    name: Literal["correlative", "icp"] = Field(
        "correlative",
        description="'correlative': multi-resolution correlative search refined by point-to-line ICP; "
        "'icp': point-to-line ICP from the prior alone.",
    )
    search_xy_m: float = Field(0.3, gt=0.0, le=10.0, description="Half-width of the correlative search window.")
    search_theta_deg: float = Field(25.0, gt=0.0, le=180.0, description="Half-width of the rotation search.")
    coarse_resolution_m: float = Field(0.1, ge=0.005, le=2.0, description="Cell size of the coarse correlative level.")
    fine_resolution_m: float = Field(0.025, ge=0.001, le=1.0, description="Cell size of the fine correlative level.")
    angle_step_deg: float = Field(0.5, ge=0.01, le=10.0, description="Rotation step of the correlative search.")
    icp_iterations: int = Field(20, ge=1, le=200)
    icp_max_correspondence_m: float = Field(0.3, gt=0.0, le=10.0)
    point_sigma_m: float = Field(0.03, gt=0.0, le=1.0, description="Range noise used for the match covariance.")
    min_score: float = Field(
        0.2, ge=0.0, le=1.0, description="Below this inlier fraction a match failed. A scan 1 m and 30° from the last "
        "sees much the local map never saw, and its right pose puts only 25–35 % of it on walls; a failed match "
        "takes the odometry's heading instead (strong drift, seed 1, 500 scans, 0.35 -> 0.2: acapulco 5.8 -> 0.27 m "
        "ATE, infinite corridor 0.72 -> 0.32, freiburg-campus 2.4 -> 1.0; the other six within ±0.03). Wrong poses "
        "are kept out by the information test and the window's edge, not by this."
    )
    voxel_m: float = Field(0.05, ge=0.001, le=1.0, description="Scan points are thinned to one per voxel before matching.")
    max_point_range_m: float = Field(
        60.0,
        gt=0.0,
        le=1000.0,
        description="Returns farther than this are not matched: they cost raster area (time, memory). Long corridors "
        "need them: ACES with 30 m gave 1.28 m ATE, with 60 m 0.098 m.",
    )
    local_map_keyframes: int = Field(12, ge=1, le=1000, description="Keyframes that make the local map matched against.")
    prior_window_sigmas: float = Field(
        3.0, gt=0.0, le=20.0, description="The window around an odometry guess is this many σ of the step's odometry "
        "noise (slam.motion), never narrower than search_xy_m: sparse logs move metres between scans."
    )
    wide_search_xy_m: float = Field(
        2.5, gt=0.0, le=50.0, description="When no guess matches, or the best pose lies on the edge of its window, the "
        "search is repeated from the best guess this wide (branch and bound keeps it affordable)."
    )
    wide_search_theta_deg: float = Field(45.0, gt=0.0, le=180.0, description="Rotation half-width of the wide search.")
    wide_search_points: int = Field(
        128, ge=20, le=100_000, description="The wide search scores an even subsample of this many points (the refinement uses "
        "them all): its cost is nodes × points table lookups."
    )
    max_search_nodes: int = Field(
        60_000, ge=1000, le=10_000_000, description="Branch-and-bound nodes one search may score; beyond it the best pose found so "
        "far stands (a deterministic bound on one scan's cost, whatever the machine)."
    )


class KeyframeConfig(_Section):
    distance_m: float = Field(0.4, gt=0.0, le=100.0)
    rotation_deg: float = Field(15.0, gt=0.0, le=360.0)
    interval_s: float = Field(5.0, gt=0.0, le=3600.0)


class MotionPriorConfig(_Section):
    """Odometry noise, or the prior used when a log has no odometry."""

    odom_xy_sigma_m: float = Field(0.05, gt=0.0, le=10.0, description="Per metre travelled plus a floor of 1 cm.")
    odom_theta_sigma_deg: float = Field(3.0, gt=0.0, le=180.0, description="Per radian turned plus a floor of 0.5°.")
    odom_theta_sigma_deg_per_m: float = Field(
        3.0, ge=0.0, le=90.0, description="Heading noise per metre driven: wheel slip and a wheel-base error turn the robot "
        "while it drives straight, and on sparse logs a step is metres long (edmonton under 3°/m drift, 300 scans: 0 -> 7.8 m ATE, 1 -> 2.9 m, 3 -> 1.7 m)."
    )
    model: Literal["constant_velocity", "stationary"] = Field(
        "constant_velocity", description="Initial guess for logs without odometry."
    )


class GraphConfig(_Section):
    """The GTSAM pose graph (back end)."""

    prior_xy_sigma_m: float = Field(0.01, gt=0.0, le=10.0)
    prior_theta_sigma_deg: float = Field(0.1, gt=0.0, le=180.0)
    isam2_relinearize_threshold: float = Field(0.01, gt=0.0, le=10.0)
    final_batch: bool = Field(True, description="Run batch Levenberg–Marquardt when the log ends.")
    match_min_xy_sigma_m: float = Field(
        0.01, gt=0.0, description="Floor of a sequential match factor's σ (x, y): a fit's curvature is optimistic."
    )
    match_min_theta_sigma_deg: float = Field(0.25, gt=0.0, description="Floor of a sequential match factor's σ (θ).")


class LoopClosureConfig(_Section):
    enabled: bool = True
    min_keyframe_gap: int = Field(30, ge=1, le=1_000_000, description="Closures only to keyframes this many keyframes older.")
    search_sigma: float = Field(3.0, gt=0.0, le=100.0, description="Search window = this many marginal σ.")
    min_search_radius_m: float = Field(1.0, gt=0.0, le=1000.0)
    max_search_radius_m: float = Field(8.0, gt=0.0, le=1000.0)
    place_radius_m: float = Field(
        0.0, ge=0.0, le=100.0, description="A keyframe this much farther than its search window from the new one is "
        "still a candidate: two poses a metre or two apart see the same place (a hall walked back along its other "
        "side), however well the graph knows where they are. The match's window stays the uncertainty's own. 0 by "
        "default: at 1 m on acapulco (seed 1) it found six more correct closures, but the tighter windows after them "
        "missed the log's best loop (ATE 0.22 → 0.68 m)."
    )
    max_candidates: int = Field(3, ge=1, le=1000, description="Candidates matched per keyframe at most.")
    submap_keyframes: int = Field(10, ge=1, le=10_000, description="Keyframes either side that form a candidate's map.")
    min_score: float = Field(0.55, ge=0.0, le=1.0)
    accept_degenerate: bool = Field(
        False, description="A closure whose match pins only some directions (a corridor, a hall seen along one wall) "
        "constrains those: its pose along the blind axis is the graph's own estimate, its covariance there as wide "
        "as the search window. Off by default: on acapulco and edmonton under strong drift (seeds 1–5) it added a "
        "closure or two per log and moved ATE by less than the spread over seeds (bench/corrected_logs.py)."
    )
    robust_kernel: Literal["cauchy", "huber", "dcs"] = "cauchy"
    robust_kernel_width: float = Field(1.0, gt=0.0, le=1000.0)
    verification: Literal["consistency", "none"] = Field(
        "consistency", description="Accept a closure only when a second one agrees with it."
    )
    consistency_xy_m: float = Field(0.3, gt=0.0, le=100.0)
    consistency_theta_deg: float = Field(3.0, gt=0.0, le=180.0)
    every_n_keyframes: int = Field(1, ge=1, le=1_000_000, description="Search for closures at every n-th keyframe.")
    on_next_scan: bool = Field(
        True, description="Search for a keyframe's closures at the start of the scan after it, not in the keyframe's own "
        "scan, which already adds the keyframe to the graph and builds the matcher's new local map: the graph sees the "
        "same updates in the same order, so the trajectory is the same, but no scan pays for both (a 40 Hz, 1081-beam "
        "laser: 7-10 ms of loop closing on top of 7 ms of matching and 5-8 ms of grid)."
    )
    matches_per_keyframe: int = Field(
        3, ge=1, le=100, description="Budget: candidate matches run per keyframe. Candidates beyond it wait in a queue for "
        "the next keyframes (oldest first), so no scan pays for a burst; with max_search_nodes per match this bounds "
        "a scan's loop-closing cost by a count, the same on every machine."
    )
    informative_sigma_m: float = Field(
        0.02, ge=0.0, le=10.0, description="A candidate whose pose relative to the keyframe the graph already knows to within "
        "this (√λ_max of the joint marginal) and informative_sigma_deg is not matched: a closure, itself no better "
        "than 2 cm and 0.5°, would add nothing (repeated laps), and matching it would only cost time. MIT CSAIL: 0.05 m "
        "and 1° gave 0.0274 m relation error with 73 closures, 0.02 m and 0.5° 0.0269 m with 206, never skipping 0.0269 m."
    )
    informative_sigma_deg: float = Field(0.5, ge=0.0, le=180.0)
    max_search_nodes: int = Field(
        20_000, ge=1000, le=10_000_000, description="Branch-and-bound nodes one closure match may score (its windows are metres "
        "wide): beyond it the best pose so far is refined and verified like any other."
    )
    resolution_m: float = Field(
        0.05, gt=0.0, le=1.0, description="Fine cell of a closure's correlative search (at least the front end's): its "
        "windows are metres wide, the point-to-line refinement after it does not depend on the cell."
    )
    max_point_range_m: float = Field(
        30.0, gt=0.0, le=250.0, description="A closure matches the keyframe's returns within this range: the raster grows "
        "with the square of what the scan reaches, and a place is recognised by its surroundings."
    )
    search_points: int = Field(
        96, ge=20, le=100_000, description="A closure's search scores an even subsample of this many scan points (the "
        "refinement and verification use all): the search costs nodes × points table lookups."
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
        "e in this time, so what held still a few seconds is static and a smear fades."
    )
    blind_window_s: float = Field(5.0, gt=0.0, le=3600.0, description="mode auto: the recent stretch of scan matches judged.")
    blind_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="mode auto: the share of scans not pinned above which the map is blind."
    )


class GridConfig(_Section):
    """Occupancy grid and the paper's transient/permanent cell labels (section Individuation)."""

    resolution_m: float = Field(0.05, ge=0.005, le=10.0)
    # The grid keeps log-odds in thousandths (int16: 2 bytes a cell, exact sums,
    # the same map on every machine): these are used to 0.001, and |l| ≤ 16
    # (p within 1e-7 of 0 or 1) is all a cell holds.
    log_odds_occupied: float = Field(0.85, ge=0.001, le=16.0)
    log_odds_free: float = Field(-0.4, le=-0.001, ge=-16.0)
    log_odds_min: float = Field(-4.0, le=-0.001, ge=-16.0)
    log_odds_max: float = Field(4.0, ge=0.001, le=16.0)
    unoccupied_probability: float = Field(
        0.2, gt=0.0, lt=0.5, description="A cell whose probability falls below this has been 'unoccupied' (paper "
        "§Individuation leaves it open); it becomes transient for good."
    )
    occupied_probability: float = Field(0.65, gt=0.5, lt=1.0, description="map.pgm 'occupied' threshold.")
    max_range_clear_m: float = Field(
        0.0,
        ge=0.0,
        le=1000.0,
        description="No-return beams clear free space up to this (0: they clear nothing). Off by default: glass, dark "
        "surfaces and drivers that report invalid beams as +inf make no-return beams carve real walls, which then "
        "turn transient (measured: 20% of MIT CSAIL readings dynamic with 8 m, 3% with 0).",
    )
    free_margin_m: float = Field(
        0.1, ge=0.0, le=10.0, description="The free part of a beam stops this short of its return, so endpoint jitter does not carve walls."
    )
    grazing_margin_max_m: float = Field(
        3.0, ge=0.0, le=10.0, description="The free part of a return's beam stops free_margin_m short of the surface "
        "it hit, not only of the return: free_margin_m / sin(incidence), the incidence taken from the chord through "
        "its neighbouring returns, at most this far (0, or at most free_margin_m: the plain margin along the beam). "
        "A beam grazing a wall otherwise runs through the wall's own cells nearer the robot and turns the wall "
        "transient along its length. Readings labelled dynamic, 0 -> 3 m: MIT CSAIL 7.3 % -> 4.4 %, aces 7.1 -> "
        "5.5 %, freiburg-079 9.4 -> 4.6 % (bench/dynamic_fraction.py); simulated lab dynamic precision 87.0 -> "
        "90.9 % (recall 99.9 % both, static recall 78.7 -> 93.5 %), hallway 59.6 -> 91.8 %.",
    )
    grazing_one_sided: bool = Field(
        True, description="grazing_margin_max_m also for a return whose two neighbours do not both lie on its surface: "
        "the incidence from a triple of returns on one surface that it ends (it and the next two on one side). A "
        "long beam's neighbours often hit a person or a nearer wall, and such a return alone on a grazed wall kept "
        "the plain margin. Off -> on: readings labelled dynamic on MIT CSAIL 4.4 -> 3.5 %, lower on every carmen "
        "log (bench/dynamic_fraction.py); dynamic precision hallway 91.8 -> 94.4 %, crowd 71.5 -> 76.5 %, "
        "long_loop 32.8 -> 38.7 %, hallway with a 30 m laser 20.9 -> 35.6 % (its MOTA 8.2 -> 37.6 %); MOTA "
        "hallway 80.2 -> 78.9 %, long_loop 78.3 -> 76.1 % (one match), lab, follow and crowd unchanged; "
        "general_tracking_moving_1 -3.0 -> -2.3 % (benchmark protocol).",
    )
    clear_flanked_no_returns: bool = Field(
        True,
        description="A no-return beam between two valid returns clears up to min(r_L, r_R)·cos(gap) − free_margin_m, "
        "short of any straight surface through its neighbours' returns (Scan.flanked_free_points). Without it, where "
        "half the beams return nothing (+inf dropouts on dark floors, legs and walls) people walk on cells never seen "
        "free and are labelled static or unlabelled (leg_tracker bag: 21 % of readings on people dynamic without, "
        "51 % with; MIT CSAIL dynamic fraction 3.23 % → 3.29 %).",
    )
    neighbour_rule: bool = Field(
        True, description="Footnote 1: a cell turns transient only if its 8 neighbours are unoccupied too."
    )
    max_extent_m: float = Field(
        100.0, gt=0.0, le=10000.0,
        description="Beams are integrated at most this far from the sensor (a farther return is dropped, its free "
        "part stops here), so the map stays within this distance of the trajectory and one far reading cannot "
        "grow it by gigabytes. Above every real max range (MIT CSAIL 81.9 m).",
    )
    rim_rule: Literal["simultaneous", "ever_free", "permanent_only"] = Field(
        "simultaneous",
        description="How footnote 1's 'may also require unoccupied neighbours' is read (with neighbour_rule): "
        "'simultaneous' — every neighbour below the threshold at the same moment (the plain reading); 'ever_free' — "
        "every neighbour below it now or at some earlier moment; 'permanent_only' — the rim lies only next to "
        "permanent cells: a cell qualifies unless a neighbour was observed and never unoccupied.",
    )
    rim_width_m: float | None = Field(
        None, gt=0.0, le=1.0, description="Neighbourhood of the rim rule in metres, rounded to whole cells, at most 2 cells "
        "(None: the 8 neighbours, one cell, whatever the resolution).",
    )
    submap_keyframes: int = Field(20, ge=1, le=100_000, description="Keyframes per submap; the grid is re-composed from them.")
    recompose_cells_per_scan: int = Field(
        1_000_000, ge=0, le=1_000_000_000, description="After loop closures the grid is re-composed into a shadow "
        "buffer, about this many cells per scan, and swapped in when done, so no scan pays for the whole map (0: at "
        "once). MIT CSAIL: the slowest scan 1.25 s at once, of which 0.97 s re-composition."
    )
    recompose_every_keyframes: int = Field(
        10, ge=1, le=1_000_000, description="After loop closures, re-compose the grid at most once per this many keyframes (and at the end)."
    )
    local: LocalGridConfig = LocalGridConfig()


class SlamConfig(_Section):
    matcher: MatcherConfig = MatcherConfig()
    keyframes: KeyframeConfig = KeyframeConfig()
    motion: MotionPriorConfig = MotionPriorConfig()
    graph: GraphConfig = GraphConfig()
    loop_closure: LoopClosureConfig = LoopClosureConfig()
    use_odometry: bool = Field(True, description="Use the log's odometry when it has some.")


# ------------------------------------------------------------------- objects
class IndividuationConfig(_Section):
    delta_I_m: float = Field(0.5, gt=0.0, le=100.0, description="δ_I: two dynamic endpoints are close below this (paper §Individuation).")
    claims: bool = Field(
        True, description="Tracking feeds individuation: each confirmed mover claims the readings of its next "
        "snapshot within its gate around its predicted position, whatever the grid calls them, and those readings "
        "are kept out of the grid's occupied evidence, so a mover that stops stays one and its cells do not fill in. "
        "Readings on cells the grid holds occupied are never claimed unless they are dynamic, and a reading nearer "
        "another tracker's last snapshot than the mover's extent is left to it.",
    )
    claim_margin_m: float = Field(
        0.3, gt=0.0, le=10.0, description="With claims: a mover's gate reaches this far beyond its last snapshot's "
        "radius around its predicted centre, once more for every scan it has missed.",
    )
    first_sight: bool = Field(
        True, description="A cluster of readings on cells the grid does not hold occupied (never seen, or seen free "
        "without turning transient yet), none of them dynamic, is a snapshot too when no other reading lies within "
        "δ_I of it, it stands in front of what lies behind it (the beams on either side reach "
        "first_sight_flank_jump_m farther, or return nothing), it lies on a surface (neighbouring beams at nearly "
        "one range) and is no wider than first_sight_max_radius_m: a person walking onto floor that lay in their "
        "own shadow, or that the robot has only just seen. Its tracker may become a mover only once it shows "
        "motion against free space (it stands on floor seen free, or the scan sees through where it stood a "
        "moving window ago), and until then is not part of the world description. Such readings next to a "
        "dynamic cluster join it.",
    )
    first_sight_max_radius_m: float = Field(
        0.35, gt=0.0, le=10.0, description="With first_sight: the largest radius of a first-sight snapshot."
    )
    min_points: int = Field(
        3, ge=1, le=10_000, description="The fewest readings of a claimed or a first-sight snapshot (which must also "
        "lie partly on one surface: two neighbouring beams at nearly one range, as a leg gives and leaves scattered "
        "through a hedge do not): a mover seen by fewer misses the scan."
    )
    first_sight_flank_jump_m: float = Field(
        0.3, ge=0.0, le=100.0, description="With first_sight: how much farther than the cluster the beams on either "
        "side of it must reach (or return nothing)."
    )
    pose_aware: bool = Field(
        False,
        description="A scan whose SLAM pose is not CONSTRAINED (LocalizedScan.pose_quality: a degenerate or failed "
        "match) gives no dynamic evidence: no snapshots, and tracking holds (no miss counted, no tracker started). "
        "A reading that lands on free space because the pose is off is not motion. Off by default: in a corridor "
        "most matches are degenerate along its axis and it discards most evidence (simulated 'follow': 337 of 451 "
        "scans, matches 31 -> 5); on general_tracking_moving_1 (149 of 873 degenerate) it removes false positives "
        "(benchmark protocol, paper otherwise: MOTA -89.5 % -> -72.2 %).",
    )


class SmoothingConfig(_Section):
    enabled: bool = Field(False, description="Constant-velocity Kalman filter per tracker (filterpy).")
    measurement_sigma_m: float = Field(0.1, gt=0.0, le=100.0)
    acceleration_sigma_mps2: float = Field(1.0, gt=0.0, le=1000.0)
    rts_offline: bool = Field(True, description="RTS-smooth each finished track.")
    predict_in_dS: bool = Field(False, description="Use the filter's prediction instead of the raw centre in d_S.")


class TrackingConfig(_Section):
    tracker: Literal["unique_clear_successor", "kalman_gated"] = Field(
        "unique_clear_successor", description="The paper's tracker, or one gated by a Kalman prediction."
    )
    delta_T_m: float = Field(1.0, gt=0.0, le=100.0, description="δ_T: a successor must be closer than this in d_S (paper §Tracking).")
    delta_R_m: float = Field(0.01, ge=0.0, le=100.0, description="δ_R: every rival must be farther by this margin (paper §Tracking).")
    missing_frames_tolerated: int = Field(2, ge=0, le=100_000, description="Paper §Tracking: two missing frames tolerated, the third ends.")
    new_track_min_points: int = Field(3, ge=1, le=1_000_000, description="A 'large' unexplained snapshot (paper leaves it open).")
    moving_window_s: float = Field(1.0, gt=0.0, le=3600.0)
    moving_displacement_m: float = Field(0.3, gt=0.0, le=100.0, description="Displacement over the window that makes a tracker moving.")
    moving_needs_displaced_snapshot: bool = Field(
        True,
        description="Moving also needs d_D(snapshot now, snapshot at the window start) > δ_M (objects.shape): a centre "
        "that shifts because another part of a still object became visible or dynamic is not motion.",
    )
    displaced_both_ways: bool = Field(
        True, description="With moving_needs_displaced_snapshot, the old snapshot must be unexplained by the new one "
        "too: min(d_D(new, old), d_D(old, new)) > δ_M. A cluster that grows or shrinks (more of a still object comes "
        "into view or turns dynamic as the robot approaches) contains its old self, and its centre slides without "
        "anything moving; a walking person leaves the old snapshot behind. (general_tracking_moving_1: false "
        "positives 136 -> 113, matches unchanged; false: the paper's one-way d_D.)",
    )
    moving_min_straightness: float = Field(
        0.0, ge=0.0, le=1.0, description="Moving also needs the displacement over the window to be at least this "
        "fraction of the path the position took within it (0: off, the paper's plain displacement). Clutter whose "
        "centre hops back and forth as its readings blink in and out travels a long path for a short displacement; "
        "a walker's path over one window is nearly straight (general_tracking_moving_1: 95 % of the moving windows "
        "of tracks that travel 1.6-8 m >= 0.66, half of the jittering clutter's < 0.6). With 0.6 and "
        "mover_filter=false: that bag -15.8 % -> -3.0 % MOTA before grid.grazing_margin_max_m (benchmark protocol; 39 -> "
        "22 FP, matches unchanged), -8.3 -> -4.5 % with it; "
        "simulated follow 12.2 -> 13.9 %, but the lab 86.4 -> 81.4 % (its visitor, walking off slowly after a pause, "
        "zigzags as its legs merge and split and is a mover 6 scans later), hallway 77.0 -> 68.4 %, long_loop 78.3 "
        "-> 43.5 %. The learned mover filter rejects the same clutter by its crawl; with it this adds nothing.",
    )
    gate_sigma: float = Field(3.0, gt=0.0, le=1000.0, description="kalman_gated: Mahalanobis gate on the prediction.")
    mover_min_travel_m: float = Field(
        0.0, ge=0.0, le=100.0, description="A tracker becomes a mover (kind 'mover', for good) at a moving verdict only once it "
        "has been this far from where it started (0: the first moving verdict, the plain reading). Clutter that "
        "jitters into 'moving' stays near its start; a person walks away from it.",
    )
    mover_min_moving_frames: int = Field(
        2, ge=1, le=1000, description="A tracker becomes a mover only after this many consecutive moving verdicts (1: the "
        "first, the plain reading). A still object the robot circles shifts its centre now and then as new sides "
        "come into view; a person walks for many frames in a row. (Simulated lab, movers scored: MOTA 35.6 % with "
        "1, 86.4 % with 2, 81.4 % with 4.)",
    )
    mover_missing_frames_tolerated: int | None = Field(
        3, ge=0, le=1000, description="Missed frames a mover survives (None: missing_frames_tolerated). A standing person "
        "whose legs blink in and out keeps its track. With movers_survive_merges, on general_tracking_moving_1 "
        "(benchmark protocol, movers): MOTA -8.3 % -> -6.8 % (15 -> 19 matches, 26 -> 27 FP; with today's defaults, "
        "-3.8 -> -3.0 %, and 1 instead of 3 gives -0.8 %); simulated lab 86.4 % both.",
    )
    movers_survive_merges: bool = Field(
        True, description="A mover whose successor is claimed by other trackers too (a merge) or is ambiguous (a "
        "split, e.g. two legs) continues on its nearest snapshot instead of ending; in a merge the other claimants "
        "that are movers miss the frame, the rest end as in the paper.",
    )
    mover_filter: bool = Field(
        True, description="Bootstrap-learned mover filter: learn online, without labels, what the snapshots of "
        "confidently moving trackers look like (log radius, log number of returns, speed) and confirm a tracker as "
        "a mover only when its recent snapshots and its speed fit that model (within mover_filter_sigma, speed on "
        "either side: clutter that jitters past the moving threshold crawls), at its first moving verdict "
        "(mover_min_moving_frames applies until the model has learned); a mover whose shape stops fitting is no "
        "longer one. Until enough is learned, every moving tracker qualifies. general_tracking_moving_1 (benchmark "
        "protocol, movers): MOTA -8.3 % -> -3.0 % (matches 18 -> 24, FP 29 -> 28), 3.0 % scored --seen-only "
        "(sigma 2.5: -3.0 %, 3.5: -7.5 %); before grid.grazing_margin_max_m, -15.8 % -> -0.8 %. Simulated lab "
        "86.4 % and follow 12.2 % either way, crowd 28.9 -> 28.7 %, hallway 77.0 -> 78.1 % (measured before the "
        "grazing margin). (False: every moving verdict confirms, the paper's reading.)",
    )
    mover_filter_confident_travel_m: float = Field(
        1.5, gt=0.0, le=100.0, description="mover_filter: a moving tracker this far from its start teaches the filter."
    )
    mover_filter_min_samples: int = Field(30, ge=2, le=1_000_000, description="mover_filter: snapshots learned before it filters.")
    mover_filter_min_trackers: int = Field(
        3, ge=1, le=1000, description="mover_filter: distinct trackers it has learned from before it filters. A mean "
        "and spread learned from one walker say nothing of how fast the next walks (simulated hallway: learned from "
        "the first at 1.29 ± 0.09 m/s, it kept rejecting one at 0.8 m/s; MOTA 75.1 % with 1, 80.2 % with 2 or 3; the "
        "lab, follow, crowd, long_loop and general_tracking_moving_1 the same with 1, 2 or 3).",
    )
    mover_filter_sigma: float = Field(3.0, gt=0.0, le=100.0, description="mover_filter: accepted distance from the learned mean, in standard deviations per feature.")
    smoothing: SmoothingConfig = SmoothingConfig()


class ShapeConfig(_Section):
    delta_M: float = Field(0.5, ge=0.0, le=1.0, description="δ_M: d_D above this means the object moved (paper §Image Description).")
    delta_N: float = Field(0.1, ge=0.0, le=1.0, description="δ_N: d_D at least this from every model snapshot is distinctive (paper §Image Description).")
    epsilon_m: float = Field(0.1, gt=0.0, le=10.0, description="ε of d_D: distance at which a point counts as fully unexplained (paper leaves it open).")
    pose_buckets: int = Field(6, ge=1, le=360, description="Paper footnote 3: six 60° bearing buckets make a model complete.")
    align_with_slam: bool = Field(True, description="Re-project snapshots with optimized poses and refine them by ICP in a small GTSAM graph.")
    max_model_snapshots: int = Field(60, ge=1, le=100_000)
    align_after_snapshots: int = Field(
        4, ge=1, le=10_000, description="With align_with_slam: a model is re-aligned once this many snapshots were added since "
        "its last alignment (it is also aligned whenever it fills a new bearing bucket, before categorization, and "
        "whenever a complete model grows)."
    )
    max_alignments_per_scan: int = Field(
        1, ge=0, le=10_000, description="With align_with_slam: at most this many models are aligned in one scan (0: no "
        "limit); a model due beyond it waits for a later scan, the longest-waiting first. An alignment costs a few ms "
        "(7-10 ms with a 1081-beam laser), and several models falling due together stalled a scan."
    )
    entropy_bins_m: float = Field(0.05, ge=0.001, le=10.0, description="Bin width of the x-projection histogram for the standard shape image.")


class CategorizationConfig(_Section):
    delta_C: float = Field(0.33, ge=0.0, le=1.0, description="δ_C: category distance threshold (paper §Categorization).")
    incomplete_min_buckets: int = Field(
        3, ge=1, le=360, description="An incomplete model is compared with known categories once it fills this many bearing buckets (never founds one)."
    )


class ObjectsConfig(_Section):
    enabled: bool = True
    individuation: IndividuationConfig = IndividuationConfig()
    tracking: TrackingConfig = TrackingConfig()
    shape: ShapeConfig = ShapeConfig()
    categorization: CategorizationConfig = CategorizationConfig()


# -------------------------------------------------------------------- output
class OutputConfig(_Section):
    map: bool = True
    graph: bool = True
    tracks: bool = True
    reading_labels: bool = True  # labels.npz: every beam's static/dynamic label, for `objectmap eval`
    progress: bool = True


# ---------------------------------------------------------------------- live
class LiveConfig(_Section):
    """``objectmap live``: a serial laser through the same pipeline as ``run``
    (objectmap/live/session.py). Recording never waits for processing."""

    queue_scans: int = Field(
        256, ge=1, le=1_000_000, description="Scans the reader thread may queue for the pipeline; when full, the oldest queued "
        "scan is not processed (it is already recorded)."
    )
    skip_stale: bool = Field(True, description="Skip processing (never recording) of scans older than max_lag_s.")
    max_lag_s: float = Field(
        1.0, gt=0.0, le=3600.0, description="A scan whose turn comes this long after it was received is stale."
    )
    snapshot_period_s: float = Field(
        5.0, gt=0.0, le=3600.0, description="Map, trajectory, tracks and scene are rewritten (atomically) this often."
    )
    snapshot_in_child: bool = Field(
        True, description="Write each snapshot from a forked child process (Linux), a consistent copy of the pipeline "
        "at that scan, so processing does not wait for it (a snapshot of a long session took 300 ms, twelve scans at "
        "40 Hz); false, or on other systems (where numpy after fork is not safe), writes it between two scans."
    )
    fsync_period_s: float = Field(
        0.5, gt=0.0, le=1.0, description="recording.clf is flushed and fsync'd at least this often (≤ 1 s)."
    )
    read_timeout_s: float = Field(0.1, gt=0.0, le=1.0, description="Longest one driver read blocks.")
    stall_s: float = Field(1.0, gt=0.0, le=3600.0, description="No byte for this long while streaming counts as a stall.")
    reconnect_max_s: float = Field(2.0, gt=0.0, le=3600.0, description="Longest wait between attempts to reopen a vanished port.")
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
_GRID_CELL_BYTES = 3  # int16 log-odds + uint8 flags (objectmap/slam/grid.py)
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

    @model_validator(mode="after")
    def _fits_memory(self) -> Config:
        """Sizes derived from several keys, against ``limits.memory_budget_mb``."""
        budget = self.limits.memory_budget_mb * (1 << 20)
        m, g = self.slam.matcher, self.grid
        angles = 2 * m.search_theta_deg / m.angle_step_deg + 1
        window = (2 * m.search_xy_m / m.fine_resolution_m + 1) ** 2
        checks = [
            ("slam.matcher.search_theta_deg / slam.matcher.angle_step_deg: rotations of the correlative search",
             angles * _SCAN_POINTS * _ROTATION_BYTES),
            ("slam.matcher.search_xy_m / slam.matcher.fine_resolution_m × the rotations: candidate poses",
             window * angles * 8),
            ("grid.max_extent_m / grid.resolution_m: the grid around one scan",
             (2 * g.max_extent_m / g.resolution_m) ** 2 * _GRID_CELL_BYTES),
            ("slam.matcher.max_point_range_m / slam.matcher.fine_resolution_m: the local map raster",
             (2 * m.max_point_range_m / m.fine_resolution_m) ** 2),
        ]
        for what, need in checks:
            if not math.isfinite(need) or need > budget:
                raise ValueError(f"{what} need {need / (1 << 20):,.0f} MiB, more than limits.memory_budget_mb = "
                                 f"{self.limits.memory_budget_mb:g}")
        return self

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def digest(self) -> str:
        """A stable hash of the effective configuration."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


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
    for err in errors[:_MAX_REPORTED]:
        loc = [str(p) for p in err.get("loc", ())]
        key = ".".join(loc)
        got = err.get("input")
        shown = "" if isinstance(got, dict) else f", got {_SHOW.repr(got)}"
        if not key:  # a check across keys (Config._fits_memory): name the --set of any key it names
            msg = str(err.get("msg", "")).removeprefix("Value error, ")
            named = [f"--set {_short(item)}" for item, dotted in overrides if dotted in msg]
            lines.append(f"{', '.join(named) or source}: {msg}")
            continue
        where = source
        for item, dotted in overrides:
            parts = dotted.split(".")
            if parts[: len(loc)] == loc or loc[: len(parts)] == parts:
                where = f"--set {_short(item)}"
        lines.append(f"{where}: {key}: {_describe(err)}{shown}")
    if len(errors) > _MAX_REPORTED:
        lines.append(f"{source}: ... and {len(errors) - _MAX_REPORTED} more problems")
    return "\n".join(lines)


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


def validate(tree: dict, source: str = "config", overrides: list[tuple[str, str]] = ()) -> Config:
    refuse_bools_for_numbers(tree, Config, source, ConfigError)
    try:
        return Config.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(_format_errors(source, exc, overrides)) from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load a YAML config (or the defaults) and apply ``section.key=value`` overrides."""
    tree = read_yaml(path) if path is not None else {}
    source = str(path) if path is not None else "defaults"
    validate(tree, source)  # report file errors against the file, before overrides mix in
    if overrides:
        tree = _merge(tree, parse_overrides(overrides))
        return validate(tree, f"{source} + --set", _override_keys(overrides))
    return validate(tree, source)
