# @package _global_
# Table 5.7 beyond the thesis: table5_7_search with one more fixed guide start, a ground-recovery
# closed loop: attitude loops 8x the guide's (k_att, eul_rate_max, pqr_max, k_rate: the moments
# reach their bounds), height loop 8x, position loop 3x, and a glide slope (the height target is
# 0.2 x the horizontal distance to the goal) so that the drone climbs away from the ground before
# it strikes. Like every guide start it is one start of the plan optimiser; V decides.
#   python -m esrl -m experiment=table5_7_recovery
# Why (docs/benchmarks.md, session 19): evaluation state 46 starts 1 cm above the ground, tilted
# 0.93 rad; no gain set of the search climbs (they crash within 5 steps, J -311k on model 0),
# where this one scores -73k against -40k for the optimal prefix, and RSPD then succeeds.
defaults:
  - table5_7_search
  - _self_
deriver:
  guide_gains:
    - {}
    - {kp_xy: 12.0, kd_xy: 6.0, kp_z: 12.0, kd_z: 7.0, a_xy_max: 10.0}
    - {kp_xy: 12.0, kd_xy: 6.0, kp_z: 12.0, kd_z: 7.0, a_xy_max: 10.0, k_att: 16.0, k_rate: 40.0}
    - {glide: 0.2, k_att: 64.0, eul_rate_max: 80.0, pqr_max: 80.0, k_rate: 200.0, kp_z: 24.0, kd_z: 32.0,
       kp_xy: 9.0, kd_xy: 9.0}
tag: table5_7_recovery
