# ablation_realistic.yaml's twin under ideal sensing (exact depth, exact poses): the same scenes,
# presets, variants and seeds, so that the effect of realistic sensing on every claim is visible
# (docs/ablation.md).
name: ablation_ideal
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
presets: [default, paper]
variants: [ours, nominal, random, sweep36]
variant_seeds: {random: 3, sweep36: 3}
max_wall_time_per_run: 420.0
# After the closed loops: each seed's ours/nominal pair scored on each other's map and replayed
# with the other's yaw rule (where it drove vs where it looked; docs/ablation.md, "The diagnosis").
diagnosis: true
scenes:
  - {name: default_apartment, scenario: ../scenarios/default_apartment.yaml}
  - {name: office, scenario: ../scenarios/office.yaml}
  - {name: procedural_1, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 1}}"}
  - {name: procedural_2, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 2}}"}
  - {name: mesh_room, scenario: ../scenarios/mesh_room.yaml}
  - {name: tiny_room, scenario: ../scenarios/tiny_room.yaml, overrides: "{planning: {gamma: 0.35}}"}
  - {name: house_large, scenario: ../scenarios/house_large.yaml}
eval:
  corridor_radii: [1.0, 2.0, 3.0]
  views_per_radius: 6
  nbv_max_views: 0  # the closed-loop variants replace the re-scoring on the final map
quick_scenes: [tiny_room, mesh_room]
quick_overrides: >-
  {camera: {width: 80, height: 60}, mapping: {iterations_per_keyframe: 5},
   loop: {seed_views: 3, max_wall_time: 120.0},
   nbv: {seeds: 1, refine_top: 1, max_iterations: 2}}
quick_eval: "{views_per_radius: 8, lpips: false}"
