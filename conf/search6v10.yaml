# Search: 6 seekers vs 10 hiders, 4.0 m x 6.4 m (our choice) arena (envs/search, docs/multiagent.md).
# Research run script (hide_and_seek/run_experiments.sh; 6v10 is not in it, so 3v5 settings):
# 100 rounds x 50 steps, 10 chains, step 1e-3 for both populations, no gradient clip,
# L = 100, both populations quenched.
# The paper's table says 50 x 50 and step 1e-2; we keep the run script's (its convergence plots
# span 100 rounds). J* = 0.0 is the task's failure_level. Override: `make experiment TASK=search6v10 ARGS="rounds=5"`.
task: search6v10
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 100           # N (the paper's M)
steps_per_round: 50   # K
chains: 10            # n, per population
quench_rounds: 20     # n_q (only r1 quenches)
quench_dps_only: false  # research search script: quench the hiders too
tempering_alpha: 5.0  # tau_i = 1 - exp(-alpha i / N); the paper's alpha (research search: off)
repair:               # theta: seeker control points (m)
  step_size: 1.0e-3
  grad_clip: .inf
  potential_scale: 100.0
predict:              # phi: hider control points (m)
  step_size: 1.0e-3
  grad_clip: .inf
  potential_scale: 100.0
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
