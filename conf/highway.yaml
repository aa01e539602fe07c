# AV highway (vision): a CNN policy (RGB-D 32x32 + speed, 53,123 actor weights) overtakes two
# LQR-driven cars whose 20 waypoint offsets are phi (envs/highway, spec 3.4).
# Source: research repair script highway/run_repair_experiments.sh (savename tro5-highway,
# spec 2): 10 rounds x 10 steps, 5 chains, step 2e-5 (theta) / 1e-2 (phi), gradient clip 1,
# no quench, L = 1.0 with L_dp = L * #theta, L_ep = L * #phi (spec 1.4; the reference counted
# 63,525 DPs incl. an unused critic, we count the 53,123 actor weights). J* = 7.5 is the task's
# failure_level. The prediction script uses L 10 for MALA / RMH (spec 2); the repair run's 1.0 here.
# Tempering: research AV schedule 1 - exp(-20 (t + 0.1)), t = i / N; ours has no offset:
# tau_i = 1 - exp(-20 i / N) (alpha 20).
# Cost (`make bench`, idle 2-core machine): one rollout 0.28 s forward / 1.35 s with its gradient
# (0.76 s per rollout with two workers); a round costs 2 x 5 chains x 10 steps gradient rollouts; a
# 1000-sample test evaluation costs 1000 forward rollouts (~5 min), hence test_every 5 (rounds 5, 10).
# Override: `make experiment TASK=highway ARGS="rounds=2 evaluation.test_set_size=50"`.
task: highway
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 10            # N
steps_per_round: 10   # K
chains: 5             # n, per population
quench_rounds: 0      # n_q (research highway scripts: 0)
quench_dps_only: true # research AV scripts: quench the policy only
tempering_alpha: 20.0 # tau_i = 1 - exp(-alpha i / N) (research: 1 - exp(-20 (i / N + 0.1)))
repair:               # theta: the CNN policy's weights
  step_size: 2.0e-5
  grad_clip: 1.0
  potential_scale: 53123.0   # L * #theta, L = 1
  prior_weight: 1.0          # w on the block-mean prior around theta0: research dp_logprior_scale = w^-1/2 = 1
predict:              # phi: the other cars' waypoint offsets (m)
  step_size: 1.0e-2
  grad_clip: 1.0
  potential_scale: 20.0      # L * #phi, L = 1
l2c:
  perturbation_stddev: 1.0   # research: the EP prior's noise_scale (1.0 for highway)
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 5
  batch_size: 8         # rollouts per compiled call. A whole evaluator pass over 64 samples with 2 workers,
                        # interleaved: batches of 8 took 0.90x the time of 4 (2026-12-21); in single calls,
                        # one batch of 64 took 2.2x the time of 4 (benchmarks/bench_eval_batch.py, docs/vision.md)
  workers: 2            # shards of the test set evaluated side by side, one per core of a 2-core laptop
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
