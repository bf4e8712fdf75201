# objectmap default configuration: every key, with its default.
# GENERATED from objectmap/config/ by `python -m objectmap.config --write-default`; do not edit.
# A config file needs only the keys it changes. docs/parameters.md says what each key does, its
# unit, and why its default is what it is. Paper: Modayil & Kuipers, "Towards Bootstrap Learning
# for Object Discovery"; its symbols (δ_I, δ_T, …) are named in the keys and their comments.
# The experimental section holds the tuning and the ablation switches: change them to reproduce
# an experiment, not to use the method.

# How readings are turned into valid returns.
sensor:
  # Readings at or below this are invalid. [m]
  min_range_m: 0.05
  # Override of the log's max range (null: the log's); readings at or beyond it are no-returns.
  # [m]
  max_range_m: null
  # Readings beyond this are no-returns whatever the log's max range says; they are counted in
  # run.json input_quality. [m]
  physical_max_range_m: 250.0
  # A scan with more beams is refused (the densest 2D lasers give 3600 per turn).
  max_beams: 20000
  # Detect a fixed 'no return' value below max range (e.g. 32.767 m, int16 max in mm) that many
  # beams repeat exactly in the first scans, far from the sensor, and treat it as no-return
  # (objectmap/io/sentinel.py); reported by `objectmap info` and in run.json.
  no_return_sentinels: true

slam:
  # Scan-to-local-map matching (front end).
  matcher:
    # Half-width of the correlative search window. [m]
    search_xy_m: 0.3
    # Half-width of the rotation search. [°]
    search_theta_deg: 25.0
    # Budget: branch-and-bound nodes one search may score; beyond it the best pose found so
    # far stands (a bound on one scan's cost that is the same on every machine).
    max_search_nodes: 60000
  # When a scan becomes a keyframe (a pose-graph node and part of the map).
  keyframes:
    # A scan this far from the last keyframe is a keyframe. [m]
    distance_m: 0.4
    # A scan turned this much from the last keyframe is a keyframe. [°]
    rotation_deg: 15.0
  # Odometry noise, or the prior used when a log has no odometry.
  motion:
    # σ of a step's x, y per metre travelled (plus a floor of 1 cm). [m]
    odom_xy_sigma_m: 0.05
    # σ of a step's heading per radian turned (plus a floor of 0.5°). [°]
    odom_theta_sigma_deg: 3.0
    # Initial guess for logs without odometry.
    model: constant_velocity
  # Loop closures: matches of a new keyframe against old ones, verified before they enter the
  # graph.
  loop_closure:
    # Search for loop closures.
    enabled: true
  # Use the log's odometry when it has some.
  use_odometry: true

# Occupancy grid and the paper's transient/permanent cell labels (section Individuation).
grid:
  # Cell size of the occupancy grid. [m]
  resolution_m: 0.05
  # A cell whose probability falls below this has been 'unoccupied' (paper §Individuation leaves
  # it open); it becomes transient for good.
  unoccupied_probability: 0.2
  # Beams are integrated at most this far from the sensor (a farther return is dropped, its free
  # part stops here), so the map stays within this distance of the trajectory. [m]
  max_extent_m: 100.0

objects:
  # Run the object stages (individuation, tracking, shape, categorization).
  enabled: true
  individuation:
    # δ_I: two dynamic endpoints are close below this (paper §Individuation). [m]
    delta_I_m: 0.5
  tracking:
    # δ_T: a successor must be closer than this in d_S (paper §Tracking). [m]
    delta_T_m: 1.0
    # δ_R: every rival must be farther by this margin (paper §Tracking). [m]
    delta_R_m: 0.01
    # Paper §Tracking: two missing frames tolerated, the third ends.
    missing_frames_tolerated: 2
    # Time window over which a tracker's displacement is judged. [s]
    moving_window_s: 1.0
    # Displacement over the window that makes a tracker moving. [m]
    moving_displacement_m: 0.3
  shape:
    # δ_M: d_D above this means the object moved (paper §Image Description).
    delta_M: 0.5
    # δ_N: d_D at least this from every model snapshot is distinctive (paper §Image
    # Description).
    delta_N: 0.1
    # ε of d_D: distance at which a point counts as fully unexplained (paper leaves it open).
    # [m]
    epsilon_m: 0.1
    # Paper footnote 3: six 60° bearing buckets make a model complete.
    pose_buckets: 6
  categorization:
    # δ_C: category distance threshold (paper §Categorization).
    delta_C: 0.33

