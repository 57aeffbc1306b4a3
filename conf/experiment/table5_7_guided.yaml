# @package _global_
# Table 5.7 beyond the thesis: table5_7_rollout with guide starts for each episode's first plan:
# the drone's guide controller (env.guide_action) in closed loop on the prediction model, with its
# own gains and with two faster gain sets, as three more starts; the plan kept is still the one
# of highest J (path rewards + V), so V decides.
#   python -m esrl -m experiment=table5_7_guided
# Why (docs/benchmarks.md, session 16): started on the optimal trajectory's first H actions,
# model 0 succeeds from 46 of 50 states instead of 21, and at every failing state that prefix
# scores higher in RSPD's own objective than the plan RSPD found: the failures were failures of
# the first plan's search, not of the fitted V. The guide's own gains descend slowly (J about
# twice the optimal prefix's); the faster sets start closer to the strike.
# Measured on all 15 models (session 16, docs/benchmarks.md): S 70.5 %, median O 82.10 %, mean O
# 76.57 %; models 0-3 with table5_7_rollout on the same machine: S 39.5 %, median O 63.56 %.
defaults:
  - table5_7_rollout
  - _self_
deriver:
  guide_start: true
  guide_gains:
    - {}
    - {kp_xy: 12.0, kd_xy: 6.0, kp_z: 12.0, kd_z: 7.0, a_xy_max: 10.0}
    - {kp_xy: 12.0, kd_xy: 6.0, kp_z: 12.0, kd_z: 7.0, a_xy_max: 10.0, k_att: 16.0, k_rate: 40.0}
tag: table5_7_guided
