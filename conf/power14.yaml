# IEEE 14-bus security-constrained AC dispatch (paper: Table "Hyperparameters used for each
# non-vision environment"; research run script: 50 rounds x 10 steps, 10 chains, clip 100,
# ACOPF penalty 500 (the task's default)). Override any field: `make experiment TASK=power14 ARGS="rounds=5"`.
task: power14
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 50            # N (the paper's M)
steps_per_round: 10   # K
chains: 10            # n, per population
quench_rounds: 25     # n_q (only r1 quenches)
quench_dps_only: true
tempering_alpha: 5.0  # tau_i = 1 - exp(-alpha i / N)
repair:               # theta: generator dispatch and loads
  step_size: 1.0e-6
  grad_clip: 100.0
  potential_scale: 1.0
predict:              # phi: line strengths
  step_size: 1.0e-2
  grad_clip: 100.0
  potential_scale: 1.0
l2c:
  perturbation_stddev: 0.1
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 1
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
