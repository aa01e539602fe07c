# AV intersection (vision): a CNN policy (RGB-D 32x32 + speed, 53,123 weights) crosses an
# uncontrolled junction past 3 cars whose 30 waypoint offsets are phi (envs/intersection).
# Source: research repair script intersection/run_repair_experiments.sh (savename
# tro5-intersection, spec 2): 15 rounds x 10 steps, 5 chains, step 1e-6 (theta) / 1e-2 (phi),
# gradient clip 1, quench 5 rounds (DPs only), L = 1.0 with L_dp = L * #theta, L_ep = L * #phi
# (spec 1.4; the reference counted 63,525 DPs incl. an unused critic, we count the 53,123
# actor weights), noise_scale 0.5 (the task's prior). The paper's "vision" hyperparameter
# table repeats the non-vision rows, so the run script decides. J* = 11.0 is the failure_level.
# Tempering: the research AV schedule is 1 - exp(-20 (t + 0.1)), t = i / N; ours has no offset:
# tau_i = 1 - exp(-20 i / N) (alpha 20; 0.74 after round 1 of 15, ~1 from round 4).
# Cost (`make bench`, idle 2-core machine): one rollout 0.58 s forward / 3.0 s with its gradient
# (compile ~12 s / ~110 s); a round = 2 x 5 chains x 10 steps gradient rollouts (~100 x 3 s);
# a 1000-sample test evaluation = 1000 forward rollouts (~10 min), hence test_every 5.
# Override: `make experiment TASK=intersection ARGS="rounds=2 evaluation.test_set_size=50"`.
task: intersection
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 15            # N
steps_per_round: 10   # K
chains: 5             # n, per population
quench_rounds: 5      # n_q (only r1 quenches)
quench_dps_only: true # research AV scripts: quench the policy only
tempering_alpha: 20.0 # tau_i = 1 - exp(-alpha i / N) (research: 1 - exp(-20 (i / N + 0.1)))
repair:               # theta: the CNN policy's weights
  step_size: 1.0e-6
  grad_clip: 1.0
  potential_scale: 53123.0   # L * #theta, L = 1
  prior_weight: 1.0          # w on the block-mean prior around theta0: research dp_logprior_scale = w^-1/2 = 1
predict:              # phi: crossing cars' waypoint offsets (m)
  step_size: 1.0e-2
  grad_clip: 1.0
  potential_scale: 30.0      # L * #phi, L = 1
l2c:
  perturbation_stddev: 0.5   # research: the EP prior's noise_scale (0.5 in the tro5 runs)
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 5
  batch_size: 4         # rollouts per compiled call. A whole evaluator pass over 64 samples with 2 workers,
                        # interleaved: batches of 8 took 1.03x the time of 4 (flat batch), 0.94x and 0.98x
                        # (shared-weight batch), all inside the host's noise, so 4 stays (2026-12-21,
                        # benchmarks/bench_eval_batch.py, docs/vision.md)
  workers: 2            # shards of the test set evaluated side by side, one per core of a 2-core laptop
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
