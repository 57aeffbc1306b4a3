# @package _global_
# Table 3.4, pendulum swing-up: X = [-pi,pi] x [-30,30], U = 11 values in [-2, 2], B_X = [21,21],
# gamma 0.95, eps 1e-4, x_des = [0,0], Ts = 0.02 s, T_sim = 3 s, 100 initial states (3.2.1).
# Reward: (3.14) maximises rho(f(x,u)), the reward of the next state: the chapter-3 preset (3.12).
defaults:
  # chapters 2-4: fuzzy V-iteration and the Baseline deriver, no symbolic regression unless a
  # combo picks one (the app's defaults are chapter 5's ESRL)
  - override /learner: fuzzy_vi
  - override /regressor: null
  - override /fitter: null
  - override /deriver: baseline
  - override /env: pendulum
  - override /env/reward: pendulum_ch3
env:
  dt: 0.02
  goal: [0.0, 0.0]
learner:
  counts: [21, 21]
  actions: [[-2.0, -1.6, -1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2, 1.6, 2.0]]
  gamma: 0.95
  epsilon: 1.0e-4
deriver:
  gamma: ${learner.gamma}
  grid_points: [11]
sr_data:
  counts: [21, 21]
eval:
  t_sim: 3.0
  n_initial_states: 100
tag: table3_4/pendulum
meta:
  benchmark: pendulum
