# The lab's second session (issue 25): the same lab on another day, the robot on the same route,
# and the objects changed overnight, all there from the first scan. Process it after `lab` with
# `objectmap run ... --from LAB_RUN --initial-pose 0 0 0` (the map frame is the first scan's of `lab`,
# and both sessions start at the same spot) or `--localize`.
#
# - the recycling bin is gone;
# - the small robot stands where the bin stood (moved);
# - the chair is where it was (unchanged);
# - the wheelchair is gone, and a second recycling bin stands where it stood (added).
#
# Without the first session's map the robot has never seen this floor free, so none of these
# objects can be individuated until it moves (the paper's labels); with it, each is individuated
# at first sight and classified by the categories learnt in the first session.
extends: lab
name: lab_session2
description: |
  The lab a day later: a bin gone, the small robot moved, a second bin added; process --from a run of lab.
seed: 2

objects:
  - {name: small_robot, class: small_robot, appear_s: 0, pose: {x_m: -4.5, y_m: -2.3, theta_deg: 110}}
  - {name: chair, class: chair, appear_s: 0, pose: {x_m: 4.6, y_m: -2.6, theta_deg: 15}}
  - {name: bin2, class: recycling_bin, shape: round, appear_s: 0, pose: {x_m: 4.0, y_m: 1.8}}
