# Ablation: Re-projecting shape-model snapshots with optimized poses and refining them in a small GTSAM
# graph (experimental.objects.shape.align_with_slam; on by default, and the object stages' main cost).
# Run: objectmap sweep configs/ablations/shape_alignment.yaml --out out/ablations/shape_alignment
#      objectmap sweep report out/ablations/shape_alignment
# $OBJECTMAP_DATA is the folder of the public datasets (README, "Public datasets"; default ~/objectmap_data);
# other relative paths are relative to this file. A missing file stops the sweep and is named.
base:
  config: ../default.yaml
grid:
  experimental.objects.shape.align_with_slam: [true, false]
seeds: [0, 1, 2]                   # simulations and perturbed odometry; plain logs run once
metrics: ["individuation.*", "tracking.*", "categories.*", "slam.ate_rmse_m", "run.snapshots", "run.trackers", "run.categories", "time.ms_per_scan"]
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
