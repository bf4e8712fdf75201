# A robot following a walking person with a narrow laser, like the leg_tracker
# benchmark's general_tracking_moving_* bags (Leigh et al. 2015), where the
# benchmark scores a 92° sector (-80..12°) of a 270° laser with 5.6 m of useful
# range on a wheelchair that follows its guide.
#
# The guide walks down a 2.4 m corridor into a room and the robot follows about
# 1.5 m behind. Two people stand and talk in the corridor (they shift their
# weight: a few centimetres every few seconds) and a third pair in the room;
# the guide stops to talk to them. Small clutter (bins, plant pots, a coat
# stand, chair legs) sits 4-9 m ahead of the robot, at the edge of the laser's
# reach, where a few returns jitter. The laser is 90° wide, 5.6 m, 7.5 Hz, and
# a fifth of its beams return nothing (dark clothes, the floor), as on the
# real bags.
#
# The real bags have no useful odometry for this purpose; run this log
# without it:  objectmap run out/sim/follow/log.clf --set slam.use_odometry=false
name: follow
description: |
  A robot follows a walking guide down a corridor into a room with a narrow 5.6 m laser; people stand and talk; clutter at 4-9 m.
seed: 3
duration_s: 60

world:
  walls:
    # door recesses every 3 m, as real corridors have: without them a 2.4 m corridor seen 5.6 m deep
    # constrains nothing along its axis, and SLAM without odometry has nothing to hold on to
    - points_m: [[-3, -1.2], [1, -1.2], [1, -1.45], [1.9, -1.45], [1.9, -1.2], [4, -1.2], [4, -1.45], [4.9, -1.45], [4.9, -1.2], [7, -1.2], [7, -1.45], [7.9, -1.45], [7.9, -1.2], [10, -1.2], [10, -1.45], [10.9, -1.45], [10.9, -1.2], [13, -1.2], [13, -1.45], [13.9, -1.45], [13.9, -1.2], [16, -1.2], [16, -1.45], [16.9, -1.45], [16.9, -1.2], [18, -1.2], [18, -5], [30, -5], [30, 5], [18, 5], [18, 1.2], [15.4, 1.2], [15.4, 1.45], [14.5, 1.45], [14.5, 1.2], [12.4, 1.2], [12.4, 1.45], [11.5, 1.45], [11.5, 1.2], [9.4, 1.2], [9.4, 1.45], [8.5, 1.45], [8.5, 1.2], [6.4, 1.2], [6.4, 1.45], [5.5, 1.45], [5.5, 1.2], [3.4, 1.2], [3.4, 1.45], [2.5, 1.45], [2.5, 1.2], [0.4, 1.2], [0.4, 1.45], [-0.5, 1.45], [-0.5, 1.2], [-3, 1.2], [-3, -1.2]]
  furniture:
    - {name: alcove_bin, centre_m: [9.0, -1.0], radius_m: 0.15}
    - {name: coat_stand, centre_m: [14.2, 1.0], radius_m: 0.12}
    - {name: plant_1, centre_m: [22.5, -3.6], radius_m: 0.2}
    - {name: plant_2, centre_m: [26.0, 3.9], radius_m: 0.22}
    - {name: chair_leg_1, centre_m: [27.0, -1.0], radius_m: 0.03}
    - {name: chair_leg_2, centre_m: [27.4, -1.0], radius_m: 0.03}
    - {name: chair_leg_3, centre_m: [27.0, -0.6], radius_m: 0.03}
    - {name: chair_leg_4, centre_m: [27.4, -0.6], radius_m: 0.03}
    - {name: bin_room, centre_m: [29.4, 2.6], radius_m: 0.18}
    - {name: table, polygon_m: [[24.0, -4.9], [26.0, -4.9], [26.0, -4.1], [24.0, -4.1]]}

laser:
  fov_deg: 90
  beams: 256
  max_range_m: 5.6
  rate_hz: 7.5
  range_noise_sigma_m: 0.015
  dropout_probability: 0.2
  mixed_pixels: {enabled: true, probability: 0.3, min_jump_m: 0.3}
  mounting: {x_m: 0.15, y_m: 0.0, theta_deg: 0.0}

odometry:
  sigma_xy_m_per_m: 0.03
  sigma_theta_deg_per_rad: 3.0
  sigma_theta_deg_per_m: 1.0
  scale_bias: 0.03
  theta_bias_deg_per_m: 0.5

robot:
  start: {x_m: -1.487, y_m: 0.013, theta_deg: 0.4}  # off the grid lattice (see lab.yaml)
  speed_mps: 0.8
  turn_rate_deg_s: 45
  waypoints:
    - {kind: pause, duration_s: 0.5}
    - {x_m: 6.5, y_m: 0.0, pause_s: 4}        # the guide talks to the corridor pair
    - {x_m: 18.5, y_m: 0.0}
    - {x_m: 22.0, y_m: 1.2, pause_s: 8}       # the guide talks to the room pair
    - {x_m: 25.0, y_m: 0.0}

people:
  - name: guide
    appear_s: 0
    speed_mps: 0.8
    path:
      - {x_m: 0.0, y_m: 0.0}
      - {x_m: 8.0, y_m: 0.1, pause_s: 4}
      - {x_m: 20.0, y_m: 0.1}
      - {x_m: 23.5, y_m: 1.6, pause_s: 8}
      - {x_m: 26.5, y_m: 0.2}
    leave_s: 60
  - name: corridor_a
    appear_s: 0
    speed_mps: 0.3
    path:
      - {x_m: 9.0, y_m: 0.9, pause_s: 5}
      - {x_m: 9.05, y_m: 0.85, pause_s: 6}
      - {x_m: 9.0, y_m: 0.95, pause_s: 60}
    leave_s: 60
  - name: corridor_b
    appear_s: 0
    speed_mps: 0.3
    path:
      - {x_m: 9.7, y_m: 0.7, pause_s: 7}
      - {x_m: 9.65, y_m: 0.75, pause_s: 5}
      - {x_m: 9.7, y_m: 0.7, pause_s: 60}
    leave_s: 60
  - name: room_a
    appear_s: 0
    speed_mps: 0.3
    path:
      - {x_m: 24.6, y_m: 2.5, pause_s: 9}
      - {x_m: 24.55, y_m: 2.45, pause_s: 60}
    leave_s: 60
  - name: room_b
    appear_s: 20
    speed_mps: 0.9
    path:
      - {x_m: 28.5, y_m: -3.0}
      - {x_m: 25.2, y_m: 1.9, pause_s: 60}
    leave_s: 60
