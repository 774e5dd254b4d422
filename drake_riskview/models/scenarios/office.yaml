# Drake's own examples/quadrotor/office.urdf (10 x 8 m, walls, a table and a cabinet) with a floor.
name: office
scene:
  kind: office
reference_waypoints: [[-3.5, 1.5], [0.0, 3.0], [3.5, 6.5]]
start_yaw: 0.0
camera: {width: 160, height: 120}
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (as in the other shipped scenes:
  # one view then costs <= 0.25 s at 160x120, scripts/bench.sh nbv)
