# Search: 3 seekers plan Bezier paths (theta) to find 5 hiders (phi) in the 3.2 m x 2.0 m
# Robotarium arena; J > 0 when a hider escapes (envs/search). Its bundles run on the Robotarium.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: search3v5
rounds: 100
steps_per_round: 50
quench_rounds: 20
quench_dps_only: false
repair:
  potential_scale: 100.0
predict:
  potential_scale: 100.0
