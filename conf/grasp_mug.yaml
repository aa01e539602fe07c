# Grasp (mug, vision): a U-Net (depth 64x64 -> sigmoid affordance mask + 6-d finger head, 266,247
# weights) must predict the ground-truth grasp affordance of a mug beside a distractor box; phi =
# [object x, object y, rotation, distractor y] (4 dims, Gaussian prior), J = per-pixel MSE
# (envs/grasp). J* = 0.003 is the task's failure_level.
# Source: research repair script simple_grasping/run_repair_experiments.sh (spec 2): 5 chains,
# step 1e-3 (theta) / 1e-3 (phi), gradient clip 1.0 (default), no quenching (quench_dps_only:
# engine default true), L = 10 for MALA / RMH with L_dp = L_ep = L (spec 1.4). Rounds x steps:
# 5 x 10 from the published figure's project (grasping_0.003-predict-repair-5x10; the run
# script has 5 x 5). Tempering: the research grasp schedule is 1 - exp(-40 (t + 0.1)), on by
# default (spec 1.8); our loop has no offset, so alpha = 40 alone (tau >= 0.9997 from round 1).
# Cost: one rollout (render + U-Net) is ~0.01-0.015 s forward / ~0.06 s with its gradient on
# this 2-core machine under load (jit, after a 4-9 s / 23-30 s compile); a round costs
# 2 x 5 chains x 10 steps gradient rollouts (~6 s); a 1000-sample test evaluation costs 1000
# forward rollouts (~15 s), so test_every 1 is affordable (5 evaluations).
# With these (the research) settings the repair wrecks the U-Net: 20 % -> 100 % failures. No
# setting tried repairs the mug; ARGS="chains=15 repair.potential_scale=2662470
# repair.step_size=2e-6" at least keeps it inside its interval (21 % -> 19-20 %, two seeds, with
# the theta0 of 2026-12-22; 20.3 % -> 22.4 % with that of 2026-12-23 and 19.2 % -> 21.4 % with
# the current one, both verdict unclear; docs/vision.md).
# Also tried, none repairs: repair.prior_weight 1e4-1e6, chains=30, predict.potential_scale
# 1e3-1e4 (docs/vision.md, "Three more knobs on the mug").
# Nor does the noise-free repair (quench_rounds=5, or method gd_a): 50 gradient steps on the
# 5-15 predicted scenes overfit them (docs/vision.md, "Without the noise").
# Override: `make experiment TASK=grasp_mug ARGS="rounds=2 evaluation.test_set_size=50"`.
task: grasp_mug
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 5             # N
steps_per_round: 10   # K
chains: 5             # n, per population
quench_rounds: 0      # n_q (research grasp script: no quenching)
quench_dps_only: true # engine default (the grasp script passes nothing)
tempering_alpha: 40.0 # tau_i = 1 - exp(-alpha i / N) (research: 1 - exp(-40 (i / N + 0.1)))
repair:               # theta: the U-Net's weights
  step_size: 1.0e-3
  grad_clip: 1.0
  potential_scale: 10.0      # L_dp = L = 10
  prior_weight: 1.0          # w on the block-mean prior around theta0: research dp_logprior_scale = w^-1/2 = 1
predict:              # phi: object x, y (m), rotation (rad), distractor y (m)
  step_size: 1.0e-3
  grad_clip: 1.0
  potential_scale: 10.0      # L_ep = L = 10
l2c:
  perturbation_stddev: 0.05  # spec 1.6: drone, grasp
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 1
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
