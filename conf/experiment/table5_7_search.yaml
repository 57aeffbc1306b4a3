# @package _global_
# Table 5.7 beyond the thesis: table5_7_guided with a search over the guide controller's gains for
# each episode's first plan: 1024 quasi-random gain sets (every gain of Drone.GUIDE scaled by a
# log-uniform factor in [0.3, 8]) and the three fixed sets are rolled out in closed loop on the
# prediction model and judged by J (path rewards + V); each episode refines its best gains in 4
# rounds of 64 (an evolution strategy), and its 3 best plans start the plan optimiser. V decides.
#   python -m esrl -m experiment=table5_7_search
# Why (docs/benchmarks.md, session 17): with table5_7_guided, the plan optimiser still started
# about twice as far in J from the optimal prefix as the optimum; the search's best guide plans
# start within a few per cent of it, for forward passes only (~15 s per 50 episodes).
# Measured on the 15 models of the session 16 sweep (re-evaluated; the fit does not depend on the
# deriver): S 90.5 %, median O 100.19 %, mean O 98.15 %, median R -87,809 (table5_7_guided: S 70.5 %,
# median O 82.10 %; thesis: 98 %, 95.64 %).
defaults:
  - table5_7_guided
  - _self_
deriver:
  guide_search: 1024
  guide_search_range: [0.3, 8.0]
  guide_keep: 3
  guide_refine: 4
  guide_refine_samples: 64
tag: table5_7_search
