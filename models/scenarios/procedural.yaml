# A procedurally generated apartment (rooms, doors, furniture) from scene.seed; sweeps change the seed.
name: procedural
scene:
  kind: procedural
  seed: 3
  procedural_size: [10.0, 8.0]
  procedural_rooms: 4
reference_waypoints: [[0.6, 0.6], [9.4, 7.4]]
start_yaw: 0.0
camera: {width: 160, height: 120}
