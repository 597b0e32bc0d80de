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
gsaa:                    # derivative-free genetic simulated annealing; docs/DESIGN.md explains each key
  population: 6           # first run's population: population + floor(population_log * ln n), n free parameters
  population_log: 3.0
  population_growth: 2.0  # each restart multiplies the population by this (IPOP)
  restarts: 8             # at most this many restarts after the first run
  generations: 5000       # upper limit over all runs; the stopping rule usually ends the search earlier
  cooling: 0.95           # t_{k+1} = cooling * t_k, reset to initial_temperature at every restart
  initial_temperature: 0.5   # on the log-objective scale (a child 0.5 log-units worse: p = 1/e)
  crossover_floor: 0.9    # Eq. 5 floors (on rank fitness): see docs/DESIGN.md for why the paper's form stalls
  mutation_floor: 1.0
  blend_alpha: 0.3        # crossover without mutation: blend toward the recombinant, extended by this
  initial_step: 0.3       # mutation step sigma at the start of a run, in the unit box
  stop_rtol: 1.0e-6       # a run ends when its best improved by less than this fraction over
  stop_generations: 10    # ... this many generations + stop_per_dimension * n / population,
  stop_per_dimension: 30.0
  stop_spread: 1.0        # ... and the median child is within (1 + this) times the best,
  stop_rtol_median: 0.01  # ... or when the median child improved by less than this over 4 times as many,
  stop_tolx: 1.0e-12      # ... or when the step is below this fraction of the box
  confirm_rtol: 1.0e-3    # the search ends when a run ends within this fraction of the best earlier run
  handoff_step: 0.05      # with a polish to follow, the search ends once its step is below this fraction of the box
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
