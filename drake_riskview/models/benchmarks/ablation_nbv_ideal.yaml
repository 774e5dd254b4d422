# The ideal-sensing twin of ablation_nbv (docs/ablation.md): the shipped NBV against nominal
# heading, 10 seeds each, without the sensing override, under the shipped preset and
# paper_scaled (under `paper` the mask is empty and ours equals nominal run for run), so the
# effect of the sensor and odometry noise on the endpoints is visible.
name: ablation_nbv_ideal
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
presets: [default, paper_scaled]
variants: [ours, nominal]
max_wall_time_per_run: 420.0
diagnosis: true  # cross-map scoring and the two replays of each ours/nominal pair
diagnosis_seeds: 5  # of the first 5 seeds: the diagnosis explains, the 10 seeds decide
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
