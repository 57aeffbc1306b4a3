# @package _global_
# Table 4.3, magman with 3 coils: X = [0,0.05] x [-0.4,0.4], U = {0,0.3,0.6}^3, fuzzy grid
# B_X = [31,31], gamma 0.95, eps 1e-4, x_des = [0.035, 0], Ts = 0.01 s (the table; the text
# says 0.005), T_sim = 3 s, reward (4.20), 100 initial states.
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: magman
  - override /env/reward: magman_ch4
env:
  n_coils: 3
  dt: 0.01
  state_low: [0.0, -0.4]
  state_high: [0.05, 0.4]
  goal: [0.035, 0.0]
learner:
  counts: [31, 31]
  actions: [[0.0, 0.3, 0.6]]
  gamma: 0.95
  epsilon: 1.0e-4
deriver:
  gamma: ${learner.gamma}
eval:
  t_sim: 3.0
  n_initial_states: 100
tag: table4_3/magman
meta:
  benchmark: magman
