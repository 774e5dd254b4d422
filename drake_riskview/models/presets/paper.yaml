# The source paper's experimental values and definitions (its section V), layered over a
# scenario by config.apply_preset (drake-riskview run --preset paper). Every difference from the
# tuned defaults, with its reason, is listed in docs/paper_vs_defaults.md.
mapping:
  depth_weight: 0.5  # ψ of L = L1(C) + ψ L1(D); the paper states ψ in [0, 1) without a value
  prior_views: current  # H_prior over the training views at the current parameters
planning:
  gamma: 0.10  # metres beyond the robot's body ...
  gamma_reference: body  # ... so the safe set is α >= robot.radius + γ
  mask_beta1: 0.2  # metres: r_mask = β₁ exp(−β₂ α)
  mask_beta2: 1.1  # 1 / metres
  mask_shape: ball  # B(z_k, r_mask(z_k)) around each local waypoint at the camera's height
nbv:
  objective: fisher  # the EIG alone, no coverage term
  param_set: full  # all splat parameters: means, log-scales, opacity, colour
  eig_form: paper  # EIG = Σ v (H_new + λ) / (H_prior + λ)
  fisher_lambda: 0.01  # λ of H = diag(JᵀJ) + λI, the same in candidate and prior
  stop_rule: nominal_gain  # stop once a step's EIG gain, in units of the nominal EIG ...
  min_gain: 0.01  # ... falls below 1 %
  solver: gradient  # Riemannian gradient ascent on S¹ from the best of 3 starts, 3 steps: the
  seeds: 2  # paper gives no counts; these are the ones the shipped scenarios set before the
  refine_top: 1  # bracket search became the default (docs/paper_vs_defaults.md)
  max_iterations: 3
