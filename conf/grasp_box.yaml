# Grasp (vision): a U-Net (depth 64x64 -> affordance mask, 266,247 weights) predicts where to
# grasp a box beside a distractor; phi = poses (4 dims); J = per-pixel MSE, J* = 0.003.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: grasp_box
rounds: 5
chains: 5
tempering_alpha: 40.0
repair:
  potential_scale: 266247.0
predict:
  potential_scale: 10.0
l2c:
  perturbation_stddev: 0.05
