# @package _global_
# Table 3.4, magman (the two coils of section 3.1.5): X = [0,0.05] x [-0.4,0.4], U = {0,0.3,0.6}^2
# (B_U = [3,3] in [0, 0.6]), B_X = [21,21], gamma 0.99, eps 1e-8, x_des = [0.01, 0], Ts = 0.01 s,
# T_sim = 3 s, 100 initial states (3.2.1). Reward: the chapter-3 preset (3.13).
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: magman
  - override /env/reward: magman_ch3
env:
  n_coils: 2
  dt: 0.01
  state_low: [0.0, -0.4]
  state_high: [0.05, 0.4]
  goal: [0.01, 0.0]
learner:
  counts: [21, 21]
  actions: [[0.0, 0.3, 0.6], [0.0, 0.3, 0.6]]
  gamma: 0.99
  epsilon: 1.0e-8
deriver:
  gamma: ${learner.gamma}
  grid_points: [11, 11]
sr_data:
  counts: [21, 21]
eval:
  t_sim: 3.0
  n_initial_states: 100
tag: table3_4/magman
meta:
  benchmark: magman
