# AV highway (vision): a CNN policy (RGB-D 32x32 + speed, 53,123 weights) overtakes two
# LQR-driven cars whose 20 waypoint offsets are phi; J > J* = 7.5 on a crash or slow driving.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: highway
rounds: 10
chains: 5
tempering_alpha: 20.0
repair:
  potential_scale: 53123.0
  initial_step_size: 2.0e-05
predict:
  potential_scale: 20.0
  initial_step_size: 0.01
l2c:
  perturbation_stddev: 1.0
evaluation:
  test_every: 5
  batch_size: 8
  workers: 2
