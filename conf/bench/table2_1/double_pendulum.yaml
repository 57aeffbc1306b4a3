# @package _global_
# Table 2.1, 2-DOF swing-up: U = {-3,0,3} x {-1,0,1}, B = [11,11,11,11], gamma 0.99, eps 1e-5,
# refined action grid [11,11], T_sim = 20 s, Ts = 0.01 s, reward (2.8).
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: double_pendulum
  - override /env/reward: double_pendulum_ch2
env:
  dt: 0.01
learner:
  counts: [11, 11, 11, 11]
  actions: [[-3.0, 0.0, 3.0], [-1.0, 0.0, 1.0]]
  gamma: 0.99
  epsilon: 1.0e-5
deriver:
  gamma: ${learner.gamma}
  grid_points: [11, 11]
eval:
  t_sim: 20.0
tag: table2_1/double_pendulum
meta:
  benchmark: 2-DOF
