# objectmap default configuration: every parameter, with the paper's values.
# Paper: Modayil & Kuipers, "Towards Bootstrap Learning for Object Discovery".
# Symbols (δ_I, δ_T, …) are named once, here and in objectmap/config.py, with
# units in the key names. A test checks this file equals the built-in defaults.

sensor:
  min_range_m: 0.05          # readings at or below are invalid
  max_range_m: null          # null: take the log's max range
  physical_max_range_m: 250.0  # farther readings are no-returns whatever the log says (counted in run.json)
  max_beams: 20000           # a scan with more beams is refused (the densest 2D lasers give 3600)
  no_return_sentinels: true  # a far value many beams repeat exactly (e.g. 32.767 m) is a no-return

slam:
  use_odometry: true         # use the log's odometry when it has some
  matcher:
    name: correlative        # correlative (multi-resolution search + ICP) | icp
    search_xy_m: 0.3
    search_theta_deg: 25.0   # odometry heading can be off by 15° while turning (MIT CSAIL)
    coarse_resolution_m: 0.1
    fine_resolution_m: 0.025
    angle_step_deg: 0.5
    icp_iterations: 20
    icp_max_correspondence_m: 0.3
    point_sigma_m: 0.03      # range noise behind the match covariance
    min_score: 0.2           # inlier fraction below which a match failed
    voxel_m: 0.05
    max_point_range_m: 60.0  # farther returns are not matched (raster area); ACES corridors need 60
    local_map_keyframes: 12
    prior_window_sigmas: 3.0 # window around an odometry guess: this many σ of the step's noise
    wide_search_xy_m: 2.5    # no guess matched, or the optimum sat on the window's edge: search this wide
    wide_search_theta_deg: 45.0
    wide_search_points: 128  # the wide search scores an even subsample of this many points
    max_search_nodes: 60000  # branch-and-bound budget of one search (a count: the same on every machine)
  keyframes:
    distance_m: 0.4
    rotation_deg: 15.0
    interval_s: 5.0
  motion:
    odom_xy_sigma_m: 0.05    # per metre travelled
    odom_theta_sigma_deg: 3.0  # per radian turned
    odom_theta_sigma_deg_per_m: 3.0  # per metre driven (wheel slip; sparse logs step metres)
    model: constant_velocity # prior for logs without odometry: constant_velocity | stationary
  graph:
    prior_xy_sigma_m: 0.01
    prior_theta_sigma_deg: 0.1
    isam2_relinearize_threshold: 0.01
    final_batch: true        # batch Levenberg–Marquardt when the log ends
    match_min_xy_sigma_m: 0.01     # floors of a sequential match factor
    match_min_theta_sigma_deg: 0.25
  loop_closure:
    enabled: true
    min_keyframe_gap: 30
    search_sigma: 3.0        # window = this many marginal σ
    min_search_radius_m: 1.0
    max_search_radius_m: 8.0
    place_radius_m: 0.0      # candidates up to this much beyond their window: poses this close see the same place
    max_candidates: 3
    submap_keyframes: 10
    min_score: 0.55
    accept_degenerate: false # a match blind along one axis constrains the others (corridors, halls)
    robust_kernel: cauchy    # cauchy | huber | dcs
    robust_kernel_width: 1.0
    verification: consistency  # consistency | none
    consistency_xy_m: 0.3
    consistency_theta_deg: 3.0
    every_n_keyframes: 1
    on_next_scan: true       # a keyframe's closures are searched at the start of the next scan (same trajectory, no scan pays for both)
    matches_per_keyframe: 3  # budget; candidates beyond it wait for the next keyframes
    informative_sigma_m: 0.02  # the graph already knows the pair this well: no match (repeated laps)
    informative_sigma_deg: 0.5
    max_search_nodes: 20000  # branch-and-bound budget of one closure search
    resolution_m: 0.05       # fine cell of a closure's search
    max_point_range_m: 30.0  # a closure matches the returns within this range
    search_points: 96        # a closure's search scores an even subsample of this many points

