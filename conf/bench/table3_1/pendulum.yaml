# @package _global_
# Section 3.1.5 / Table 3.1, pendulum swing-up: Ts = 0.01 s, U = {-2,-1,-0.05,0,0.05,1,2},
# reward (3.12) rho = -f(x,u)^T diag[5,0] f(x,u), gamma 0.99999, eps 1e-5, T_sim = 3 s,
# 50 initial states. Table 3.1's row "Samples per dimension, B" is garbled (one cell
# "[21, 27]^T" under Magman): read as B = [21, 21] for the pendulum (as Table 2.1) and
# [27, 27] for magman. The proxy is trained on the fuzzy grid states (sr_data.counts = B).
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
  dt: 0.01
  goal: [0.0, 0.0]
learner:
  counts: [21, 21]
  actions: [[-2.0, -1.0, -0.05, 0.0, 0.05, 1.0, 2.0]]
  gamma: 0.99999
  epsilon: 1.0e-5
deriver:
  gamma: ${learner.gamma}
  grid_points: [11]   # HybridGrid's A, thesis default 11 per action dimension
sr_data:
  counts: [21, 21]
eval:
  t_sim: 3.0
  n_initial_states: 50
tag: table3_1/pendulum
meta:
  benchmark: pendulum
