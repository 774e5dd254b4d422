# A procedural house, 32 x 32 m (scenes.house_layout): ten rooms around an open 12 x 12 m hall
# (x, y 10-22), 1.2 m doors. The reference path (about 84 m) starts in the south-west room, goes
# north through the west room, crosses the hall west to east, loops through the east and
# north-east rooms, comes back into the hall, crosses it diagonally and ends in the south rooms;
# every other waypoint is a doorway centre.
name: house_large
scene:
  kind: house
  house_size: 32.0
  house_hall: 12.0
  gt_grid_spacing: 0.1  # metres; the 32 m house at 0.05 m would make the ground truth slow
reference_waypoints:
  - [3.0, 3.0]     # start, south-west room
  - [5.0, 10.0]    # door to the west room
  - [5.0, 16.0]
  - [10.0, 16.0]   # door to the hall
  - [16.0, 16.0]   # hall centre
  - [22.0, 16.0]   # door to the east room
  - [27.0, 16.0]
  - [27.0, 22.0]   # door to the north-east room
  - [27.0, 27.0]
  - [22.0, 27.0]   # door to the north rooms
  - [19.0, 27.0]
  - [19.0, 22.0]   # door back into the hall
  - [16.0, 16.0]   # hall centre
  - [13.0, 10.0]   # door to the south rooms
  - [13.0, 5.0]
  - [16.0, 5.0]    # door between the two south rooms
  - [19.0, 5.0]    # goal
start_yaw: 1.3
# Same run-time settings and doorway-compatible safety threshold as the default apartment
# (see default_apartment.yaml for why gamma is just above the robot radius).
camera: {width: 128, height: 96}
planning:
  gamma: 0.27
  waypoint_spacing: 1.0
mapping:
  iterations_per_keyframe: 20
  window: 3
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (one view <= 0.25 s at 160x120)
loop:
  seed_views: 4
  explore_views: 4
