# @package _global_
# Section 2.2.4, symbolic-regression smoothing: SNGP fitted by MSE to the fuzzy V (targets
# V^D(x) = r + gamma V(x*), which is V at the fixed point), function set {*, +, -, square,
# cube, tanh}, population 300, head:tail 1:2, at most 16 features of depth <= 7, 3 threads per
# epoch. The thesis runs 50 epochs; the epoch length is not given: 200 generations per thread
# here (50 x 3 x 200 = 30,000 generations). Derivers with this model are the SR-* rows of Table 2.2.
# Measured on 2-DOF (docs/session5/issue4.md), 5 seeds: with 40 generations per thread the MSE to
# V^D was still falling at epoch 50 (238-284) and no fit swung the pendulum up (best SR-Baseline
# P_alg 33.5 %); with 200 it is 160-200 and the best seed gives SR-Baseline P_alg 140.8 %
# (about 2 min per 2-DOF fit instead of 30 s). 1-DOF and Magman were not rerun with 200.
defaults:
  - override /regressor: sngp
  - override /fitter: mse
regressor:
  version: v2
  population_size: 300
  head_ratio: 0.5
  tail_functions: [mul, add, sub, square, cube, tanh]
  head_functions: [mul, add, sub, div, square, cube, tanh]
  max_features: 16
  max_depth: 7
  epochs: 50
  threads: 3
  generations: 200
  # B.2 keeps features whose range over the data is within [1e-5, 1e3]. On the pendulum the
  # velocity spans [-30, 30], so cube(x1) (range 5.4e4) and most products with x1 are refused.
  # Measured on 1-DOF, 4 seeds each: median MSE to V^D 5.3e4 with 1e3, 2.9e4 with 1e6 (V's std
  # is 355). Beyond the thesis: range_max 1e6 for the Table 2.2 fits.
  range_max: 1.0e6
fitter:
  target: value
sr_data:
  states: sobol
  n_states: 2000
seed: ${replicate}
output:
  model_cache_dir: outputs/model_cache
meta:
  sr: true
