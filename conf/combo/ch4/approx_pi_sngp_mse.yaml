# @package _global_
# Algorithm 6 (approximate policy iteration) as the learner, issue 5: regressor=sngp and
# fitter=mse inside every iteration on 21x21 sample states of the pendulum (use with
# bench=table4_1/pendulum; the V goes straight to the deriver, no fuzzy V-iteration).
defaults:
  - override /learner: approx_pi
  - override /regressor: null  # the learner fits inside its loop; no second fit after it
  - override /fitter: null
learner:
  regressor: sngp
  regressor_config:
    # Table 4.1 functions and depth; a much smaller budget per iteration than the one-shot fit
    # of combo=ch4/sngp_* (every iteration continues from the previous population, warm start):
    # 300 generations or 25 s, whichever comes first (time-stopped fits are not bit-reproducible)
    version: v2
    population_size: 500
    tail_functions: [add, sub, mul, square, cube, bent_general, logistic3]
    max_depth: 5
    max_features: 30
    generations: 300
    time_budget_s: 25
    epochs: 1
    threads: 1
    log_interval_s: null
    # no pruning of every iteration's model: with ModeABC the greedy elimination costs hundreds
    # of cold LP solves per iteration (minutes on the shared machine)
    prune_tol: null
  max_iterations: 15
  fitter: mse
  fitter_config:
    target: bellman
  states: grid
  counts: [21, 21]  # 441 samples (ModeABC's LP grows with N; Table 4.1 uses 31x31 for one fit)
seed: ${replicate}
meta:
  method: API_SNGP_MSE
