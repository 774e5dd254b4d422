# A 4 x 3 m room with three boxes: fast scenario for tests and CI.
# The reference path cuts close to the crate at (2.0, 1.75) (0.5 x 0.5 m).
name: tiny_room
scene:
  kind: sdf
  file: package://drake_riskview/scenes/tiny_room/tiny_room.sdf
reference_waypoints: [[0.6, 1.0], [2.0, 1.25], [3.4, 1.6]]
start_yaw: 0.0
camera: {width: 160, height: 120}
planning:
  gamma: 0.35  # metres; at the default 0.45 the 1.2 m gap beside the crate is not safe
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (as in the other shipped scenes:
  # one view then costs <= 0.25 s at 160x120, scripts/bench.sh nbv)
