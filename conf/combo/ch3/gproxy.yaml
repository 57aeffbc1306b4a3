# @package _global_
# Section 3.2 / Table 3.4: SNGP (population 1000, +,-,x,x^2,x^3,BentGeneral,Logistic3, depth 5,
# 30 features, one epoch of 500 generations, one thread) with the generalised proxy LP
# (3.27), epsilon = -0.001; the policy is derived from P directly (deriver=raw). Training
# samples: the fuzzy grid states (sr_data.counts = B_X, set by the bench).
# Table 3.4's "Local search iterations 500" has no separate knob here (the epoch length is 500).
# No post-run pruning of features (the thesis prunes none; on magman the greedy pruning costs
# minutes per fit).
defaults:
  - override /regressor: sngp
  - override /fitter: gproxy
  - override /deriver: raw
regressor:
  version: v2
  population_size: 1000
  tail_functions: [add, sub, mul, square, cube, bent_general, logistic3]
  max_depth: 5
  max_features: 30
  generations: 500
  epochs: 1
  threads: 1
  prune_tol: null
fitter:
  epsilon: -0.001
sr_data:
  states: grid
  next_all: true
seed: ${replicate}
meta:
  method: gproxy
