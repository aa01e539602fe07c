# IEEE 57-bus security-constrained AC dispatch: theta = generator set-points and loads,
# phi = line strengths; J > J* where the dispatch cannot serve the load (envs/power).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: power57
quench_rounds: 20
repair:
  grad_clip: 100.0
  initial_step_size: 1.0e-06
predict:
  grad_clip: 100.0
  initial_step_size: 0.0001
