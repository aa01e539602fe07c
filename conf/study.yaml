# The comparison study (`make study`): every non-vision task x method x seed, then its figures
# and tables (docs/results.md). A profile lists per-task overrides of conf/<task>.yaml; every
# method of a task gets the same overrides, so sample budgets stay equal across methods.
# Profiles combine left to right: `--profile paper,laptop` is the research settings at the laptop
# budget. `make experiment TASK=... PROFILE=paper` runs one experiment with a profile.
tasks: [power14, power57, search6v10, search12v20, formation5, formation10]
methods: [r1, r0, gd_a, gd_r, l2c]
seeds: [0, 1, 2, 3]
profiles:
  # conf/<task>.yaml as it is: the recommended settings (step sizes adapted in warm-up, a block
  # preconditioner, the Gaussian prior around a trained policy) at the paper's budgets.
  default: {}
  # The research code's settings: its fixed step sizes, no preconditioner, gradient clips of the
  # vision scripts, the block-mean prior around theta0 and its potential scales.
  paper:
    power14: [repair.step_size=1e-06, repair.preconditioner=none, predict.step_size=0.01, predict.preconditioner=none]
    power57: [repair.step_size=1e-06, repair.preconditioner=none, predict.step_size=0.0001, predict.preconditioner=none, repair.potential_scale=1]
    search3v5: [repair.step_size=0.001, repair.preconditioner=none, predict.step_size=0.001, predict.preconditioner=none]
    search6v10: [repair.step_size=0.001, repair.preconditioner=none, predict.step_size=0.001, predict.preconditioner=none]
    search12v20: [repair.step_size=0.001, repair.preconditioner=none, predict.step_size=0.001, predict.preconditioner=none]
    formation5: [repair.step_size=1e-05, repair.preconditioner=none, predict.step_size=1e-05, predict.preconditioner=none]
    formation10: [repair.step_size=0.0001, repair.preconditioner=none, predict.step_size=0.0001, predict.preconditioner=none]
    highway: [repair.step_size=2e-05, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.01, predict.preconditioner=none, predict.grad_clip=1, theta_prior.kind=task]
    highway_car: [repair.step_size=0.001, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.001, predict.preconditioner=none, predict.grad_clip=1, repair.potential_scale=10, theta_prior.kind=task]
    intersection: [repair.step_size=1e-06, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.01, predict.preconditioner=none, predict.grad_clip=1, theta_prior.kind=task]
    drone_static: [repair.step_size=0.0002, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.01, predict.preconditioner=none, predict.grad_clip=1, repair.potential_scale=10, theta_prior.kind=task]
    drone_dynamic: [repair.step_size=0.0002, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.01, predict.preconditioner=none, predict.grad_clip=1, repair.potential_scale=10, theta_prior.kind=task]
    grasp_box: [repair.step_size=0.001, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.001, predict.preconditioner=none, predict.grad_clip=1, repair.potential_scale=10, predict.potential_scale=10, theta_prior.kind=task]
    grasp_mug: [repair.step_size=0.001, repair.preconditioner=none, repair.grad_clip=1, predict.step_size=0.001, predict.preconditioner=none, predict.grad_clip=1, repair.potential_scale=10, predict.potential_scale=10, theta_prior.kind=task]
  # Fits a 2-core laptop: the six non-vision tasks in a couple of hours (power as is; search
  # with the paper table's 50 rounds, the run script's 100 being the paper budget, and fewer
  # steps per round; formation with fewer rounds and steps; quench rounds scaled with the
  # rounds; where a round is expensive, the test set is evaluated every 5th round and always on
  # the last). The camera tasks run 3 rounds of 5 steps (their confs: 10-15 rounds of 10), so
  # their five-method comparison fits a few hours; grasp runs as its conf says.
  laptop:
    search6v10: [rounds=50, steps_per_round=25, quench_rounds=20]
    search12v20: [rounds=50, steps_per_round=10, quench_rounds=20, evaluation.test_every=5]
    formation5: [rounds=20, steps_per_round=10, quench_rounds=8, evaluation.test_every=5]
    formation10: [rounds=6, steps_per_round=5, quench_rounds=2, evaluation.test_every=3]
    highway: [rounds=3, steps_per_round=5]
    intersection: [rounds=3, steps_per_round=5, quench_rounds=1]
    drone_static: [rounds=3, steps_per_round=5]
    drone_dynamic: [rounds=3, steps_per_round=5]
  # A minute-scale smoke run of the whole pipeline (tests use it with one task).
  smoke:
    power14: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    power57: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    search6v10: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    search12v20: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    formation5: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
    formation10: [rounds=3, steps_per_round=3, quench_rounds=1, chains=4, evaluation.test_set_size=64]
