# IEEE 14-bus security-constrained AC dispatch: theta = generator set-points and loads,
# phi = line strengths; J > J* = 4.0 where the dispatch cannot serve the load (envs/power).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: power14
quench_rounds: 25
repair:
  grad_clip: 100.0
  initial_step_size: 1.0e-06
predict:
  grad_clip: 100.0
  initial_step_size: 0.01
