# @package _global_
# Table 5.7 beyond the thesis: table5_7_crash_aware with RSPD plans of at least 96 steps, each
# episode's first plan started from a closed loop of 10-step plans (deriver.first_plan=rollout)
# and a predicted crash's reward counted for 250 steps, about the rest of a 300-step episode
# (deriver.absorbing_steps; 1 / (1 - 0.99) = 100 made crashing 0.3 m from the goal look cheap):
#   python -m esrl -m experiment=table5_7_rollout
# Measured on all 15 models (python -m esrl -m experiment=table5_7_rollout hydra/launcher=joblib
# hydra.launcher.n_jobs=2, 2 h 03 min from scratch on 2 cores; docs/benchmarks.md, session 14):
# S 42.5 %, median O 83.57 %, mean O 69.58 %; with table5_7_crash_aware: 23.9 %, 53.99 %.
defaults:
  - table5_7_crash_aware
  - _self_
deriver:
  min_model_horizon: 96
  iterations: 300
  first_plan: rollout
  rollout_horizon: 10
  absorbing_steps: 250
tag: table5_7_rollout
