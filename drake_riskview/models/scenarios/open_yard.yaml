# An open walled yard, 30 x 30 m (scenes.yard_boxes): 23 obstacles of eight kinds (pillars,
# crates, pallets, barriers, bins, blocks, curbs; 0.3-2.4 m across, 0.4-2.5 m high) scattered from
# scene.seed on a 6 m lattice, each at least 0.8 m from the lattice's lanes. The reference path
# (about 75 m, 12 segments) tours the yard anti-clockwise and back west through its middle: it
# passes within about 1 m of the obstacles on eight segments, and its segment from (12.5, 18.5)
# to (7, 23.5) runs through a pallet stack, so the local path must go round it.
name: open_yard
scene:
  kind: yard
  seed: 0
  yard_size: 30.0
  yard_pitch: 6.0
  gt_grid_spacing: 0.1  # metres; the 30 m yard at 0.05 m would make the ground truth slow
reference_waypoints:
  - [3.0, 4.5]     # start, south-west
  - [9.0, 3.5]     # past a block
  - [15.5, 6.3]    # between a pallet stack and a crate
  - [20.0, 10.5]   # between a curb and a barrier
  - [26.0, 12.0]   # east, between a bin and a pallet stack
  - [24.0, 18.0]
  - [18.5, 17.5]   # back west through the middle
  - [12.5, 18.5]   # among a pillar, a block, a bin and a pallet stack
  - [7.0, 23.5]    # beyond the pallet stack on the straight line
  - [12.0, 25.0]
  - [18.0, 23.0]
  - [24.0, 26.0]   # past a bin
  - [27.0, 21.0]   # goal, east
start_yaw: 0.0
# Same run-time settings and safety threshold as the other large scene (house_large; see
# default_apartment.yaml for why gamma is just above the robot radius).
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