output:
  # Write map.pgm and map.yaml.
  map: true
  # Write the pose graph (graph.g2o).
  graph: true
  # Write tracks.jsonl and the scene.
  tracks: true
  # Write labels.npz: every beam's label (-1 no reading, 0 static, 1 dynamic, 2 unlabelled), for
  # `objectmap eval`.
  reading_labels: true
  # Write state.npz and state.json: what `objectmap run --from` continues or localizes in
  # (docs/state-format.md).
  state: true
  # Show a progress bar.
  progress: true

# ``objectmap live``: a serial laser through the same pipeline as ``run``
# (objectmap/live/session.py). Recording never waits for processing.
live:
  # A scan whose turn comes this long after it was received is stale. [s]
  max_lag_s: 1.0
  # Map, trajectory, tracks and scene are rewritten (atomically) this often. [s]
  snapshot_period_s: 5.0
  # Scan stamps: host receive time, or the sensor clock plus the estimated offset (sensors with
  # a clock, e.g. Hokuyo).
  stamps: host

# What one run may ask of the machine, checked before anything is allocated.
limits:
  # Largest array a configuration may imply (search window, grid): beyond it the configuration
  # is refused, naming the keys, instead of exhausting memory during the run. [MiB]
  memory_budget_mb: 8192.0

