# Drone landing (vision): a CNN policy (83,619 weights) lands past 3 trees, 2 of them
# moving; phi = positions, velocities and wind (12 dims).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: drone_dynamic
rounds: 10
chains: 5
tempering_alpha: 40.0
repair:
  potential_scale: 83619.0
  initial_step_size: 0.0002
predict:
  potential_scale: 10.0
  initial_step_size: 0.01
l2c:
  perturbation_stddev: 0.05
evaluation:
  test_every: 5
  batch_size: 8
  workers: 2
