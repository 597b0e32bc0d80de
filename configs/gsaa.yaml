# Optimizer settings for `ccmma calibrate` (format ccmma-optimizer v1). Every key is optional in
# a file of your own except format and format_version; unknown keys are errors.
format: ccmma-optimizer
format_version: 1
bounds:                  # the search box: error in [-half width, +half width] for each field
  l_mm: 1.0
  d_mm: 1.0
  alpha_rad: 0.01
  beta_rad: 0.01
  theta_rad: 0.01
gsaa:
  population: 60
  generations: 600        # upper limit; the stopping rule usually ends the run earlier
  cooling: 0.95           # t_{k+1} = cooling * t_k
  initial_temperature: 0.5   # on the log-objective scale (a child 0.5 log-units worse: p = 1/e)
  crossover_floor: 0.5    # Eq. 5 floors: see docs/DESIGN.md for why the paper's form stalls
  mutation_floor: 0.25
  blend_alpha: 0.3
  mutation_scale: 0.6     # Gaussian step with the population's covariance, times this
  mutation_floor_scale: 1.0e-6
  tournament_size: 3      # mates are the best of 3 drawn at random
  elite_gap: 0.5          # copy the best over the worst while the worst is > 0.5 log-units behind
  reheat_rtol: 1.0e-3     # reheat when the best improved by less than this fraction ...
  reheat_generations: 12  # ... over this many generations:
  reheat_scale: 0.005     #   new population around the best, this spread in the unit box,
  reheat_temperature: 0.01  #   and the temperature raised to at least this
  stop_rtol: 1.0e-4       # stop when the best objective improved by less than this fraction
  stop_generations: 30    # ... over this many generations
polish:
  enabled: true           # Levenberg-Marquardt from the GSAA result (--no-polish turns it off)
  max_nfev: 200
  ftol: 1.0e-12
rejection:                # outliers (a needle that slipped out of its hole); --no-reject turns it off
  enabled: true
  k_sigma: 6.0            # exclude |e| > k_sigma * median(|e| of its hole) / 1.5382
  max_fraction: 0.05      # never more than this fraction of the samples
  max_rounds: 3           # fit, exclude, refit ... at most this many times
identifiability:
  tolerance: 0.01         # |R_kk| / |R_00| of the scaled, rigid-projected Jacobian
