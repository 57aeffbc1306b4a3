# @package _global_
# The ESRL method of section 5.4: trajectory-optimisation samples (learner=trajopt), SNGP v3
# (G_max generations, T_max = 10 threads, the Table 5.2 function set: the regressor's defaults)
# with the horizon-weighted ModeABC fitness H x F_ABC (5.8) on K quasi-random support points,
# and RSPD with the horizon H of the chosen model. Benchmark numbers (sample counts, K, omega,
# G_max) come from the bench preset: bench=table5_2/pendulum, table5_4/magman, table5_6/drone.
defaults:
  - override /learner: trajopt
  - override /regressor: sngp
  - override /fitter: horizon
  - override /deriver: rspd
regressor:
  version: v3
  threads: 10
fitter:
  base: modeabc
deriver:
  horizon_from_model: true
  gamma: ${learner.gamma}
sr_data:
  support: sobol
meta:
  method: ESRL
