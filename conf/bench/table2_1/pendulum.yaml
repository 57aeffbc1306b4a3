# @package _global_
# Table 2.1, 1-DOF swing-up: U = {-2,-1,0,1,2}, B = [21,21], gamma 0.9999, eps 1e-5,
# refined action grid of 27 points, T_sim = 10 s, Ts = 0.01 s, reward (2.7).
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: pendulum
  - override /env/reward: pendulum_ch2
env:
  dt: 0.01
learner:
  counts: [21, 21]
  actions: [[-2.0, -1.0, 0.0, 1.0, 2.0]]
  gamma: 0.9999
  epsilon: 1.0e-5
deriver:
  gamma: ${learner.gamma}
  grid_points: [27]
eval:
  t_sim: 10.0
tag: table2_1/pendulum
meta:
  benchmark: 1-DOF
