# IEEE 57-bus security-constrained AC dispatch: theta = generator set-points and loads,
# phi = line strengths; J > J* where the dispatch cannot serve the load (envs/power).
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: power57
quench_rounds: 20
repair:
  grad_clip: 100.0
  initial_step_size: 1.0e-06
  # at the research code's 1.0 the adapted sampler stays near J* and the final policy fails on
  # 26-95 % of the test set; 10 ends at 8-44 % (benchmarks/results/power57_repair_scale.csv)
  potential_scale: 10.0
predict:
  grad_clip: 100.0
  initial_step_size: 0.0001
