# Goal reaching over the shipped scenes x five seeds: each run that does not reach the goal is
# classified against the ground truth (is there a start-goal path with clearance >=
# experiments.planner_clearance: the safe threshold, and the footprint rule's radius + h/sqrt(2)?). results.json holds goal_rate (goal reached / runs with such a
# path; target 1.0) and false_unreachable (runs stopped unreachable although one exists;
# target 0) per scene; tables.md has the "goals" table. The evaluation skips the image-quality
# and NBV re-scoring parts (see paper.yaml for those). --quick: a smaller camera and no NBV
# (the failure this benchmark guards against showed with NBV on and off alike).
name: goal_rate
seeds: [0, 1, 2, 3, 4]
max_wall_time_per_run: 600.0
scenes:
  - {name: mesh_room, scenario: ../scenarios/mesh_room.yaml}
  - {name: procedural_1, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 1}}"}
  - {name: procedural_2, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 2}}"}
  - {name: tiny_room, scenario: ../scenarios/tiny_room.yaml, overrides: "{planning: {gamma: 0.35}}"}
  - {name: default_apartment, scenario: ../scenarios/default_apartment.yaml}
  - {name: office, scenario: ../scenarios/office.yaml}
eval:
  views_per_radius: 0
  nbv_max_views: 0
  distance_only_astar: false
quick_overrides: >-
  {camera: {width: 80, height: 60}, mapping: {iterations_per_keyframe: 5},
   loop: {seed_views: 3}, nbv: {enabled: false}}
