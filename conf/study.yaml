# The comparison study (`make study`): every non-vision task x method x seed, then its figures
# and tables (docs/results.md). A profile lists per-task overrides of conf/<task>.yaml; every
# method of a task gets the same overrides, so sample budgets stay equal across methods.
tasks: [power14, power57, search6v10, search12v20, formation5, formation10]
methods: [r1, r0, gd_a, gd_r, l2c]
seeds: [0, 1, 2, 3]
profiles:
  # conf/<task>.yaml as it is: the paper's hyperparameters (search: the research run script's
  # 100 rounds). Measured cost on a 2-core laptop: docs/results.md ("What the full study costs").
  paper: {}
  # Fits a 2-core laptop in a couple of hours: power as is; search with the paper table's 50
  # rounds (the run script's 100 are the paper profile) and fewer steps per round; formation
  # with fewer rounds and steps; quench rounds scaled with the rounds; where a round is
  # expensive, the test set is evaluated every 5th round (and always on the last).
  laptop:
    search6v10: [rounds=50, steps_per_round=25, quench_rounds=20]
    search12v20: [rounds=50, steps_per_round=10, quench_rounds=20, evaluation.test_every=5]
    formation5: [rounds=20, steps_per_round=10, quench_rounds=8, evaluation.test_every=5]
    formation10: [rounds=6, steps_per_round=5, quench_rounds=2, evaluation.test_every=3]
  # A minute-scale smoke run of the whole pipeline (tests use it with one task).
  smoke:
    power14: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    power57: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    search6v10: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    search12v20: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    formation5: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    formation10: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
