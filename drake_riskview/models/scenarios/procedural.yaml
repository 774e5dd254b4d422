# A procedurally generated apartment (rooms, 1 m doors, furniture) from scene.seed; sweeps change the
# seed. The reference is only start -> goal across the apartment, so the robot has to find its way
# through unknown rooms by frontier exploration (no proxy subgoal exists until the goal region is
# seen): δ and the region grow over max_explore_retries retries without progress towards the waypoint.
name: procedural
scene:
  kind: procedural
  seed: 3
  procedural_size: [10.0, 8.0]
  procedural_rooms: 4
reference_waypoints: [[0.6, 0.6], [9.4, 7.4]]
start_yaw: 0.0
# Same run-time budget and doorway-compatible safety threshold as the default apartment
# (see default_apartment.yaml for why gamma is just above the robot radius).
camera: {width: 128, height: 96}
planning:
  gamma: 0.27
  waypoint_spacing: 1.0
  max_explore_retries: 8
mapping:
  iterations_per_keyframe: 6
  window: 3
risk:
  alpha_cap: 3.0
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (one view <= 0.25 s at 160x120)
loop:
  seed_views: 4
  explore_views: 4
