# @package _global_
# The chapter 5 setup of magman (Table 5.4), chosen by `setup: ${env}` whenever env=magman:
# 3 coils, x_des = [0.035, 0], dt 0.005 s, reward (5.10), gamma 0.995, T_sim 1 s, 50 initial states.
env:
  n_coils: 3
  dt: 0.005
  state_low: [0.0, -0.4]
  state_high: [0.05, 0.4]
  goal: [0.035, 0.0]
learner:
  gamma: 0.995
deriver:
  gamma: ${learner.gamma}
eval:
  t_sim: 1.0
  n_initial_states: 50
