# @package _global_
# Table 5.6, drone strike (ESRL): goal [1, 1, 0, 0, ..., 0], dt 0.01 s, T_sim 3 s, gamma 0.95,
# reward (5.11); trajectory optimisation (the garbled table read as): >= 1500 train samples in
# >= 15 trajectories, >= 5000 test samples in >= 30 trajectories; ModeABC: K = 1000,
# omega = -0.1; SNGP: G_max 2000, T_max 10; RSPD predicts with forward Euler as in the thesis
# (deriver.model=rk4 is the exact-step variant); 50 evaluation initial states. Use with
# combo=ch5/esrl.
defaults:
  - override /env: drone
  - override /env/reward: drone_ch5
env:
  dt: 0.01
learner:
  gamma: 0.95
  n_train_samples: 1500
  n_train_trajectories: 15
  n_test_samples: 5000
  n_test_trajectories: 30
fitter:
  base_config:
    support: support
    omega: -0.1
    w1: 1.0
    w2: 10.0
    w3: 100.0
regressor:
  generations: 2000
  threads: 10
deriver:
  model: euler
sr_data:
  support: sobol
  n_support: 1000
eval:
  t_sim: 3.0
  n_initial_states: 50
  optimality: true
tag: table5_6/drone
meta:
  benchmark: drone
