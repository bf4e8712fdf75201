# A 30 m office hallway with door recesses, pilasters and two side corridors
# (the recesses and pilasters are what tells one stretch from the next). The robot
# drives its length, stopping once to let people by; pedestrians walk both
# ways past it, overtake it, pause at the bench, change speed, cross the
# hallway through the side corridors and come out of them: amorphous movers (Modayil & Kuipers,
# §Tracking) against walls that never move.
name: hallway
description: |
  Pedestrians walk past, pause, change speed and cross a 30 m hallway while the robot drives its length.
seed: 1
duration_s: 60

world:
  walls:
    - closed: true
      points_m: [[-15, 1.3], [-13.8, 1.3], [-13.8, 1.65], [-12.8, 1.65], [-12.8, 1.3], [-11.2, 1.3], [-11.2, 1.15],
                 [-10.9, 1.15], [-10.9, 1.3], [-9.5, 1.3], [-9.5, 1.65], [-8.5, 1.65], [-8.5, 1.3], [-6.6, 1.3],
                 [-6.6, 1.15], [-6.3, 1.15], [-6.3, 1.3], [-4.8, 1.3], [-4.8, 1.65], [-3.8, 1.65], [-3.8, 1.3],
                 [-1.8, 1.3], [-1.8, 1.15], [-1.5, 1.15], [-1.5, 1.3], [0.2, 1.3], [0.2, 1.65], [1.2, 1.65],
                 [1.2, 1.3], [3, 1.3], [3, 5], [5, 5], [5, 1.3], [6.8, 1.3], [6.8, 1.15], [7.1, 1.15], [7.1, 1.3],
                 [8.5, 1.3], [8.5, 1.65], [9.5, 1.65], [9.5, 1.3], [11.2, 1.3], [11.2, 1.15], [11.5, 1.15],
                 [11.5, 1.3], [12.8, 1.3], [12.8, 1.65], [13.8, 1.65], [13.8, 1.3], [15, 1.3], [15, -1.3],
                 [13, -1.3], [13, -1.65], [12, -1.65], [12, -1.3], [10.4, -1.3], [10.4, -1.15], [10.1, -1.15],
                 [10.1, -1.3], [8.5, -1.3], [8.5, -1.65], [7.5, -1.65], [7.5, -1.3], [5, -1.3], [5, -5], [3, -5],
                 [3, -1.3], [1.9, -1.3], [1.9, -1.15], [1.6, -1.15], [1.6, -1.3], [-0.6, -1.3], [-0.6, -1.65],
                 [-1.6, -1.65], [-1.6, -1.3], [-2.9, -1.3], [-2.9, -1.15], [-3.2, -1.15], [-3.2, -1.3], [-5.2, -1.3],
                 [-5.2, -1.65], [-6.2, -1.65], [-6.2, -1.3], [-7.7, -1.3], [-7.7, -1.15], [-8, -1.15], [-8, -1.3],
                 [-11.3, -1.3], [-11.3, -1.65], [-12.3, -1.65], [-12.3, -1.3], [-15, -1.3]]
  furniture:
    - {name: bench, polygon_m: [[6.0, -1.28], [7.2, -1.28], [7.2, -0.9], [6.0, -0.9]]}
    - {name: extinguisher, polygon_m: [[-5.2, 1.12], [-4.8, 1.12], [-4.8, 1.28], [-5.2, 1.28]]}
    - {name: plant, centre_m: [-13.2, -0.95], radius_m: 0.22}
    - {name: notice_board, polygon_m: [[9.7, 1.15], [10.9, 1.15], [10.9, 1.28], [9.7, 1.28]]}

# A SICK LMS in its 8 m mode (181 beams over 180°, 15 Hz: the defaults). With
# 30 m, beams that hit the side walls far ahead graze them: the last metres of
# such a beam run through the wall's own grid cells, beyond experimental.grid.free_margin_m,
# so the walls turn transient and 20 % of their readings came out dynamic
# (1.5 % at 8 m). experimental.grid.grazing_margin_max_m stops such a beam short of the wall
# it grazes; at 30 m it takes the dynamic precision from 10.6 % to 20.9 % and
# MOTA from -93 % to 8 %, and experimental.grid.grazing_one_sided, for
# returns whose neighbours hit something else, to 35.6 % and 37.6 %
# (docs/experiments/grazing-margin.md). Walls
# a beam only passes by still turn transient, so 8 m stays.
laser: {max_range_m: 8}

robot:
  start: {x_m: -13.513, y_m: 0.021, theta_deg: 1.7}   # off the grid lattice (see lab.yaml)
  speed_mps: 0.5
  waypoints:
    - {x_m: -2.0, y_m: 0.0, pause_s: 3}
    - {x_m: 12.5, y_m: 0.0}

people:
  - name: ann            # towards the robot, passes it on its left
    appear_s: 0
    speed_mps: 1.3
    path: [{x_m: 14.5, y_m: 0.6}, {x_m: -14.5, y_m: 0.6}]
  - name: bob            # overtakes the robot, then speeds up
    appear_s: 6
    speed_mps: 0.9
    path: [{x_m: -14.5, y_m: -0.65}, {x_m: 2.5, y_m: -0.65, speed_mps: 1.3}, {x_m: 14.5, y_m: -0.65}]
  - name: dan            # stops at the bench for a while, then hurries on
    appear_s: 4
    speed_mps: 1.0
    path: [{x_m: 14.5, y_m: -0.7}, {x_m: 6.6, y_m: -0.7, pause_s: 4, speed_mps: 1.4}, {x_m: -14.5, y_m: -0.7}]
  - name: cyd            # crosses the hallway through the side corridors
    appear_s: 24
    speed_mps: 1.0
    path: [{x_m: 4.0, y_m: 4.6}, {x_m: 4.0, y_m: -4.6}]
  - name: eve            # crosses the other way, meeting cyd's path
    appear_s: 30
    speed_mps: 1.2
    path: [{x_m: 3.6, y_m: -4.6}, {x_m: 3.6, y_m: 0.2, pause_s: 1.5}, {x_m: 4.4, y_m: 4.6}]
  - name: fay            # towards the robot on its left
    appear_s: 33
    speed_mps: 1.2
    path: [{x_m: 14.5, y_m: 0.75}, {x_m: -14.5, y_m: 0.75}]
  - name: gus            # out of the south side corridor just ahead of the robot, hurrying away
    appear_s: 33
    speed_mps: 1.5
    path: [{x_m: 4.0, y_m: -4.6}, {x_m: 4.0, y_m: -0.6}, {x_m: 14.5, y_m: -0.6}]
