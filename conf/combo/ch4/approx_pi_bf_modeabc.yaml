# @package _global_
# Algorithm 6 (approximate policy iteration) as the learner, issue 5: regressor=fuzzy_bf and
# fitter=modeabc inside every iteration on 31x31 sample states of the pendulum (use with
# bench=table4_1/pendulum; the V goes straight to the deriver, no fuzzy V-iteration).
defaults:
  - override /learner: approx_pi
  - override /regressor: null  # the learner fits inside its loop; no second fit after it
  - override /fitter: null
learner:
  regressor: fuzzy_bf
  regressor_config:
    counts: [21, 21]
  max_iterations: 100
  fitter: modeabc
  fitter_config:
    omega: -0.001  # Table 4.1
    time_limit: 60.0  # one LP with ~440 columns per iteration
    iteration_limit: null  # (the default cap is sized for SNGP's small LPs)
  states: grid
  counts: [31, 31]
seed: ${replicate}
meta:
  method: API_BFs_ModeABC
