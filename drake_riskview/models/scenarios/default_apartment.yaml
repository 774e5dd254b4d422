# The embedded default apartment (10 x 8 m): living room (x 0-6, y 0-5), kitchen (x 6-10, y 0-5),
# bedroom (y 5-8), 1 m doorways at (6, 2-3), (2-3, 5) and (7.5-8.5, 5).
# The reference path grazes the table and the kitchen counter, and waypoint 3 (8.6, 2.6) lies
# INSIDE the kitchen island, so safe refinement needs a proxy subgoal there.
name: default_apartment
scene:
  kind: apartment
reference_waypoints:
  - [1.0, 1.0]     # start, living room
  - [3.0, 2.75]    # just south of the table
  - [6.0, 2.5]     # kitchen doorway
  - [8.6, 2.6]     # inside the kitchen island
  - [8.0, 5.0]     # bedroom doorway
  - [8.8, 6.3]     # goal, bedroom, in front of the desk
start_yaw: 0.5
# Run-time budget (<= 10 min on 2 cores, aim 3): fewer, cheaper keyframes and NBV solves.
camera: {width: 128, height: 96}
planning:
  # metres: just above the robot radius (0.25). The doorways are 1 m wide and the mapped splats
  # have sigma ~0.1 m, so the AV@R (k(0.05) = 2.06 sigmas) at a doorway's centre is only ~0.3 m:
  # at the default 0.45 (or 0.35) every doorway is closed.
  gamma: 0.27
  waypoint_spacing: 1.0  # metres between local waypoints (one NBV + keyframe each)
mapping:
  iterations_per_keyframe: 20
  window: 3
risk:
  alpha_cap: 3.0  # metres; far above gamma, bounds the risk-field search
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (one view <= 0.25 s at 160x120)
loop:
  seed_views: 4
  explore_views: 4
