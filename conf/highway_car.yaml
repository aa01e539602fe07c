# AV highway on the 1/10-scale car: a waypoint plan + LQR + a depth MLP residual (8,366
# weights) overtakes two cars (phi: their 24 waypoint offsets). Its bundles drive the car.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: highway_car
rounds: 10
quench_rounds: 2
tempering_alpha: 20.0
repair:
  potential_scale: 8366.0
l2c:
  perturbation_stddev: 0.2236
evaluation:
  test_every: 2
