# The result sweep of the NBV (docs/ablation.md, "Declared before the NBV selection sweep" and
# "Declared before the realistic-sensing sweep"): the shipped NBV (ours, the default since the
# selection sweep, "The selection") against nominal heading under realistic sensing, 10 seeds each, in the
# seven scenes of the ablation and open_yard, under the three presets; random yaw and the
# 36-bin sweep with 3 seeds.
name: ablation_nbv
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
# Jobs run preset by preset in this order: the shipped preset's cells are complete first.
presets: [default, paper_scaled, paper]
variants: [ours, nominal, random, sweep36]
variant_seeds: {random: 3, sweep36: 3}
max_wall_time_per_run: 420.0
diagnosis: true  # cross-map scoring and the two replays of each ours/nominal pair
diagnosis_seeds: 5  # of the first 5 seeds: the diagnosis explains, the 10 seeds decide
overrides: "{sensing: {profile: rgbd_realistic}}"
scenes:
  - {name: default_apartment, scenario: ../scenarios/default_apartment.yaml}
  - {name: office, scenario: ../scenarios/office.yaml}
  - {name: procedural_1, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 1}}"}
  - {name: procedural_2, scenario: ../scenarios/procedural.yaml, overrides: "{scene: {seed: 2}}"}
  - {name: mesh_room, scenario: ../scenarios/mesh_room.yaml}
  - {name: tiny_room, scenario: ../scenarios/tiny_room.yaml, overrides: "{planning: {gamma: 0.35}}"}
  - {name: house_large, scenario: ../scenarios/house_large.yaml}
  - {name: open_yard, scenario: ../scenarios/open_yard.yaml}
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
