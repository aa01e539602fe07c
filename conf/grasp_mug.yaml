# Grasp (vision): the same U-Net (266,247 weights) on a mug beside a distractor box; phi =
# poses (4 dims); J = per-pixel MSE, J* = 0.003.
# Only what differs from pipeline/config.py's defaults (docs/configuration.md); the research
# code's settings are the study's paper profile (conf/study.yaml, `--profile paper`).
task: grasp_mug
rounds: 5
chains: 5
tempering_alpha: 40.0
repair:
  potential_scale: 266247.0
predict:
  # L x (median gap J* - J of theta0 on prior draws that do not fail) about 10, as on the other
  # tasks: the gap is about 1e-3 here, and the research code's 10 found no failure in 5 rounds
  potential_scale: 10000.0
l2c:
  perturbation_stddev: 0.05
