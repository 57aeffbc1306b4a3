# @package _global_
# Table 2.1, Magman5: X = [0,0.1] x [-0.39,0.39], U = {0,0.3,0.6}^5, B = [27,27], gamma 0.999,
# eps 1e-8, refined grid 11 per dimension (the thesis skips Grid/Cheby here: 11^5 actions),
# T_sim = 10 s, Ts = 0.005 s, reward (2.9), x_des = 0.01 m.
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: magman
  - override /env/reward: magman_ch2
env:
  n_coils: 5
  dt: 0.005
  state_low: [0.0, -0.39]
  state_high: [0.1, 0.39]
  goal: [0.01, 0.0]
learner:
  counts: [27, 27]
  actions: [[0.0, 0.3, 0.6], [0.0, 0.3, 0.6], [0.0, 0.3, 0.6], [0.0, 0.3, 0.6], [0.0, 0.3, 0.6]]
  gamma: 0.999
  epsilon: 1.0e-8
deriver:
  gamma: ${learner.gamma}
  grid_points: [11, 11, 11, 11, 11]
eval:
  t_sim: 10.0
tag: table2_1/magman5
meta:
  benchmark: Magman5
