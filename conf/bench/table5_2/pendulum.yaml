# @package _global_
# Table 5.2, pendulum swing-up (ESRL): dt 0.02 s, T_sim 3 s, gamma 0.95, reward (5.9);
# trajectory optimisation: >= 1000 train samples in >= 20 trajectories, as many for testing;
# ModeABC: w = 1, 10, 100 (ERRATA), K = 500 support points, omega = -0.1; SNGP: G_max 1500,
# T_max 10; 50 evaluation initial states shared by all models; optimality O_t against the
# trajectory optimiser from every evaluation state. Use with combo=ch5/esrl.
defaults:
  - override /env: pendulum
  - override /env/reward: pendulum_ch5
env:
  dt: 0.02
learner:
  gamma: 0.95
  n_train_samples: 1000
  n_train_trajectories: 20
  n_test_samples: 1000
  n_test_trajectories: 20
fitter:
  base_config:
    support: support
    omega: -0.1
    w1: 1.0
    w2: 10.0
    w3: 100.0
    coef_bound: 1.0  # App. B.2: weights within [-1, 1]
regressor:
  generations: 1500
  threads: 10
deriver:
  # Beyond the thesis (which predicts with forward Euler and takes H from the fit): the exact RK4
  # step, H >= 14 and the path_weight tie-breaker (the RSPD default 0.01). Measured on the 15
  # session-4 models (docs/benchmarks.md, session 5): median / mean O 99.6 / 98.1 % against
  # 97.5 / 93.8 % with Euler and H >= 10 (93.4 / 88.4 % without the tie-breaker). The thesis'
  # setting: deriver.model=euler deriver.min_model_horizon=1 deriver.path_weight=0
  model: rk4
  min_model_horizon: 14
sr_data:
  support: sobol
  n_support: 500
eval:
  t_sim: 3.0
  n_initial_states: 50
  optimality: true
tag: table5_2/pendulum
meta:
  benchmark: pendulum