# Tuning and ablation switches, at the paths of the sections they belong to.
experimental:
  slam:
    matcher:
      # 'correlative': multi-resolution correlative search refined by point-to-line ICP;
      # 'icp': point-to-line ICP from the prior alone.
      name: correlative
      # Cell size of the coarse correlative level. [m]
      coarse_resolution_m: 0.1
      # Cell size of the fine correlative level. [m]
      fine_resolution_m: 0.025
      # Rotation step of the correlative search. [°]
      angle_step_deg: 0.5
      # Most point-to-line ICP iterations of one refinement.
      icp_iterations: 20
      # ICP pairs a scan point with the local map only within this distance. [m]
      icp_max_correspondence_m: 0.3
      # Range noise used for the match covariance. [m]
      point_sigma_m: 0.03
      # Below this inlier fraction a match failed, and the step takes the odometry's heading
      # instead.
      min_score: 0.2
      # Scan points are thinned to one per voxel before matching. [m]
      voxel_m: 0.05
      # Returns farther than this are not matched (they cost raster area: time and memory).
      # [m]
      max_point_range_m: 60.0
      # Keyframes that make the local map matched against.
      local_map_keyframes: 12
      # The window around an odometry guess is this many σ of the step's odometry noise
      # (slam.motion), never narrower than search_xy_m.
      prior_window_sigmas: 3.0
      # When no guess matches, or the best pose lies on the edge of its window, the search
      # is repeated from the best guess this wide (by branch and bound). [m]
      wide_search_xy_m: 2.5
      # Rotation half-width of the wide search. [°]
      wide_search_theta_deg: 45.0
      # The wide search scores an even subsample of this many points (the refinement uses
      # them all).
      wide_search_points: 128
    keyframes:
      # A scan this long after the last keyframe is a keyframe. [s]
      interval_s: 5.0
    motion:
      # Heading noise per metre driven (wheel slip and a wheel-base error turn the robot
      # while it drives straight). [°/m]
      odom_theta_sigma_deg_per_m: 3.0
    # The GTSAM pose graph (back end).
    graph:
      # σ (x, y) of the prior on the first keyframe. [m]
      prior_xy_sigma_m: 0.01
      # σ (θ) of the prior on the first keyframe. [°]
      prior_theta_sigma_deg: 0.1
      # iSAM2's relinearization threshold.
      isam2_relinearize_threshold: 0.01
      # Run batch Levenberg–Marquardt when the log ends.
      final_batch: true
      # Floor of a sequential match factor's σ (x, y) (a fit's curvature is optimistic). [m]
      match_min_xy_sigma_m: 0.01
      # Floor of a sequential match factor's σ (θ). [°]
      match_min_theta_sigma_deg: 0.25
    loop_closure:
      # Closures only to keyframes this many keyframes older.
      min_keyframe_gap: 30
      # Search window = this many marginal σ.
      search_sigma: 3.0
      # The search window is at least this wide. [m]
      min_search_radius_m: 1.0
      # The search window is at most this wide. [m]
      max_search_radius_m: 8.0
      # A keyframe this much farther than its search window from the new one is still a
      # candidate (0: only keyframes within the window); the match's window stays the
      # uncertainty's own. [m]
      place_radius_m: 0.0
      # Candidates matched per keyframe at most.
      max_candidates: 3
      # Keyframes either side that form a candidate's map.
      submap_keyframes: 10
      # Inlier fraction a closure's match needs.
      min_score: 0.55
      # A closure whose match pins only some directions (a corridor) constrains those: along
      # the blind axis its pose is the graph's own estimate, its covariance there as wide as
      # the search window.
      accept_degenerate: false
      # Robust kernel of closure factors.
      robust_kernel: cauchy
      # Width of the robust kernel (in σ).
      robust_kernel_width: 1.0
      # Accept a closure only when a second one agrees with it ('none': accept each).
      verification: consistency
      # Two closures agree within this (x, y). [m]
      consistency_xy_m: 0.3
      # Two closures agree within this (θ). [°]
      consistency_theta_deg: 3.0
      # Search for closures at every n-th keyframe.
      every_n_keyframes: 1
      # Search for a keyframe's closures at the start of the scan after it, not in the
      # keyframe's own scan (the graph sees the same updates in the same order, so no scan
      # pays for both).
      on_next_scan: true
      # Budget: candidate matches run per keyframe; candidates beyond it wait in a queue for
      # the next keyframes (oldest first).
      matches_per_keyframe: 3
      # A candidate whose pose relative to the keyframe the graph already knows to within
      # this (√λ_max of the joint marginal) and informative_sigma_deg is not matched. [m]
      informative_sigma_m: 0.02
      # See informative_sigma_m. [°]
      informative_sigma_deg: 0.5
      # Budget: branch-and-bound nodes one closure match may score; beyond it the best pose
      # so far is refined and verified like any other.
      max_search_nodes: 20000
      # Fine cell of a closure's correlative search (at least the front end's). [m]
      resolution_m: 0.05
      # A closure matches the keyframe's returns within this range. [m]
      max_point_range_m: 30.0
      # A closure's search scores an even subsample of this many scan points (the refinement
      # and verification use all).
      search_points: 96
  grid:
    # Log-odds a return adds to its cell.
    log_odds_occupied: 0.85
    # Log-odds a beam adds to a cell it crosses.
    log_odds_free: -0.4
    # Lower clamp of a cell's log-odds.
    log_odds_min: -4.0
    # Upper clamp of a cell's log-odds.
    log_odds_max: 4.0
    # map.pgm 'occupied' threshold.
    occupied_probability: 0.65
    # No-return beams clear free space up to this (0: they clear nothing). [m]
    max_range_clear_m: 0.0
    # The free part of a beam stops this short of its return, so endpoint jitter does not
    # carve walls. [m]
    free_margin_m: 0.1
    # The free part of a return's beam stops free_margin_m short of the surface it hit, not
    # only of the return: free_margin_m / sin(incidence), the incidence taken from the chord
    # through its neighbouring returns, at most this far (0, or at most free_margin_m: the
    # plain margin along the beam). [m]
    grazing_margin_max_m: 3.0
    # grazing_margin_max_m also for a return whose two neighbours do not both lie on its
    # surface: the incidence from a triple of returns on one surface that it ends (it and the
    # next two on one side).
    grazing_one_sided: true
    # A no-return beam between two valid returns clears up to min(r_L, r_R)·cos(gap) −
    # free_margin_m, short of any straight surface through its neighbours' returns
    # (Scan.flanked_free_points).
    clear_flanked_no_returns: true
    # Footnote 1: a cell turns transient only if its 8 neighbours are unoccupied too.
    neighbour_rule: true
    # How footnote 1's 'may also require unoccupied neighbours' is read (with neighbour_rule):
    # 'simultaneous' — every neighbour below the threshold at the same moment (the plain
    # reading); 'ever_free' — every neighbour below it now or at some earlier moment;
    # 'permanent_only' — the rim lies only next to permanent cells: a cell qualifies unless a
    # neighbour was observed and never unoccupied.
    rim_rule: simultaneous
    # Neighbourhood of the rim rule in metres, rounded to whole cells, at most 2 cells (null:
    # the 8 neighbours, one cell, whatever the resolution). [m]
    rim_width_m: null
    # Keyframes per submap; the grid is re-composed from them.
    submap_keyframes: 20
    # Budget: after loop closures the grid is re-composed into a shadow buffer, about this
    # many cells per scan, and swapped in when done (0: at once).
    recompose_cells_per_scan: 1000000
    # After loop closures, re-compose the grid at most once per this many keyframes (and at
    # the end).
    recompose_every_keyframes: 10
    # A submap this many submaps older than the newest is folded into the base layer: its cell
    # changes join one record per 64-cell tile, which follows the anchor nearest to it, so the
    # grid's records grow with the area mapped, not with the scans (null: every submap keeps
    # its own record and moves on its own at every re-composition).
    fold_after_submaps: 5
    # The robot-centred local grid that labels the readings where the map is blind
    # (objectmap/slam/local_grid.py).
    local:
      # Which grid labels the readings: 'map' (the paper's: transient if ever seen free in
      # the map), 'local' (a robot-centred grid with a short memory: static if it holds
      # occupied now, dynamic if seen free lately), or 'auto': the local grid while more
      # than blind_fraction of the scans of the last blind_window_s were not pinned (the
      # match failed, or was degenerate while the robot moved without odometry to fill in
      # what the match could not see), the map again once fewer than half that were.
      mode: auto
      # Side of the local grid's square window, centred on the robot. [m]
      size_m: 20.0
      # Cell size of the local grid. [m]
      resolution_m: 0.05
      # The window moves (by whole cells) once the robot is this far from its centre. [m]
      shift_m: 0.5
      # Time constant of the local grid's memory: every cell's evidence decays by e in this
      # time. [s]
      memory_s: 2.0
      # mode auto: the recent stretch of scan matches judged. [s]
      blind_window_s: 5.0
      # mode auto: the share of scans not pinned above which the map is blind.
      blind_fraction: 0.5
  objects:
    individuation:
      # Tracking feeds individuation: each confirmed mover claims the readings of its next
      # snapshot within its gate around its predicted position, whatever the grid calls
      # them, and those readings are kept out of the grid's occupied evidence, so a mover
      # that stops stays one and its cells do not fill in. Readings on cells the grid holds
      # occupied are never claimed unless they are dynamic, and a reading nearer another
      # tracker's last snapshot than the mover's extent is left to it.
      claims: true
      # With claims: a mover's gate reaches this far beyond its last snapshot's radius
      # around its predicted centre, once more for every scan it has missed. [m]
      claim_margin_m: 0.3
      # A cluster of readings on cells the grid does not hold occupied (never seen, or seen
      # free without turning transient yet), none of them dynamic, is a snapshot too when no
      # other reading lies within δ_I of it, it stands in front of what lies behind it (the
      # beams on either side reach first_sight_flank_jump_m farther, or return nothing), it
      # lies on a surface (neighbouring beams at nearly one range) and is no wider than
      # first_sight_max_radius_m. Its tracker may become a mover only once it shows motion
      # against free space (it stands on floor seen free, or the scan sees through where it
      # stood a moving window ago), and until then is not part of the world description.
      # Such readings next to a dynamic cluster join it.
      first_sight: true
      # With first_sight: the largest radius of a first-sight snapshot. [m]
      first_sight_max_radius_m: 0.35
      # The fewest readings of a claimed or a first-sight snapshot (which must also lie
      # partly on one surface: two neighbouring beams at nearly one range): a mover seen by
      # fewer misses the scan.
      min_points: 3
      # With first_sight: how much farther than the cluster the beams on either side of it
      # must reach (or return nothing). [m]
      first_sight_flank_jump_m: 0.3
      # A scan whose SLAM pose is not CONSTRAINED (LocalizedScan.pose_quality: a degenerate
      # or failed match) gives no dynamic evidence: no snapshots, and tracking holds (no
      # miss counted, no tracker started).
      pose_aware: false
    tracking:
      # The paper's tracker, or one gated by a Kalman prediction.
      tracker: unique_clear_successor
      # A tracker also survives as many missed frames as this time spans at the log's frame
      # rate (the median of its recent frame periods), when that is more than
      # missing_frames_tolerated; 0: off.
      missing_seconds_tolerated: 0.6
      # Fewest readings of a 'large' unexplained snapshot that starts a tracker (paper
      # leaves it open).
      new_track_min_points: 3
      # Moving also needs d_D(snapshot now, snapshot at the window start) > δ_M
      # (objects.shape): a centre that shifts because another part of a still object became
      # visible or dynamic is not motion.
      moving_needs_displaced_snapshot: true
      # With moving_needs_displaced_snapshot, the old snapshot must be unexplained by the
      # new one too: min(d_D(new, old), d_D(old, new)) > δ_M (false: the paper's one-way
      # d_D).
      displaced_both_ways: true
      # Moving also needs the displacement over the window to be at least this fraction of
      # the path the position took within it (0: off, the paper's plain displacement).
      moving_min_straightness: 0.0
      # kalman_gated: Mahalanobis gate on the prediction.
      gate_sigma: 3.0
      # A tracker becomes a mover (kind 'mover', for good) at a moving verdict only once it
      # has been this far from where it started (0: the first moving verdict, the plain
      # reading). [m]
      mover_min_travel_m: 0.0
      # A tracker becomes a mover only after this many consecutive moving verdicts (1: the
      # first, the plain reading).
      mover_min_moving_frames: 2
      # A tracker this far from where it started, seen over more than one frame step of its
      # moving window, needs one moving verdict, not mover_min_moving_frames, to become a
      # mover (0: off). [m]
      mover_sure_travel_m: 0.6
      # Missed frames a mover survives (null: as many as any other tracker).
      mover_missing_frames_tolerated: 3
      # A mover whose successor is claimed by other trackers too (a merge) or is ambiguous
      # (a split, e.g. two legs) continues on its nearest snapshot instead of ending; in a
      # merge the other claimants that are movers miss the frame, the rest end. A merge with
      # no mover among the claimants goes to a clear nearest predecessor (nearer than every
      # other by δ_R), and the others miss the frame; false: every merge ends all its
      # claimants, as in the paper.
      movers_survive_merges: true
      # Report a mover that missed this scan at its last position even when no reading of
      # the scan lies within its gate (hidden behind something, or out of view), as
      # leg_tracker's publish_occluded does; false: such a mover stays tracked but is left
      # out of the scan's tracks until a reading shows it.
      report_hidden_movers: false
      # Bootstrap-learned mover filter: learn online, without labels, what the snapshots of
      # confidently moving trackers look like (log radius, log number of returns, speed) and
      # confirm a tracker as a mover only when its recent snapshots and its speed fit that
      # model (within mover_filter_sigma, speed on either side), at its first moving verdict
      # (mover_min_moving_frames applies until the model has learned); a mover whose shape
      # stops fitting is no longer one. Until enough is learned, every moving tracker
      # qualifies (false: every moving verdict confirms, the paper's reading).
      mover_filter: true
      # mover_filter: a moving tracker this far from its start teaches the filter. [m]
      mover_filter_confident_travel_m: 1.5
      # mover_filter: snapshots learned before it filters.
      mover_filter_min_samples: 30
      # mover_filter: distinct trackers it has learned from before it filters.
      mover_filter_min_trackers: 3
      # mover_filter: accepted distance from the learned mean, in standard deviations per
      # feature.
      mover_filter_sigma: 3.0
      smoothing:
        # Constant-velocity Kalman filter per tracker (filterpy).
        enabled: false
        # σ of a snapshot centre as a measurement. [m]
        measurement_sigma_m: 0.1
        # σ of the white-noise acceleration. [m/s²]
        acceleration_sigma_mps2: 1.0
        # RTS-smooth each finished track.
        rts_offline: true
        # Use the filter's prediction instead of the raw centre in d_S (needs enabled).
        predict_in_dS: false
    shape:
      # Re-project snapshots with optimized poses and refine them by ICP in a small GTSAM
      # graph.
      align_with_slam: true
      # Most distinctive snapshots a shape model keeps.
      max_model_snapshots: 60
      # With align_with_slam: a model is re-aligned once this many snapshots were added
      # since its last alignment (it is also aligned whenever it fills a new bearing bucket,
      # before categorization, and whenever a complete model grows).
      align_after_snapshots: 4
      # Budget, with align_with_slam: at most this many models are aligned in one scan (0:
      # no limit); a model due beyond it waits for a later scan, the longest-waiting first.
      max_alignments_per_scan: 1
      # Bin width of the x-projection histogram for the standard shape image. [m]
      entropy_bins_m: 0.05
    categorization:
      # An incomplete model is compared with known categories once it fills this many
      # bearing buckets (never founds one).
      incomplete_min_buckets: 3
    changes:
      # An object classified within this distance of where a known object stood is that
      # object when the two models explain each other (the mean of d_D both ways at most
      # delta_M); otherwise it has taken the known object's place. [m]
      same_place_m: 0.5
      # Scans that must see a known object's place empty before it is gone, or occupied
      # before it is present though nothing was classified there.
      min_scans: 3
      # A scan sees a known object's place occupied when this many of its surface points are
      # hit, empty when none is and this many are seen through.
      min_points: 3
  live:
    # Scans the reader thread may queue for the pipeline; when full, the oldest queued scan is
    # not processed (it is already recorded).
    queue_scans: 256
    # Skip processing (never recording) of scans older than max_lag_s.
    skip_stale: true
    # Write each snapshot from a forked child process (Linux), a consistent copy of the
    # pipeline at that scan, so processing does not wait for it; false, or on other systems
    # (where numpy after fork is not safe), writes it between two scans.
    snapshot_in_child: true
    # recording.clf is flushed and fsync'd at least this often (≤ 1 s). [s]
    fsync_period_s: 0.5
    # Longest one driver read blocks. [s]
    read_timeout_s: 0.1
    # No byte for this long while streaming counts as a stall. [s]
    stall_s: 1.0
    # Longest wait between attempts to reopen a vanished port. [s]
    reconnect_max_s: 2.0
