# @package _global_
# Table 5.7 beyond the thesis: the drone with crashes priced in and the exact RK4 prediction, the
# best setting measured (docs/benchmarks.md, sessions 9 and 10: 15 models, S 23.9 %, median O
# 53.99 %; the thesis' settings, experiment=table5_7, give S 0.1 %, median O 14.70 %):
#   python -m esrl -m experiment=table5_7_crash_aware
# * learner.gamma 0.99: at Table 5.6's 0.95 even the exact discounted V prefers crashing nearby
#   (session 5, benchmarks/drone_discount.py);
# * learner.absorbing_samples 500: crashed states with their exact value rho / (1 - gamma) in the
#   fit data; fitter coef_bound null: unbounded weights, so that V reaches the rewards' scale;
# * RSPD: the exact RK4 step, 32-step plans, V on the state box only, the Euler angles' box as a
#   penalty, the plan's path rewards at weight 1, plans cut at a predicted crash (absorbing), up
#   to 1000 plan iterations (100 give S 17.6 %, median O 44.85 %; 300: 22.0 %, 47.88 %).
# Longer plans trade optimality for success (session 11, the same 15 models):
#   deriver.min_model_horizon=96 deriver.iterations=300 gives S 35.5 %, median O 43.88 %, mean O
#   52.22 %, at a similar evaluation time (median 325 s a model against 282 s).
defaults:
  - table5_7
  - _self_
learner:
  gamma: 0.99
  absorbing_samples: 500
fitter:
  base_config:
    coef_bound: null
deriver:
  model: rk4
  min_model_horizon: 32
  value_clip: true
  state_penalty: 1.0e6
  state_penalty_dims: [3, 4, 5]
  path_weight: 1.0
  iterations: 1000
  absorbing: true
tag: table5_7_crash_aware
