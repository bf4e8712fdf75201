# A robot following its guide outdoors with a narrow laser and no odometry,
# as person-following robots run on a campus: an 86° sector, 5.6 m, 10 Hz,
# and a log with nothing but the laser in it.
#
# The guide walks 1.5-2 m ahead along a park path, past a bench, along a
# building and its entrance, across a lawn and back between two hedges, and
# stops four times, for 5 to 9 s (to let someone out of the building, to
# wait on the lawn); the robot takes the guide's path and stops when the
# guide stops.
#
# Little within 5.6 m is solid: a gate, a few posts and lamps, a bench, a
# few tree trunks, and the facade, which comes into reach only along the
# building, 3-4 m off the path (the edge of the 86° cone). Besides the
# guide's legs, most of what the laser returns is foliage: sparse hedges and
# shrubs beside the path and long grass on the verges. A beam into foliage
# is returned by a leaf at a random depth or passes through, so a shrub
# gives a few points that move from scan to scan, and the beams that pass
# see free the cells the next scan's leaves fall in, as with real leaves.
# People pass: one the other way on the path, one out of the building
# across it, a jogger across the lawn, a pair the other way between the
# hedges.
name: outdoor
description: |
  A robot follows a guide who stops now and then through a park (86° laser, 5.6 m, 10 Hz, no odometry): hedges, shrubs and long grass, little solid in reach, people passing.
seed: 5
duration_s: 140

world:
  walls:
    - points_m: [[39.0, 12.0], [39.0, 7.9], [44.0, 7.9], [44.0, 8.9], [47.0, 8.9], [47.0, 7.8], [51.0, 7.7], [51.0, 12.0]]  # the facade, its entrance recessed
  furniture:
    - {name: gate_post_n, centre_m: [4.0, 1.35], radius_m: 0.08}   # the robot starts at a gate: its first scan sees something
    - {name: gate_post_s, centre_m: [4.0, -1.3], radius_m: 0.08}
    - {name: lamp_1, centre_m: [7.5, -1.6], radius_m: 0.07}
    - {name: bench, polygon_m: [[19.6, -2.0], [21.2, -2.0], [21.2, -1.6], [19.6, -1.6]]}
    - {name: tree_1, centre_m: [16.8, -2.6], radius_m: 0.25}
    - {name: tree_2, centre_m: [27.0, 3.7], radius_m: 0.3}
    - {name: tree_3, centre_m: [38.5, 2.0], radius_m: 0.22}
    - {name: bollard_1, centre_m: [44.5, 6.0], radius_m: 0.06}
    - {name: bollard_2, centre_m: [46.5, 6.0], radius_m: 0.06}
    - {name: tree_4, centre_m: [59.5, 2.8], radius_m: 0.28}
    - {name: lamp_2, centre_m: [58.5, -1.0], radius_m: 0.07}
    - {name: tree_5, centre_m: [56.0, -7.6], radius_m: 0.3}
    - {name: tree_6, centre_m: [44.5, -11.5], radius_m: 0.25}
  vegetation:   # sparse at the laser's height: most beams pass through
    - {name: hedge_1, polygon_m: [[5.0, 1.7], [22.5, 2.3], [22.5, 2.9], [5.0, 2.3]], mean_free_path_m: 8}
    - {name: shrub_1, centre_m: [14.5, -1.9], radius_m: 0.4, mean_free_path_m: 14}
    - {name: shrub_2, centre_m: [18.6, -2.0], radius_m: 0.45, mean_free_path_m: 14}
    - {name: shrub_3, centre_m: [22.8, -1.6], radius_m: 0.3, mean_free_path_m: 14}
    - {name: hedge_2, polygon_m: [[24.6, -0.6], [32.6, 2.7], [32.8, 2.1], [24.8, -1.2]], mean_free_path_m: 8}
    - {name: hedge_3, polygon_m: [[34.0, 2.9], [54.0, 2.3], [54.0, 1.7], [34.0, 2.3]], mean_free_path_m: 8}
    - {name: shrub_4, centre_m: [38.0, 5.9], radius_m: 0.35, mean_free_path_m: 14}
    - {name: shrub_5, centre_m: [50.5, 5.9], radius_m: 0.4, mean_free_path_m: 14}
    - {name: shrub_6, centre_m: [62.5, -5.6], radius_m: 0.45, mean_free_path_m: 14}
    - {name: shrub_7, centre_m: [64.0, -3.8], radius_m: 0.4, mean_free_path_m: 14}
    - {name: shrub_8, centre_m: [59.6, -6.2], radius_m: 0.4, mean_free_path_m: 14}
    - {name: hedge_4, polygon_m: [[40.0, -8.0], [50.5, -7.0], [50.5, -6.3], [40.0, -7.3]], mean_free_path_m: 8}
    - {name: hedge_5, polygon_m: [[40.0, -11.5], [51.0, -10.4], [51.0, -11.0], [40.0, -12.1]], mean_free_path_m: 8}
    - {name: long_grass_1, polygon_m: [[2.3, -1.2], [12.0, -0.9], [24.1, -0.3], [24.2, -4.1], [12.2, -4.7], [2.4, -5.0]], mean_free_path_m: 30}
    - {name: long_grass_2, polygon_m: [[32.0, 5.2], [45.0, 5.6], [55.1, 4.4], [55.3, 6.3], [45.1, 7.5], [31.9, 7.1]], mean_free_path_m: 30}
    - {name: long_grass_3, polygon_m: [[55.8, 4.1], [62.6, -3.8], [52.5, -9.5], [54.5, -13.0], [68.8, -4.8], [58.8, 6.7]], mean_free_path_m: 30}
    - {name: long_grass_4, polygon_m: [[52.9, -7.5], [51.9, -7.6], [43.9, -8.4], [37.9, -9.0], [37.6, -6.0], [43.6, -5.4], [51.6, -4.6], [52.6, -4.5]], mean_free_path_m: 30}

