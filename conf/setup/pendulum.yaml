# @package _global_
# The chapter 5 setup of the pendulum swing-up (Table 5.2), chosen by `setup: ${env}` in
# config.yaml whenever env=pendulum: dt 0.02 s, reward (5.9), gamma 0.95, T_sim 3 s, 50 initial
# states. Only keys every learner/deriver has are set here; a bench preset (chapters 2-4) comes
# later in the defaults list and overrides all of it.
env:
  dt: 0.02
learner:
  gamma: 0.95
deriver:
  gamma: ${learner.gamma}
eval:
  t_sim: 3.0
  n_initial_states: 50
