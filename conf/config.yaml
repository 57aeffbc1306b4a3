# Default run: the ESRL pipeline of chapter 5 (section 5.4) on the pendulum swing-up with the
# Table 5.2 settings: optimal transitions from trajectory optimisation, SNGP v3 with the
# horizon-weighted ModeABC fitness, RSPD with the fitted model's horizon H.
# The chapters 2-4 methods: pick a bench preset (bench=table2_1/pendulum, table4_1/magman, ...)
# or the groups directly (learner=fuzzy_vi regressor=null fitter=null deriver=baseline).
# _self_ comes right after the schema, so every group below (setup, bench, combo, experiment)
# may override the values of this file (e.g. a combo's seed: ${replicate}).
defaults:
  - esrl_schema
  - _self_
  - env: pendulum
  - optional env/reward: ${env}_ch5  # the chapter 5 reward of the env; env/reward=pendulum_ch2, ...
  - learner: trajopt            # learner=fuzzy_vi: fuzzy V-iteration (chapters 2-4)
  - deriver: rspd
  - regressor: sngp             # regressor=null: use the learned V as it is
  - fitter: horizon             # H x F_ABC (5.8); fitter=modeabc, mse, ...
  - optional setup: ${env}      # the chapter 5 setting of the env (conf/setup/<env>.yaml)
  - optional bench: null        # e.g. bench=table2_1/magman5 picks a thesis benchmark setting
  - optional combo: null        # e.g. combo=ch4/sngp_modeabc picks a chapter 4 regressor x fitter
  - optional experiment: null   # e.g. experiment=table2_2 (with -m) reproduces a thesis table
  - override hydra/help: esrl  # python -m esrl --help: conf/hydra/help/esrl.yaml

seed: 0

hydra:
  callbacks:
    sweep_index:  # sweep_index.md/.csv/.json next to the jobs of every multirun
      _target_: esrl.report.sweep.SweepIndexCallback
  job:
    name: esrl
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