grid:
  resolution_m: 0.05
  log_odds_occupied: 0.85
  log_odds_free: -0.4
  log_odds_min: -4.0
  log_odds_max: 4.0
  unoccupied_probability: 0.2  # "unoccupied" (§Individuation leaves it open): below it a cell is transient for good
  occupied_probability: 0.65   # map.pgm occupied threshold
  max_range_clear_m: 0.0       # no-return beams clear free space up to this; 0: not at all (they carve glass and dark walls)
  free_margin_m: 0.1           # a beam's free part stops this short of its return (endpoint jitter)
  grazing_margin_max_m: 3.0    # ... and this short of the surface it grazes: free_margin_m / sin(incidence), at most this
  grazing_one_sided: true      # ... the incidence also from a triple the return ends, when its own neighbours are on two surfaces
  clear_flanked_no_returns: true  # a no-return beam between two returns clears up to min(r_L, r_R)·cos(gap) − free_margin_m
  neighbour_rule: true         # footnote 1: transient only if the 8 neighbours are unoccupied too
  max_extent_m: 100.0          # beams are integrated at most this far from the sensor (bounds map growth)
  submap_keyframes: 20         # the grid is re-composed from per-submap records after loop closures
  recompose_every_keyframes: 10  # ... at most once per this many keyframes, and at the end
  recompose_cells_per_scan: 1000000  # ... into a shadow grid, this many cells per scan, then swapped in (0: at once)
  local:                       # a robot-centred grid with a short memory, for where the map is blind
    mode: auto                 # auto | map (the paper's labels) | local
    size_m: 20.0               # side of its window, centred on the robot
    resolution_m: 0.05
    shift_m: 0.5               # the window moves once the robot is this far from its centre
    memory_s: 2.0              # evidence decays by e in this time
    blind_window_s: 5.0        # auto: the local grid labels while more than blind_fraction of these scans
    blind_fraction: 0.5        # ... were not pinned (failed, or degenerate without odometry)

objects:
  enabled: true
  individuation:
    delta_I_m: 0.5           # δ_I (§Individuation)
    claims: true             # a confirmed mover claims its readings in its gate, whatever the grid calls them
    claim_margin_m: 0.3      # ... the gate: its extent plus this, once more per missed scan
    first_sight: true        # an isolated blob on floor the grid does not hold occupied is a snapshot too
    first_sight_max_radius_m: 0.35
    first_sight_flank_jump_m: 0.3  # ... it must stand this far in front of what lies behind it
    min_points: 3            # the fewest readings of a claimed or first-sight snapshot
  tracking:
    tracker: unique_clear_successor  # unique_clear_successor (the paper's) | kalman_gated
    delta_T_m: 1.0           # δ_T (§Tracking)
    delta_R_m: 0.01          # δ_R (§Tracking)
    missing_frames_tolerated: 2  # §Tracking: the third missing frame ends a tracker
    new_track_min_points: 3  # a "large" unexplained snapshot (left open by the paper)
    moving_window_s: 1.0
    moving_displacement_m: 0.3
    moving_needs_displaced_snapshot: true  # ... and d_D(snapshot now, snapshot then) > δ_M (objects.shape)
    gate_sigma: 3.0          # kalman_gated: Mahalanobis gate
    smoothing:
      enabled: false         # constant-velocity Kalman filter per tracker (filterpy)
      measurement_sigma_m: 0.1
      acceleration_sigma_mps2: 1.0
      rts_offline: true
      predict_in_dS: false
  shape:
    delta_M: 0.5             # δ_M (§Image Description): the object moved
    delta_N: 0.1             # δ_N (§Image Description): a distinctive snapshot
    epsilon_m: 0.1           # ε of d_D (left open by the paper)
    pose_buckets: 6          # footnote 3: six 60° buckets
    align_with_slam: true
    max_model_snapshots: 60
    align_after_snapshots: 4  # re-align a model after this many new snapshots (and when it fills a bucket or is complete)
    max_alignments_per_scan: 1  # models aligned in one scan (0: no limit); the others wait, longest-waiting first
    entropy_bins_m: 0.05
  categorization:
    delta_C: 0.33            # δ_C (§Categorization)
    incomplete_min_buckets: 3  # an incomplete model may join (never found) a category once it fills this many buckets

output:
  map: true
  graph: true
  tracks: true
  reading_labels: true      # labels.npz: each beam's label (-1 no reading, 0 static, 1 dynamic, 2 unlabelled)
  state: true               # state.npz + state.json: what `objectmap run --from` continues or localizes in
  progress: true

live:                        # `objectmap live`: a serial laser through the same pipeline as `run`
  queue_scans: 256           # reader thread -> pipeline; when full the oldest is not processed (it is recorded)
  skip_stale: true           # skip processing (never recording) of scans older than max_lag_s
  max_lag_s: 1.0
  snapshot_period_s: 5.0     # map, trajectory, tracks and scene rewritten atomically this often
  snapshot_in_child: true    # ... by a forked child process, so processing does not wait (Linux)
  fsync_period_s: 0.5        # recording.clf flushed and fsync'd at least this often (<= 1 s)
  read_timeout_s: 0.1
  stall_s: 1.0               # no byte for this long while streaming is a stall
  reconnect_max_s: 2.0       # longest wait between attempts to reopen a vanished port
  stamps: host               # host (receive time) | sensor (sensor clock + estimated offset)

limits:
  memory_budget_mb: 8192.0   # largest array a configuration may imply (search window, grid), checked at start