laser:
  fov_deg: 86
  beams: 344
  max_range_m: 5.6
  rate_hz: 10
  range_noise_sigma_m: 0.015
  dropout_probability: 0.05
  mixed_pixels: {enabled: true, probability: 0.3, min_jump_m: 0.3}
  mounting: {x_m: 0.15, y_m: 0.0, theta_deg: 0.0}

odometry: {enabled: false}   # the log holds the laser alone

robot:
  start: {x_m: 0.513, y_m: 0.013, theta_deg: 0.4}  # off the grid lattice (see lab.yaml)
  turn_rate_deg_s: 90
  waypoints:   # the guide's path, stopping 1.4 m behind the guide when it stops
    - {x_m: 10.601, y_m: 0.26, speed_mps: 0.75, pause_s: 6.04}
    - {x_m: 12.0, y_m: 0.3, speed_mps: 0.75}
    - {x_m: 24.0, y_m: 0.9, speed_mps: 0.76}
    - {x_m: 32.0, y_m: 4.2, speed_mps: 0.75}
    - {x_m: 43.601, y_m: 4.557, speed_mps: 0.76, pause_s: 5.07}
    - {x_m: 45.0, y_m: 4.6, speed_mps: 0.75}
    - {x_m: 55.0, y_m: 3.4, speed_mps: 0.76}
    - {x_m: 60.081, y_m: -2.444, speed_mps: 0.78, pause_s: 9.15}
    - {x_m: 61.0, y_m: -3.5, speed_mps: 0.75}
    - {x_m: 53.218, y_m: -7.91, speed_mps: 0.81, pause_s: 7.04}
    - {x_m: 52.0, y_m: -8.6, speed_mps: 0.75}
    - {x_m: 45.493, y_m: -9.251, speed_mps: 0.76}

people:
  - name: guide
    appear_s: 0
    speed_mps: 0.75
    leave_s: 140
    path:
      - {x_m: 2.25, y_m: 0.02}
      - {x_m: 12.0, y_m: 0.3, pause_s: 6.0}
      - {x_m: 24.0, y_m: 0.9}
      - {x_m: 32.0, y_m: 4.2}
      - {x_m: 45.0, y_m: 4.6, pause_s: 5.0}
      - {x_m: 55.0, y_m: 3.4}
      - {x_m: 61.0, y_m: -3.5, pause_s: 9.0}
      - {x_m: 52.0, y_m: -8.6, pause_s: 7.0}
      - {x_m: 44.0, y_m: -9.4}
  - name: walker       # the other way along the path, past the guide's first stop
    appear_s: 4.5
    speed_mps: 1.3
    path: [{x_m: 27.0, y_m: 2.1}, {x_m: 13.0, y_m: 1.2}, {x_m: -3.0, y_m: 1.0}]
  - name: visitor      # out of the building, across the path in front of the guide, then the other way
    appear_s: 63
    speed_mps: 1.1
    path: [{x_m: 45.6, y_m: 8.0}, {x_m: 46.2, y_m: 5.3}, {x_m: 46.8, y_m: 3.6}, {x_m: 36.0, y_m: 3.4}]
  - name: jogger       # across the lawn ahead
    appear_s: 87
    speed_mps: 2.6
    path: [{x_m: 65.8, y_m: 3.15}, {x_m: 55.3, y_m: -6.0}]
  - name: pair_left    # two walking side by side the other way along the hedges
    appear_s: 115
    speed_mps: 1.1
    path: [{x_m: 36.0, y_m: -10.9}, {x_m: 47.0, y_m: -10.1}, {x_m: 53.0, y_m: -9.6}, {x_m: 64.0, y_m: -6.8}]
  - name: pair_right
    appear_s: 115
    speed_mps: 1.1
    path: [{x_m: 36.05, y_m: -11.45}, {x_m: 47.05, y_m: -10.65}, {x_m: 53.05, y_m: -10.15}, {x_m: 64.05, y_m: -7.35}]
