# @package _global_
# Chapter 4: fuzzy basis functions (Table 4.1: 61x61 samples; grids 61x61, 59x59, ..., 11x11,
# replicate r uses 61 - 2r points per dimension) fitted with ModeABC.
defaults:
  - override /regressor: fuzzy_bf
  - override /fitter: modeabc
regressor:
  counts: ${esrl_bf_grid:${replicate},2}
fitter:
  omega: -0.001  # Table 4.1
  # one LP with ~3500 columns per model (not thousands of small SNGP solves): no iteration cap
  # (the default 10,000 is sized for SNGP's small LPs) and a long safety net
  iteration_limit: null
  time_limit: 600.0
sr_data:
  states: grid
  counts: [61, 61]
meta:
  method: BFs_ModeABC
