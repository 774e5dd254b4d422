# The ruler's sweep (docs/ablation.md, "Declared before the realistic-sensing sweep"): the seven
# scenes of the ablation under realistic sensing (sensing.profile rgbd_realistic: depth noise,
# missing depth, quantisation, RGB noise, odometry drift; the job seed drives every noise source),
# both presets, the NBV against nominal heading with 10 seeds each and two other view rules with
# 3. Primary endpoints (ours - nominal, paired per seed): gt_surface_missed_frac,
# gt_false_safe_rate, gt_alpha_mae_m; Holm over each claim's cells (claims.md).
name: ablation_realistic
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
presets: [default, paper]
variants: [ours, nominal, random, sweep36]
variant_seeds: {random: 3, sweep36: 3}
max_wall_time_per_run: 420.0
# After the closed loops: each seed's ours/nominal pair scored on each other's map and replayed
# with the other's yaw rule (where it drove vs where it looked; docs/ablation.md, "The diagnosis").
diagnosis: true
overrides: "{sensing: {profile: rgbd_realistic}}"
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
