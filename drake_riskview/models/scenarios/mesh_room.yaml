# Any triangle-mesh file as a scene: a 6 x 5 m room with pillars stored as a PLY without normals
# (the loader repairs it through trimesh into a cached OBJ). Pose [x y z roll pitch yaw] and scale.
name: mesh_room
scene:
  kind: mesh
  file: package://drake_riskview/scenes/mesh_room/room.ply
  mesh_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  mesh_scale: 1.0
reference_waypoints: [[0.8, 0.8], [2.6, 2.0], [5.2, 4.2]]
start_yaw: 0.0
camera: {width: 160, height: 120}
nbv:
  min_step: 0.02  # radians: the NBV yaw is refined no finer (as in the other shipped scenes:
  # one view then costs <= 0.25 s at 160x120, scripts/bench.sh nbv)
