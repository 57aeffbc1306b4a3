# @package _global_
# Table 4.1, pendulum swing-up: Ts = 0.02 s, T_sim = 3 s, 11 actions in [-2, 2], gamma 0.95,
# eps 1e-4, reward (4.19), 100 initial states. The fuzzy V-iteration grid is not given in
# Table 4.1; 61x61 (the BF sample grid) is used for the near-optimal V^D. SR samples: 31x31
# (SNGP) or 61x61 (BFs), set by the combo.
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: pendulum
  - override /env/reward: pendulum_ch4
env:
  dt: 0.02
learner:
  counts: [61, 61]
  actions: [[-2.0, -1.6, -1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2, 1.6, 2.0]]
  gamma: 0.95
  epsilon: 1.0e-4
deriver:
  gamma: ${learner.gamma}
eval:
  t_sim: 3.0
  n_initial_states: 100
tag: table4_1/pendulum
meta:
  benchmark: pendulum
