# @package _global_
# Table 3.5: generalised proxy-functions (SNGP v2 + fitter=gproxy, Table 3.4) on the pendulum
# swing-up and magman, 30 models per benchmark, each tested from the same 100 random initial
# states with deriver=raw, against the Baseline (3.3) of the fuzzy V (deriver=fuzzy_baseline) on
# the same states. Reports median D and median I.
#   python -m esrl -m experiment=table3_5
# The table pairs each raw job with the fuzzy_baseline job of the same seed; a fuzzy_baseline job
# runs no regression (its policy uses only the fuzzy V).
# Beyond the thesis, which takes each SNGP run "as is": each model is the best of 3 independent
# SNGP runs, ranked by the closed-loop check of deriver=raw on 100 validation initial states
# (select_seed 0, disjoint from the evaluation states): most successes, then the best mean
# return. Single runs (the thesis setting): regressor.restarts=1 regressor.select=fitness.
# Why: one run's I varies from 104 % to 222 % on magman (docs/session7/table3_5.md).
# Reduced run (issue 4, docs/benchmarks.md): 'seed=range(0,10)'.
defaults:
  - override /combo: ch3/gproxy
regressor:
  restarts: 3
  select: closed_loop
  select_states: 100
  select_seed: 0
  restart_until: null   # every candidate succeeds on all validation states: rank them all by return
output:
  model_cache_dir: outputs/model_cache
hydra:
  sweeper:
    params:
      bench: table3_4/pendulum,table3_4/magman
      deriver: fuzzy_baseline,raw
      seed: range(0,30)   # the 30 SNGP runs (seed, not replicate: conf/config.yaml's seed: 0 wins over a combo's seed: ${replicate})
  callbacks:
    thesis_table:
      _target_: esrl.report.tables.ThesisTableCallback
      table: table3_5
