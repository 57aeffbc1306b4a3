# @package _global_
# The chapter 5 setup of the drone strike (Table 5.6), chosen by `setup: ${env}` whenever
# env=drone: dt 0.01 s, reward (5.11), gamma 0.95, T_sim 3 s, 50 initial states.
env:
  dt: 0.01
learner:
  gamma: 0.95
deriver:
  gamma: ${learner.gamma}
eval:
  t_sim: 3.0
  n_initial_states: 50
