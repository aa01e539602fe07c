# Drone landing, 3 trees, 2 of them moving: xy + 2 velocities + wind (phi dim 12) (envs/drone, spec 3.6).
# Hyper-parameters of the published drone figures (spec 2: make_plots_vision.py filters the
# wandb project drone-predict-repair-10x10, group mala_lr_1.0e-02/2.0e-04_clip_1.0e+00):
# 10 rounds x 10 steps, 5 chains, step 2e-4 (theta) / 1e-2 (phi), gradient clip 1, L = 10,
# no quenching. The run script drone_landing/run_repair_experiments_dynamic.sh (5 x 5, --moving_obstacles) has 5 x 5 with
# step 1e-2 for both and no clip. J* = 6.5 is the task's failure_level. Tempering: the research
# drone schedule is 1 - exp(-40 (t + 0.3)); our loop has no offset, so alpha = 40 alone.
# A short run (rounds=2 steps_per_round=3 chains=3, seed 0) with these settings made the policy
# worse, 13.3 % -> 36.6 %; with the AV tasks' scaling ARGS="repair.potential_scale=83619
# repair.step_size=2e-5" (L x #theta, L = 1) it did not: 13.3 % -> 13.7 % (docs/vision.md).
# At the full budget of this conf that override repairs: 13.3 % -> 4.9 % [3.6, 6.4] (seed 0,
# 84 min; round 5 read 16.3 %): make experiment TASK=drone_dynamic
# ARGS="repair.potential_scale=83619 repair.step_size=2e-5".
task: drone_dynamic
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 10            # N
steps_per_round: 10   # K
chains: 5             # n, per population
quench_rounds: 0      # n_q
quench_dps_only: true
tempering_alpha: 40.0
repair:               # theta: CNN policy weights (83,619)
  step_size: 2.0e-4
  grad_clip: 1.0
  potential_scale: 10.0
  prior_weight: 1.0          # w on the block-mean prior around theta0: research dp_logprior_scale = w^-1/2 = 1
predict:              # phi: tree xy (m), tree velocities (m/s), wind (m/s)
  step_size: 1.0e-2
  grad_clip: 1.0
  potential_scale: 10.0
l2c:
  perturbation_stddev: 0.05   # research drone L2C group: reinforce_l2c_0.05
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000   # one evaluation = 1000 forward rollouts, ~0.26 s each on 1 CPU core (~4-5 min)
  test_every: 5         # rounds 5 and 10 (and the last): 2 evaluations per run
  batch_size: 8         # rollouts per compiled call. A whole evaluator pass over 64 samples with 2 workers,
                        # interleaved: batches of 8 took 0.95x the time of 4, equal costs (drone_static, 2026-12-21,
                        # benchmarks/bench_eval_batch.py, docs/vision.md)
  workers: 2            # shards of the test set evaluated side by side, one per core of a 2-core laptop
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto
  max_restarts: 3
  pin_cpus: false
