# Search: 6 seekers (theta) against 10 hiders (phi) in a 4.0 m x 6.4 m arena (envs/search).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: search6v10
rounds: 100
steps_per_round: 50
quench_rounds: 20
quench_dps_only: false
repair:
  potential_scale: 100.0
predict:
  potential_scale: 100.0
