# Outdoors with a narrow laser and no odometry worth the name: a robot follows
# its guide around a tree-lined walkway past a building and a garden wall, as
# a person-following robot does on a campus (issue "SLAM on logs it has never
# seen": about 90°, 5.6 m, 10 Hz, sparse trees and walls).
#
# Most of what the laser sees is tree trunks, 0.1-0.35 m round, 2-4 m to
# either side and a few metres apart: a handful of arcs per scan, and open
# space beyond. A facade and a garden wall come into reach on two legs of the
# loop. A second person walks the other way along the walkway. The loop
# closes where it began.
#
# Run it as the real robots would, without odometry:
#   objectmap simulate outdoor --out out/sim/outdoor
#   objectmap run out/sim/outdoor/log.clf --out out/outdoor --set slam.use_odometry=false
name: outdoor
description: |
  A robot follows its guide around a tree-lined walkway outdoors (86° laser, 5.6 m, 10 Hz), past a facade and a garden wall; the loop closes where it began.
seed: 5
duration_s: 140

world:
  walls:
    - points_m: [[-2, 10.5], [16, 12.0], [16, 13.5], [36, 13.5], [36, 11.0]]   # the building's facade, with a recess
    - points_m: [[43, -10.0], [56, -10.0], [56, -6.0]]                           # a garden wall
    - points_m: [[55.5, 1.0], [55.5, 9.0]]                                       # a fence at the east end
  furniture:
    - {name: gate_post_1, centre_m: [4.6, -1.8], radius_m: 0.15}   # the robot starts at a gate: its first scan sees something
    - {name: gate_post_2, centre_m: [4.6, 1.9], radius_m: 0.15}
    - {name: tree_00, centre_m: [2.72, -2.72], radius_m: 0.27}
    - {name: tree_01, centre_m: [5.75, -3.01], radius_m: 0.22}
    - {name: tree_02, centre_m: [10.55, -2.4], radius_m: 0.26}
    - {name: tree_03, centre_m: [16.01, -2.27], radius_m: 0.19}
    - {name: tree_04, centre_m: [15.42, 2.43], radius_m: 0.19}
    - {name: tree_05, centre_m: [20.42, -2.49], radius_m: 0.27}
    - {name: tree_06, centre_m: [20.39, 2.8], radius_m: 0.13}
    - {name: tree_07, centre_m: [23.62, -2.53], radius_m: 0.22}
    - {name: tree_08, centre_m: [23.54, 2.7], radius_m: 0.22}
    - {name: tree_09, centre_m: [27.23, -3.47], radius_m: 0.18}
    - {name: tree_10, centre_m: [27.09, 3.12], radius_m: 0.32}
    - {name: tree_11, centre_m: [31.92, -2.66], radius_m: 0.15}
    - {name: tree_12, centre_m: [31.74, 2.87], radius_m: 0.15}
    - {name: tree_13, centre_m: [35.64, -2.26], radius_m: 0.3}
    - {name: tree_14, centre_m: [35.81, 3.12], radius_m: 0.19}
    - {name: tree_15, centre_m: [39.82, -3.3], radius_m: 0.22}
    - {name: tree_16, centre_m: [42.6, 2.92], radius_m: 0.23}
    - {name: tree_17, centre_m: [44.26, -4.11], radius_m: 0.27}
    - {name: tree_18, centre_m: [46.61, 1.54], radius_m: 0.19}
    - {name: tree_19, centre_m: [46.85, -6.42], radius_m: 0.23}
    - {name: tree_20, centre_m: [52.21, -3.0], radius_m: 0.21}
    - {name: tree_21, centre_m: [53.87, 1.1], radius_m: 0.32}
    - {name: tree_22, centre_m: [48.91, 9.78], radius_m: 0.16}
    - {name: tree_23, centre_m: [44.56, 8.88], radius_m: 0.22}
    - {name: tree_24, centre_m: [44.74, 3.47], radius_m: 0.34}
    - {name: tree_25, centre_m: [40.7, 9.5], radius_m: 0.28}
    - {name: tree_26, centre_m: [40.66, 4.19], radius_m: 0.3}
    - {name: tree_27, centre_m: [35.8, 10.19], radius_m: 0.21}
    - {name: tree_28, centre_m: [35.7, 4.35], radius_m: 0.13}
    - {name: tree_29, centre_m: [32.44, 9.4], radius_m: 0.2}
    - {name: tree_30, centre_m: [32.06, 4.59], radius_m: 0.15}
    - {name: tree_31, centre_m: [28.35, 9.67], radius_m: 0.32}
    - {name: tree_32, centre_m: [29.04, 3.73], radius_m: 0.18}
    - {name: tree_33, centre_m: [24.75, 9.3], radius_m: 0.32}
    - {name: tree_34, centre_m: [25.68, 2.76], radius_m: 0.23}
    - {name: tree_35, centre_m: [21.81, 8.57], radius_m: 0.18}
    - {name: tree_36, centre_m: [22.25, 2.71], radius_m: 0.13}
    - {name: tree_37, centre_m: [16.71, 8.76], radius_m: 0.24}
    - {name: tree_38, centre_m: [17.54, 3.5], radius_m: 0.35}
    - {name: tree_39, centre_m: [12.07, 8.56], radius_m: 0.2}
    - {name: tree_40, centre_m: [13.05, 2.8], radius_m: 0.24}
    - {name: tree_41, centre_m: [7.48, 6.78], radius_m: 0.31}
    - {name: tree_42, centre_m: [3.21, 4.88], radius_m: 0.24}
    - {name: bench_1, polygon_m: [[20.0, -2.6], [21.6, -2.6], [21.6, -2.2], [20.0, -2.2]]}
    - {name: bin_1, centre_m: [33.0, 2.4], radius_m: 0.25}
    - {name: lamp_1, centre_m: [46.0, 0.9], radius_m: 0.08}

