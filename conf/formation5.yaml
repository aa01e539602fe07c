# Formation: 5 drones (theta: their controller gains and paths) fly to a goal through a
# 1280-parameter wind field (phi) while keeping the formation connected (envs/formation).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: formation5
steps_per_round: 50
chains: 5
quench_rounds: 20
quench_dps_only: false
repair:
  grad_clip: 100.0
  potential_scale: 5.0
  initial_step_size: 1.0e-05
predict:
  grad_clip: 100.0
  potential_scale: 5.0
  initial_step_size: 1.0e-05
