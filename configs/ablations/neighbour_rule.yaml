# Ablation: Footnote 1: a cell turns transient only if its 8 neighbours are unoccupied too (on by default).
# Run: objectmap sweep configs/ablations/neighbour_rule.yaml --out out/ablations/neighbour_rule
#      objectmap sweep report out/ablations/neighbour_rule
# $OBJECTMAP_DATA is the folder of the public datasets (README, "Public datasets"; default ~/objectmap_data);
# other relative paths are relative to this file. A missing file stops the sweep and is named.
base:
  config: ../default.yaml
grid:
  experimental.grid.neighbour_rule: [true, false]
seeds: [0, 1, 2]                   # simulations and perturbed odometry; plain logs run once
metrics: ["slam.*", "individuation.*", "tracking.mota", "run.keyframes", "run.loop_closures", "run.matches_failed", "run.readings_dynamic_fraction", "time.*"]
datasets:
  # Simulated (objectmap.sim built-ins), scored by objectmap.eval.all against their ground truth;
  # simulated once per seed into DIR/datasets/<name>-<seed>/.
  - {name: hallway, scenario: hallway}
  - {name: lab, scenario: lab}
  - {name: crowd, scenario: crowd}
  - {name: long_loop, scenario: long_loop}
  # Real logs under $OBJECTMAP_DATA (the README says what each is and where it comes from).
  - name: mit-csail                # raw odometry; Kümmerle et al. 2009 relations
    log: $OBJECTMAP_DATA/carmen/mit-csail.clf
    relations: $OBJECTMAP_DATA/carmen/mit-csail.relations
  - name: intel                    # people walk through this lab; GMapping-corrected, so drifting
    log: $OBJECTMAP_DATA/carmen/intel-corrected.log.gz   # odometry is made from its poses (per seed) and
    perturb_odometry: true         # the poses become the ATE/RPE reference
    skip_bad_lines: true           # 4 scans stamped out of order
  - name: leg-tracker-stationary   # a stationary laser, people walking past (no ground truth: counts only)
    log: $OBJECTMAP_DATA/rosbag/leg_tracker_demo_stationary.bag
  - name: aces
    log: $OBJECTMAP_DATA/carmen/aces-corrected.log.gz
    perturb_odometry: true
    overrides: [sensor.max_range_m=50.0]   # as bench/run.py reads ACES
  - name: csail-corrected
    log: $OBJECTMAP_DATA/carmen/csail-corrected.log.gz
    perturb_odometry: true
  - name: freiburg-079
    log: $OBJECTMAP_DATA/carmen/freiburg-079-corrected.log.gz
    perturb_odometry: true