laser:
  fov_deg: 86
  beams: 344
  max_range_m: 5.6
  rate_hz: 10
  range_noise_sigma_m: 0.015
  dropout_probability: 0.05
  mixed_pixels: {enabled: true, probability: 0.3, min_jump_m: 0.3}
  mounting: {x_m: 0.15, y_m: 0.0, theta_deg: 0.0}

odometry:
  sigma_xy_m_per_m: 0.05
  sigma_theta_deg_per_rad: 5.0
  sigma_theta_deg_per_m: 2.0
  scale_bias: 0.05
  theta_bias_deg_per_m: 1.5

robot:
  start: {x_m: 0.513, y_m: 0.013, theta_deg: 0.4}  # off the grid lattice (see lab.yaml)
  speed_mps: 0.8
  turn_rate_deg_s: 40
  waypoints:
    - {x_m: 40, y_m: 0}
    - {x_m: 50, y_m: -4}
    - {x_m: 50, y_m: 6}
    - {x_m: 30, y_m: 7}
    - {x_m: 10, y_m: 5}
    - {x_m: 2, y_m: 0}

people:
  - name: guide
    appear_s: 0
    speed_mps: 0.8
    path:
      - {x_m: 2.0, y_m: 0.0}
      - {x_m: 40, y_m: 0}
      - {x_m: 50, y_m: -4}
      - {x_m: 50, y_m: 6}
      - {x_m: 30, y_m: 7}
      - {x_m: 10, y_m: 5}
      - {x_m: 2, y_m: 0}
      - {x_m: 4.0, y_m: 1.2}
    leave_s: 140
  - name: walker
    appear_s: 10
    speed_mps: 1.1
    path:
      - {x_m: 44.0, y_m: -2.6}
      - {x_m: 40.0, y_m: -0.7}
      - {x_m: 5.0, y_m: -0.7}
    leave_s: 60
