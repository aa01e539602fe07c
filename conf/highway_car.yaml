# AV highway, 1/10-scale car (spec 6): a 6-point waypoint plan + LQR + depth braking + a depth
# MLP residual (16x12 depth, 8,366 parameters) overtakes two cars; phi = their 24 waypoint
# offsets (prior variance 0.05). This is the task the hardware export uses (envs/highway).
# Source: research highway/hw_experiments/run_predict_mitigate.sh (spec 2): 10 rounds x 10
# steps, 10 chains, step 1e-3 for both populations, gradient clip 1, 2 quench rounds, L = 1.0
# with L_dp = 10 L, L_ep = L (spec 1.4). J* = 2.2 (run script; the script default is 1.8) is
# the task's failure_level.
# Tempering: research AV schedule 1 - exp(-20 (t + 0.1)); ours tau_i = 1 - exp(-20 i / N).
# Cost: one rollout is ~0.02 s forward on the loaded 2-core machine (gradient a few x more);
# a 1000-sample test evaluation costs 1000 forward rollouts (~20-30 s), hence test_every 2.
# Override: `make experiment TASK=highway_car ARGS="rounds=2"`.
task: highway_car
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 10            # N
steps_per_round: 10   # K
chains: 10            # n, per population
quench_rounds: 2      # n_q (only r1 quenches; research repair run: 2)
quench_dps_only: true # research AV scripts: quench the policy only
tempering_alpha: 20.0 # tau_i = 1 - exp(-alpha i / N) (research: 1 - exp(-20 (i / N + 0.1)))
repair:               # theta: plan (m) + depth-MLP weights
  step_size: 1.0e-3
  grad_clip: 1.0
  potential_scale: 10.0      # L_dp = 10 L, L = 1
  prior_weight: 1.0          # w on the block-mean prior around theta0: research dp_logprior_scale = w^-1/2 = 1
predict:              # phi: the other cars' waypoint offsets (m)
  step_size: 1.0e-3
  grad_clip: 1.0
  potential_scale: 1.0       # L_ep = L
l2c:
  perturbation_stddev: 0.2236  # research: sqrt of the EP prior's variance 0.05
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 2
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
