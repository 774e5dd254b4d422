# The capture-policy and objective selection (docs/ablation.md, "Declared before the NBV
# selection sweep"): the seven scenes of the ablation under realistic sensing, the shipped
# preset, every NBV candidate (two objectives x three capture policies) and the two nominal
# baselines that capture the same ways, 5 seeds. The declared rule picks the shipped default
# from claims.md (policy_claims: the primary endpoints and the wall time against the baseline).
name: ablation_policies
seeds: [0, 1, 2, 3, 4]
presets: [default]
variants: [ours, ours_forward, ours_drive, ours_coverage, ours_coverage_forward,
           ours_coverage_drive, nominal, nominal_drive]
max_wall_time_per_run: 420.0
# The defaults before this sweep chose (the EIG alone, one keyframe per local waypoint), pinned so
# that each candidate is the policy its name says.
overrides: >-
  {sensing: {profile: rgbd_realistic}, nbv: {objective: fisher},
   loop: {capture_while_driving: false}}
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
