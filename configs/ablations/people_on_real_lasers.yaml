# Ablation (issue 13): the switches for people on real lasers, one at a time against the paper's
# behaviour (row 0: every switch off), then all together, then the shipped
# defaults (row 10), then the paper + moving_min_straightness (row 11), then the paper + the
# grazing margin (row 12), then the paper + the grazing margin with its one-sided triples (row 13).
#   experimental.grid.rim_rule / experimental.grid.rim_width_m           footnote 1's rim: simultaneous (paper), ever_free, permanent_only
#   experimental.objects.individuation.pose_aware           no dynamic evidence from scans whose SLAM pose is not CONSTRAINED
#   experimental.objects.tracking.displaced_both_ways       moving needs the old snapshot unexplained by the new one too
#   experimental.objects.tracking.mover_min_moving_frames   consecutive moving verdicts before a tracker is a mover
#   experimental.objects.tracking.mover_min_travel_m        distance from its start before a tracker is a mover
#   experimental.objects.tracking.mover_missing_frames_tolerated, movers_survive_merges   a mover's track through
#                                              missed frames, merges and leg splits
#   experimental.objects.tracking.mover_filter              the bootstrap-learned mover filter
#   experimental.objects.tracking.moving_min_straightness   moving needs a nearly straight path over the window (jitter is not)
#   experimental.grid.grazing_margin_max_m                  a grazing beam's free part stops free_margin_m short of the wall, not the return
#   experimental.grid.grazing_one_sided                     ... also for a return whose neighbours are not both on its wall
# Run: objectmap sweep configs/ablations/people_on_real_lasers.yaml --out out/ablations/people
#      objectmap sweep report out/ablations/people
# The annotated bag ships zipped, which a sweep cannot read; score it per row as the benchmark does:
#   unzip $OBJECTMAP_DATA/rosbag/general_tracking_moving_1.bag.zip -d out
#   objectmap run out/general_tracking_moving_1.bag --out out/m1 --set KEY=VALUE ...
#   objectmap eval mot out/m1 --bag out/general_tracking_moving_1.bag --sector -80 12
# $OBJECTMAP_DATA is the folder of the public datasets (README, "Public datasets"; default ~/objectmap_data);
# other relative paths are relative to this file. A missing file stops the sweep and is named.
base:
  config: ../default.yaml
zip:
  experimental.grid.rim_rule:                                   [simultaneous, simultaneous, ever_free, permanent_only, simultaneous, simultaneous, simultaneous, simultaneous, simultaneous, ever_free, simultaneous, simultaneous, simultaneous, simultaneous]
  experimental.objects.individuation.pose_aware:                [false, true, false, false, false, false, false, false, false, true, false, false, false, false]
  experimental.objects.tracking.displaced_both_ways:            [false, false, false, false, true, false, false, false, false, true, true, false, false, false]
  experimental.objects.tracking.mover_min_moving_frames:        [1, 1, 1, 1, 1, 4, 1, 1, 1, 4, 2, 1, 1, 1]
  experimental.objects.tracking.mover_min_travel_m:             [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0]
  experimental.objects.tracking.mover_missing_frames_tolerated: [null, null, null, null, null, null, null, 3, null, 3, 3, null, null, null]
  experimental.objects.tracking.movers_survive_merges:          [false, false, false, false, false, false, false, true, false, true, true, false, false, false]
  experimental.objects.tracking.mover_filter:                   [false, false, false, false, false, false, false, false, true, true, true, false, false, false]
  experimental.grid.grazing_margin_max_m:                       [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 3.0, 3.0]
  experimental.grid.grazing_one_sided:                          [false, false, false, false, false, false, false, false, false, false, true, false, false, true]
  experimental.objects.tracking.moving_min_straightness:        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6, 0.0, 0.0]
seeds: [0]
metrics: ["individuation.*", "tracking.*", "categories.purity", "run.readings_dynamic_fraction", "run.trackers"]
datasets:
  - {name: lab, scenario: lab}
  - {name: follow, scenario: follow, overrides: [slam.use_odometry=false]}
  - {name: hallway, scenario: hallway}
  - {name: crowd, scenario: crowd}
  - {name: long_loop, scenario: long_loop}
  - name: mit-csail                # walls: the dynamic fraction must stay small
    log: $OBJECTMAP_DATA/carmen/mit-csail.clf
  - name: leg-tracker-stationary
    log: $OBJECTMAP_DATA/rosbag/leg_tracker_demo_stationary.bag
