# AV intersection (vision): a CNN policy (53,123 weights) crosses a junction past 3 cars
# whose 30 waypoint offsets are phi; J > J* on a crash or a stall.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: intersection
rounds: 15
chains: 5
quench_rounds: 5
tempering_alpha: 20.0
repair:
  potential_scale: 53123.0
  initial_step_size: 1.0e-06
predict:
  potential_scale: 30.0
  initial_step_size: 0.01
l2c:
  perturbation_stddev: 0.5
evaluation:
  test_every: 5
  batch_size: 4
  workers: 2
